"""River demonstrations from the scripted pilot (`synjax.envs.river.pilot`), pure JAX.

`generate_river_demonstrations(key, env, env_params, n_traj=50, traj_len=50)` is the paper's
dataset shape (50 trajectories of 50 steps): one jitted `vmap` over trajectories of a
`lax.scan` of `traj_len` steps. Each trajectory starts from its own reset and records, before
each action, the observation the env itself returned (so whatever `env_params.obs_mode` gives:
the 12-d `state` vector, the camera image, or the latent code of a wrapper env whose states are
the river `EnvState`). Images are flattened to rows of `H * W * 3` values (0..255 as float32 in
`Demonstrations`), since the file format keeps `obs` 2-D; the trainer (`load_demos_for`)
reshapes the rows back to the env's observation shape.

A trajectory stops being recorded when its episode ends (termination, or the env's
`max_steps_in_episode`); `done = 1` on its last recorded row, which is row `traj_len - 1` when
it is still alive then (a cut, not an episode end, but the format requires every trajectory to
end with `done = 1`). Deterministic for a given key, env and config.

Used by the trainer for river ids (`synjax.agents.synergy.default_demonstrations`); pass
`--n-demo-episodes 50` for the paper's 50 trajectories (the trainer's default, 100, is the
CliffCircular one).
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from synjax.data.demos import Demonstrations
from synjax.envs.river.env import EVENT_LAP, EVENT_NAMES, RiverEnv
from synjax.envs.river.pilot import PilotConfig, pilot_action

__all__ = ["generate_river_demonstrations", "river_of", "river_demo_stats", "rollout_pilot"]


def river_of(env: Any) -> RiverEnv:
    """The `RiverEnv` inside `env` (itself, or a wrapper's `.river_env` / `._env` / `.env`)."""
    seen = 0
    while not isinstance(env, RiverEnv):
        for name in ("river_env", "_env", "env", "base_env"):
            inner = getattr(env, name, None)
            if inner is not None and inner is not env:
                env = inner
                break
        else:
            raise TypeError(f"{type(env).__name__} is not a RiverEnv and wraps none")
        seen += 1
        if seen > 8:
            raise TypeError("too deeply wrapped env")
    return env


@partial(jax.jit, static_argnames=("env", "n_traj", "traj_len"))
def rollout_pilot(
    key: jax.Array, env: Any, env_params: Any, config: PilotConfig, n_traj: int, traj_len: int
) -> dict[str, jax.Array]:
    """`n_traj` pilot episodes of up to `traj_len` steps: arrays (n_traj, traj_len, ...).

    Keys: obs (the env's observation before each action), act, rew, done (the episode ends at
    this step: termination or time limit), alive (the row belongs to the episode), event
    (`info["event"]`), time.
    """
    river = river_of(env)

    def episode(k):
        k_reset, k_steps = jax.random.split(k)
        obs, state = env.reset_env(k_reset, env_params)

        def body(carry, k_t):
            obs, state, alive = carry
            k_act, k_env = jax.random.split(k_t)
            act = pilot_action(k_act, state, river, env_params, config)
            obs2, state2, rew, terminated, info = env.step_env(k_env, state, act, env_params)
            done = terminated | (state2.time >= env_params.max_steps_in_episode)
            row = {"obs": obs, "act": act, "rew": rew, "done": done, "alive": alive,
                   "event": info["event"], "time": state.time}
            return (obs2, state2, alive & ~done), row

        _, rows = jax.lax.scan(body, (obs, state, jnp.bool_(True)),
                               jax.random.split(k_steps, traj_len))
        return rows

    return jax.vmap(episode)(jax.random.split(key, n_traj))


def generate_river_demonstrations(
    key: jax.Array,
    env: Any,
    env_params: Any,
    n_traj: int = 50,
    traj_len: int = 50,
    config: PilotConfig | None = None,
) -> Demonstrations:
    """The pilot's demonstrations: `n_traj` trajectories of at most `traj_len` steps.

    Args:
        key: PRNG key (resets, the pilot's mistakes).
        env: a River env (`synjax.make("River-v0", ...)`), or a wrapper of one whose states are
            the river `EnvState` (see `river_of`).
        env_params: its params; the observation mode recorded is theirs.
        n_traj, traj_len: the dataset shape (the paper: 50 x 50).
        config: `PilotConfig` (default: mistakes on).

    Returns:
        `Demonstrations` with obs float32 (T, obs_dim) (images flattened), act int32 (T, 4),
        T <= n_traj * traj_len, episode = trajectory index, done = 1 on each one's last row.
    """
    config = PilotConfig() if config is None else config
    r = rollout_pilot(key, env, env_params, config, n_traj=int(n_traj), traj_len=int(traj_len))
    alive = np.asarray(r["alive"])  # (n_traj, traj_len), each row a prefix of True
    done = np.asarray(r["done"]).copy()
    done[:, -1] = True  # a cut at traj_len ends the trajectory in the file
    obs = np.asarray(r["obs"])
    obs = obs.reshape(obs.shape[:2] + (-1,))
    episode = np.broadcast_to(np.arange(n_traj, dtype=np.int32)[:, None], alive.shape)
    return Demonstrations(
        obs=obs[alive].astype(np.float32),
        act=np.asarray(r["act"])[alive],
        rew=np.asarray(r["rew"])[alive],
        done=done[alive],
        episode=episode[alive],
    )


def river_demo_stats(demos: Demonstrations, events: np.ndarray | None = None) -> dict:
    """Return and key-press statistics of river demonstrations.

    Keys: trajectories, steps, mean/min/max/std per-trajectory return, mean length, ended
    (trajectories whose episode ended by a failure, i.e. a -1 reward), and the fractions of
    steps with exactly one key, two or more, "forward" alone, and each branch pressed. With
    `events` (the final event of each trajectory) also a count per event name.
    """
    ret = demos.episode_returns()
    act = np.asarray(demos.act)
    pressed = act != 1
    n_keys = pressed.sum(axis=1)
    ids = demos.episode_ids()
    failed = np.zeros(demos.n_episodes, bool)
    np.logical_or.at(failed, ids, demos.rew < 0)
    out = {
        "trajectories": demos.n_episodes,
        "steps": demos.n_steps,
        "mean_return": float(ret.mean()),
        "std_return": float(ret.std()),
        "min_return": float(ret.min()),
        "max_return": float(ret.max()),
        "mean_length": float(demos.episode_lengths().mean()),
        "failed": int(failed.sum()),
        "one_key": float((n_keys == 1).mean()),
        "two_plus_keys": float((n_keys >= 2).mean()),
        "no_key": float((n_keys == 0).mean()),
        "forward_only": float(((n_keys == 1) & (act[:, 2] == 0)).mean()),
        "branch_pressed": [float(x) for x in pressed.mean(axis=0)],
    }
    if events is not None:
        out["events"] = {EVENT_NAMES[e]: int((events == e).sum()) for e in np.unique(events)}
        out["laps"] = int((events == EVENT_LAP).sum())
    return out
