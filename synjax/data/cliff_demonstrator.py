"""A scripted, human-like CliffCircular demonstrator in pure JAX (`demonstrator_action`) and
`generate_demonstrations`, which rolls out its episodes in one jitted, vmapped call.

Specification/details: docs/demonstrations.md#scripted-cliffcircular-demonstrator-synjaxdatacliff_demonstrator
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from synjax.data.demos import Demonstrations
from synjax.envs.cliff_circular import (
    BASE_CLIFFS,
    CLIFF_REWARD,
    GRID,
    N_CELLS,
    N_TRACK,
    PROJECTION_FLAT,
    TRACK_CELLS,
    CliffCircular,
    EnvParams,
    EnvState,
)

__all__ = [
    "DemonstratorConfig",
    "demonstrator_action",
    "generate_demonstrations",
    "cliff_episode_stats",
]

_BIG = 10_000.0
_TRACK_FLAT = (TRACK_CELLS[:, 0] * GRID + TRACK_CELLS[:, 1]).astype(np.int32)
# flat-index offset of each action's move: noop, up, right, down, left
_MOVE_OFFSETS = np.array([0, -GRID, 1, GRID, -1], dtype=np.int32)


def _track_position() -> np.ndarray:
    """(144,) int32: per walkable cell, the middle track index of its projection (an inner-ring
    corner projecting onto {i-1, i, i+1} gets i); cliff cells 0 (never used)."""
    pos = np.zeros(N_CELLS, dtype=np.int32)
    for cell in range(N_CELLS):
        idx = np.flatnonzero(PROJECTION_FLAT[cell])
        if len(idx) == 1:
            pos[cell] = idx[0]
        elif len(idx) == 3:
            s = set(idx.tolist())
            pos[cell] = next(i for i in s if (i - 1) % N_TRACK in s and (i + 1) % N_TRACK in s)
    return pos


_TRACK_POS = _track_position()


@struct.dataclass
class DemonstratorConfig:
    """Per-step probabilities of a wrong but safe move (`p_mistake`) and of a blind wrong move
    (`p_slip`, fatal onto a cliff); of walking an episode clockwise (`p_clockwise`, used by
    `generate_demonstrations`); `full_map`: it knows every extra cliff, not only its window's;
    `bfs_iters`: distance-transform sweeps (40 covers any shortest path on the 60 cells)."""

    p_mistake: float = 0.04
    p_slip: float = 0.005
    p_clockwise: float = 0.8
    full_map: bool = struct.field(pytree_node=False, default=False)
    bfs_iters: int = struct.field(pytree_node=False, default=40)


def _known_cliffs(state: EnvState, params: EnvParams, config: DemonstratorConfig) -> jax.Array:
    """bool (144,): base cliffs plus the extra cliffs the demonstrator can see."""
    base = jnp.asarray(BASE_CLIFFS.reshape(-1))
    if config.full_map:
        return state.cliffs
    half = params.obs_side // 2
    rows = jnp.arange(GRID)
    in_r = jnp.abs(rows - state.pos[0]) <= half
    in_c = jnp.abs(rows - state.pos[1]) <= half
    window = (in_r[:, None] & in_c[None, :]).reshape(-1)
    return base | (state.cliffs & window)


def _distance_to(targets: jax.Array, blocked: jax.Array, iters: int) -> jax.Array:
    """float (144,): steps from each cell to the nearest target through unblocked cells (>=
    `_BIG`: unreachable). Walkable cells are 2+ from the edge: `jnp.roll` wraps cliffs only."""
    d0 = jnp.where(targets & ~blocked, 0.0, _BIG).reshape(GRID, GRID)
    blocked2 = blocked.reshape(GRID, GRID)

    def sweep(_, d):
        nb = jnp.minimum(
            jnp.minimum(jnp.roll(d, 1, 0), jnp.roll(d, -1, 0)),
            jnp.minimum(jnp.roll(d, 1, 1), jnp.roll(d, -1, 1)),
        )
        return jnp.where(blocked2, _BIG, jnp.minimum(d, nb + 1.0))

    return jax.lax.fori_loop(0, iters, sweep, d0).reshape(-1)


def demonstrator_action(
    key: jax.Array,
    state: EnvState,
    params: EnvParams,
    config: DemonstratorConfig = DemonstratorConfig(),  # noqa: B008  (immutable)
    clockwise: bool | jax.Array = True,
) -> jax.Array:
    """The scripted demonstrator's action (int32 scalar in 0..4) for one unbatched `state`
    (`vmap` it for a batch); `clockwise`: the episode's direction (increasing track index)."""
    key_tie, key_err, key_wrong = jax.random.split(key, 3)
    cell = state.pos[0] * GRID + state.pos[1]
    known = _known_cliffs(state, params, config)
    proj = jnp.asarray(PROJECTION_FLAT)

    # The next uncredited track cell in the walking direction, after the current position
    # (at t = 0 the current cell's projection is not credited yet: it is left for the lap's end).
    step = jnp.where(clockwise, 1, -1)
    order = (jnp.asarray(_TRACK_POS)[cell] + step * jnp.arange(1, N_TRACK + 1)) % N_TRACK
    open_ = ~state.visited & ~proj[cell]
    open_ = jnp.where(open_.any(), open_, ~state.visited)
    target_idx = order[jnp.argmax(open_[order])]

    # Aim at the track cell itself unless a known cliff is on it; then at its projectors.
    track_cell = jnp.asarray(_TRACK_FLAT)[target_idx]
    on_track = jnp.zeros(N_CELLS, dtype=bool).at[track_cell].set(True)
    targets = jnp.where(known[track_cell], proj[:, target_idx], on_track)
    dist = _distance_to(targets, known, config.bfs_iters)

    next_cells = cell + jnp.asarray(_MOVE_OFFSETS[1:])
    cost = dist[next_cells] + 0.5 * jax.random.uniform(key_tie, (4,))
    best = jnp.argmin(cost)
    planned = jnp.where(cost[best] >= _BIG, 0, best + 1)

    # Errors. A mistake: one of the other moves that does not enter a cliff it can see (a
    # person rarely walks into a visible cliff). A slip: any other move, possibly fatal.
    moves = jnp.arange(1, 5)
    u = jax.random.uniform(key_err)
    slip = u < config.p_slip
    mistake = (u >= config.p_slip) & (u < config.p_slip + config.p_mistake)
    allowed = (moves != planned) & (slip | ~known[next_cells])
    pick = jax.random.uniform(key_wrong, (4,))
    wrong = moves[jnp.argmax(jnp.where(allowed, pick, -1.0))]
    use_wrong = (slip | mistake) & allowed.any()
    return jnp.where(use_wrong, wrong, planned).astype(jnp.int32)


