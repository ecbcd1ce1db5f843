"""River demonstrations from the scripted pilot (`synjax.envs.river.pilot`) in pure JAX: the
paper's 50 trajectories of 50 steps, in the env's own observation mode, and their statistics.

Specification/details: docs/river_demos.md#the-demonstrations-synjaxdatariver_demonstratorpy
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from synjax.data.buffer import env_state_river
from synjax.data.demos import Demonstrations
from synjax.envs.river.bank import RiverBankEnv
from synjax.envs.river.env import EVENT_LAP, EVENT_NAMES, RiverEnv
from synjax.envs.river.pilot import PilotConfig, pilot_action

__all__ = [
    "generate_river_demonstrations",
    "pilot_lap_stats",
    "river_of",
    "river_demo_stats",
    "rollout_pilot",
]


def river_of(env: Any) -> RiverEnv | RiverBankEnv:
    """The `RiverEnv` (or river bank) inside `env` (itself, or a wrapper's `.inner` /
    `.river_env` / `._env` / `.env`)."""
    seen = 0
    while not isinstance(env, RiverEnv | RiverBankEnv):
        for name in ("inner", "river_env", "_env", "env", "base_env"):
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
    """`n_traj` pilot episodes of up to `traj_len` steps: arrays (n_traj, traj_len, ...) of obs
    (before each action), act, rew, done, alive (the row is in the episode), event, time, and
    river (the episode's, where the env state has one: a bank's)."""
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
            row = {
                "obs": obs,
                "act": act,
                "rew": rew,
                "done": done,
                "alive": alive,
                "event": info["event"],
                "time": state.time,
            }
            flown = env_state_river(state)
            if flown is not None:
                row["river"] = flown
            return (obs2, state2, alive & ~done), row

        _, rows = jax.lax.scan(
            body, (obs, state, jnp.bool_(True)), jax.random.split(k_steps, traj_len)
        )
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
    """The pilot's `n_traj` trajectories of at most `traj_len` steps in `env_params`' observation
    mode (`env` a River env or a wrapper of one): obs float32 (T, obs_dim), images flattened,
    act int32 (T, 4), episode the trajectory index, done = 1 on each one's last row; on a bank
    also `states["river"]`, each row's river (its only state field: the rows label, the
    observations are recorded)."""
    config = PilotConfig() if config is None else config
    r = rollout_pilot(key, env, env_params, config, n_traj=int(n_traj), traj_len=int(traj_len))
    alive = np.asarray(r["alive"])  # (n_traj, traj_len), each row a prefix of True
    done = np.asarray(r["done"]).copy()
    done[:, -1] = True  # a cut at traj_len ends the trajectory in the file
    obs = np.asarray(r["obs"])
    obs = obs.reshape(obs.shape[:2] + (-1,))
    episode = np.broadcast_to(np.arange(n_traj, dtype=np.int32)[:, None], alive.shape)
    river = r.get("river")
    return Demonstrations(
        obs=obs[alive].astype(np.float32),
        act=np.asarray(r["act"])[alive],
        rew=np.asarray(r["rew"])[alive],
        done=done[alive],
        episode=episode[alive],
        states=None if river is None else {"river": np.asarray(river, np.int32)[alive]},
    )


def river_demo_stats(demos: Demonstrations, events: np.ndarray | None = None) -> dict:
    """Return and key-press statistics of river demonstrations (failed: a -1 reward); with
    `events` (each trajectory's final event) also a count per event name."""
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


def pilot_lap_stats(
    key: jax.Array, env: RiverEnv, env_params: Any, config: PilotConfig, n_episodes: int
) -> dict:
    """Whole pilot episodes (up to `max_steps_in_episode`): laps, failures by event, returns."""
    r = rollout_pilot(
        key,
        env,
        env_params,
        config,
        n_traj=int(n_episodes),
        traj_len=int(env_params.max_steps_in_episode),
    )
    alive = np.asarray(r["alive"])
    ret = (np.asarray(r["rew"]) * alive).sum(axis=1)
    steps = alive.sum(axis=1)
    last = np.clip(steps - 1, 0, alive.shape[1] - 1)
    ended = np.asarray(r["done"])[np.arange(len(steps)), last]
    event = np.where(ended, np.asarray(r["event"])[np.arange(len(steps)), last], -1)
    act = np.asarray(r["act"])[alive]
    n_keys = (act != 1).sum(axis=1)
    return {
        "episodes": int(n_episodes),
        "laps": int((event == EVENT_LAP).sum()),
        "failures": {
            EVENT_NAMES[e]: int((event == e).sum())
            for e in np.unique(event)
            if e not in (-1, EVENT_LAP)
        },
        "truncated": int((event == -1).sum() + ((event == 0) & ended).sum()),
        "mean_return": float(ret.mean()),
        "mean_steps": float(steps.mean()),
        "one_key": float((n_keys == 1).mean()),
        "forward_only": float(((n_keys == 1) & (act[:, 2] == 0)).mean()),
    }


def add_demo_arguments(ap: Any) -> None:
    """Add the options that choose the env and the demonstrations to the parser `ap`."""
    ap.add_argument("--env-id", default="River-v0")
    ap.add_argument("--obs-mode", default="state")
    ap.add_argument("--img-size", type=int, default=64, help="rgb only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-traj", type=int, default=50)
    ap.add_argument("--traj-len", type=int, default=50)


def main(argv: list[str] | None = None) -> None:
    """`python -m synjax.data.river_demonstrator --obs-mode state [--laps N] [--save F]`
    (the BC expert fitted to these demonstrations: `python -m synjax.agents.bc`)."""
    import argparse
    import json
    import time

    import synjax

    ap = argparse.ArgumentParser(description=main.__doc__)
    add_demo_arguments(ap)
    ap.add_argument("--laps", type=int, default=0, help="also run N whole pilot episodes")
    ap.add_argument("--save", default=None)
    a = ap.parse_args(argv)
    kw = {"obs_mode": a.obs_mode}
    if a.obs_mode == "rgb":
        kw["img_size"] = a.img_size
    env, params = synjax.make(a.env_id, **kw)
    key = jax.random.PRNGKey(a.seed)
    report: dict[str, Any] = {"env_id": a.env_id, "obs_mode": a.obs_mode, "seed": a.seed}
    if a.laps:
        for name, cfg in (
            ("mistakes", PilotConfig()),
            ("no_mistakes", PilotConfig(p_wrong_key=0.0, p_two_keys=0.0)),
        ):
            t = time.time()
            report[f"laps_{name}"] = pilot_lap_stats(
                jax.random.fold_in(key, 1), env, params, cfg, a.laps
            )
            report[f"laps_{name}"]["seconds"] = round(time.time() - t, 1)
    t = time.time()
    demos = generate_river_demonstrations(key, env, params, a.n_traj, a.traj_len)
    r = rollout_pilot(key, env, params, PilotConfig(), n_traj=a.n_traj, traj_len=a.traj_len)
    alive = np.asarray(r["alive"])
    last = alive.sum(axis=1) - 1
    events = np.asarray(r["event"])[np.arange(a.n_traj), last]
    report["demos"] = river_demo_stats(demos, events)
    report["demos"]["seconds"] = round(time.time() - t, 1)
    if a.save:
        demos.save(a.save)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()


def demonstrations(key: jax.Array, env: Any, env_params: Any, n_episodes: int) -> Demonstrations:
    """The registry's demonstrator for River ids (`synjax.registry.EnvRow`): the pilot's
    trajectories of 50 steps in `env`'s own observation mode (the paper uses 50 of them)."""
    return generate_river_demonstrations(key, env, env_params, n_traj=n_episodes, traj_len=50)