@partial(jax.jit, static_argnames=("n_episodes", "n_steps"))
def _rollout(
    key: jax.Array,
    config: DemonstratorConfig,
    params: EnvParams,
    n_episodes: int,
    n_steps: int,
):
    env = CliffCircular()

    def episode(k):
        k_reset, k_dir, k_steps = jax.random.split(k, 3)
        _, state = env.reset_env(k_reset, params)
        clockwise = jax.random.uniform(k_dir) < config.p_clockwise

        def body(carry, k_t):
            state, alive = carry
            k_act, k_env = jax.random.split(k_t)
            obs = env.get_obs(state, params)
            act = demonstrator_action(k_act, state, params, config, clockwise)
            _, nstate, rew, terminated, _ = env.step_env(k_env, state, act, params)
            done = terminated | (nstate.time >= params.max_steps_in_episode)
            return (nstate, alive & ~done), (obs, act, rew, done, alive)

        _, rec = jax.lax.scan(body, (state, jnp.bool_(True)), jax.random.split(k_steps, n_steps))
        return rec, clockwise

    return jax.vmap(episode)(jax.random.split(key, n_episodes))


def generate_demonstrations(
    key: jax.Array,
    n_episodes: int = 100,
    config: DemonstratorConfig | None = None,
    env_params: EnvParams | None = None,
    return_directions: bool = False,
) -> Demonstrations | tuple[Demonstrations, np.ndarray]:
    """`n_episodes` whole episodes of the scripted demonstrator as `Demonstrations` (obs
    float32 (T, 25)), deterministic per key; with `return_directions` also a bool
    (n_episodes,) array, True where an episode was walked clockwise."""
    config = DemonstratorConfig() if config is None else config
    params = EnvParams() if env_params is None else env_params
    n_steps = int(params.max_steps_in_episode)
    (obs, act, rew, done, alive), clockwise = _rollout(
        key, config, params, n_episodes=int(n_episodes), n_steps=n_steps
    )
    alive = np.asarray(alive)  # (n_episodes, n_steps); each row is a prefix of True
    episode = np.broadcast_to(np.arange(n_episodes, dtype=np.int32)[:, None], alive.shape)
    demos = Demonstrations(
        obs=np.asarray(obs)[alive],
        act=np.asarray(act)[alive],
        rew=np.asarray(rew)[alive],
        done=np.asarray(done)[alive],
        episode=episode[alive],
    )
    if return_directions:
        return demos, np.asarray(clockwise)
    return demos


def cliff_episode_stats(demos: Demonstrations, max_return: float = float(N_TRACK)) -> dict:
    """CliffCircular summary of a demonstration set: episodes, mean return, full, falls, cut."""
    returns = demos.episode_returns()
    ids = demos.episode_ids()
    fell = np.zeros(demos.n_episodes, dtype=bool)
    np.logical_or.at(fell, ids, demos.rew <= CLIFF_REWARD)
    full = returns >= max_return
    return {
        "episodes": int(demos.n_episodes),
        "steps": int(demos.n_steps),
        "mean_return": float(returns.mean()),
        "full": int(full.sum()),
        "falls": int(fell.sum()),
        "truncated": int((~full & ~fell).sum()),
        "mean_length": float(demos.episode_lengths().mean()),
        "min_return": float(returns.min()),
    }


def demonstrations(
    key: jax.Array, env: Any, env_params: EnvParams, n_episodes: int
) -> Demonstrations:
    """The registry's demonstrator for CliffCircular ids (`synjax.registry.EnvRow`)."""
    return generate_demonstrations(key, n_episodes, env_params=env_params)
