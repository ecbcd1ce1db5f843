"""CliffCircular: the paper's 12 x 12 grid track-following task, as a gymnax 1.0 environment.

The rules are ../shared/spec/cliff_circular.md exactly (summary in docs/environments.md).
Cells are `(row, col)`, flat index `row * 12 + col`; the tables are NumPy constants built at
import.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

GRID = 12
N_CELLS = GRID * GRID
CLIFF_REWARD = -100.0
NUM_ACTIONS = 5
ACTION_NAMES = ("noop", "up", "right", "down", "left")
# (d_row, d_col) per action
ACTION_DELTAS = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int32)

TRACK_CELLS = np.array(
    [(3, c) for c in range(3, 9)]
    + [(r, 8) for r in range(4, 9)]
    + [(8, c) for c in range(7, 2, -1)]
    + [(r, 3) for r in range(7, 3, -1)],
    dtype=np.int32,
)
N_TRACK = len(TRACK_CELLS)  # 20


def _base_cliffs() -> np.ndarray:
    cliff = np.zeros((GRID, GRID), dtype=bool)
    cliff[:2, :] = cliff[-2:, :] = True
    cliff[:, :2] = cliff[:, -2:] = True
    cliff[5:7, 5:7] = True
    return cliff


def _projection(walkable: np.ndarray) -> np.ndarray:
    """(GRID, GRID, N_TRACK) bool: the track cells each walkable cell projects onto (the
    spec's table, derived from Manhattan distances)."""
    proj = np.zeros((GRID, GRID, N_TRACK), dtype=bool)
    between = np.abs(TRACK_CELLS[:, None] - TRACK_CELLS[None]).sum(-1)  # track-to-track dist
    for r, c in zip(*np.nonzero(walkable), strict=True):
        dist = np.abs(TRACK_CELLS - np.array([r, c])).sum(axis=1)
        if (dist == 0).any():
            proj[r, c] = dist == 0
        elif (dist == 1).sum() == 2:
            pair = np.flatnonzero(dist == 1)
            proj[r, c] = (dist == 1) | ((dist == 2) & (between[:, pair] == 1).all(axis=1))
        elif (dist == 1).any():
            proj[r, c] = dist == 1
        else:
            proj[r, c] = dist == 2
    return proj


BASE_CLIFFS = _base_cliffs()
WALKABLE = ~BASE_CLIFFS
WALKABLE_FLAT = np.flatnonzero(WALKABLE).astype(np.int32)  # (60,) flat indices, row-major
N_WALKABLE = len(WALKABLE_FLAT)
NO_CLIFF = N_CELLS + 1  # an extra-cliff slot that matches no cell
UNROLLED_DRAWS = 4  # up to this many extra cliffs, resets draw by unrolled index skips
PROJECTION = _projection(WALKABLE)
PROJECTION_FLAT = PROJECTION.reshape(N_CELLS, N_TRACK)


@struct.dataclass
class EnvState(environment.EnvState):
    """One episode: `pos` int32 (2,) (row, col); `extra` int32 (n_extra_cliffs,) flat cells
    (`NO_CLIFF` in unused slots); `visited` bool (20,); `time` int32 steps taken."""

    pos: jax.Array
    extra: jax.Array
    visited: jax.Array
    time: int

    @property
    def cliffs(self) -> jax.Array:
        """bool (..., 144): the cliff map with the extra cliffs, flat."""
        return _is_cliff(jnp.arange(N_CELLS), jnp.asarray(self.extra)[..., None, :])


@struct.dataclass
class EnvParams(environment.EnvParams):
    """`obs_side` and `n_extra_cliffs` set shapes, so they are static."""

    n_extra_cliffs: int = struct.field(pytree_node=False, default=2)
    max_steps_in_episode: int = 128
    obs_side: int = struct.field(pytree_node=False, default=5)


class CliffCircular(environment.Environment[EnvState, EnvParams]):
    """The CliffCircular grid world."""

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @property
    def name(self) -> str:
        return "CliffCircular-v0"

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(NUM_ACTIONS)

    def observation_space(self, params: EnvParams) -> spaces.Box:
        n = params.obs_side * params.obs_side
        return spaces.Box(0.0, 1.0, (n,), jnp.float32)

    def state_space(self, params: EnvParams) -> spaces.Dict:
        return spaces.Dict(
            {
                "pos": spaces.Box(0, GRID - 1, (2,), jnp.int32),
                "extra": spaces.Box(0, NO_CLIFF, (params.n_extra_cliffs,), jnp.int32),
                "visited": spaces.Box(0, 1, (N_TRACK,), jnp.bool_),
                "time": spaces.Discrete(params.max_steps_in_episode + 1),
            }
        )

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """The spec's reset: `n_extra_cliffs` cells without replacement, then the start.

        Draw j picks the r_j-th free walkable cell, r_j uniform: one random word per draw and
        no sort, since auto-reset computes a reset at every step.
        """
        n = params.n_extra_cliffs
        spans = jnp.arange(N_WALKABLE, N_WALKABLE - n - 1, -1, dtype=jnp.uint32)
        r = _uniform_below(jax.random.bits(key, (n + 1,), jnp.uint32), spans)
        walk = jnp.asarray(WALKABLE_FLAT)
        if n <= UNROLLED_DRAWS:  # a few scalar ops per draw, and no scatter
            taken: list[jax.Array] = []  # ascending
            for j in range(n):
                taken = _sorted_insert(taken, _nth_free(r[j], taken))
            extra = walk[jnp.stack(taken)] if n else jnp.zeros((0,), jnp.int32)
            start = walk[_nth_free(r[n], taken)]
        else:  # one pass over the walkable cells per draw

            def draw(taken, rj):
                pick = jnp.argmax(jnp.cumsum(~taken) > rj)
                return taken.at[pick].set(True), None

            taken, _ = jax.lax.scan(draw, jnp.zeros((N_WALKABLE,), bool), r[:n])
            extra = walk[jnp.nonzero(taken, size=n)[0]]
            start = walk[jnp.argmax(jnp.cumsum(~taken) > r[n])]
        state = EnvState(
            pos=jnp.stack([start // GRID, start % GRID]).astype(jnp.int32),
            extra=extra.astype(jnp.int32),
            visited=jnp.zeros((N_TRACK,), dtype=bool),
            time=jnp.int32(0),
        )
        return self.get_obs(state, params), state

    def step(
        self,
        key: jax.Array,
        state: EnvState,
        action: int | jax.Array,
        params: EnvParams | None = None,
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """gymnax's auto-reset step, with the reset drawn from `key` itself (the dynamics use
        no randomness, so splitting it would only cost a hash) and one window per step unless
        `info["final_observation"]` is read."""
        params = self.default_params if params is None else params
        obs_st, state_st, reward, terminated, info = self.step_env(key, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        _, state_re = self.reset_env(key, params)
        state = jax.tree.map(lambda x, y: jax.lax.select(done, x, y), state_re, state_st)
        obs = self.get_obs(state, params)
        info = {
            **info,
            "terminated": terminated,
            "truncated": truncated,
            "final_observation": obs_st,
        }
        return obs, state, reward, terminated, truncated, info

    def step_env(
        self, key: jax.Array, state: EnvState, action: int | jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        pos = state.pos + jnp.asarray(ACTION_DELTAS)[action]
        pos = jnp.clip(pos, 0, GRID - 1)  # never binds from a walkable cell; keeps indices valid
        cell = pos[0] * GRID + pos[1]
        fell = _is_cliff(cell, state.extra)
        new = jnp.asarray(PROJECTION_FLAT)[cell] & ~state.visited & ~fell
        visited = state.visited | new
        reward = jnp.where(fell, CLIFF_REWARD, new.sum().astype(jnp.float32))
        state = EnvState(pos=pos, extra=state.extra, visited=visited, time=state.time + 1)
        terminated = jnp.logical_or(fell, visited.all())
        obs = self.get_obs(state, params)
        return (
            jax.lax.stop_gradient(obs),
            jax.lax.stop_gradient(state),
            reward,
            terminated,
            {"discount": 1.0 - terminated.astype(jnp.float32)},
        )

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        """The cliff window around the agent, from two precomputed per-cell tables (off-grid
        reads as cliff) plus the extra cliffs."""
        side = (params or self.default_params).obs_side
        cell = state.pos[0] * GRID + state.pos[1]
        index = jnp.asarray(_window_index(side))[cell]
        base = jnp.asarray(_window_base_cliffs(side))[cell]
        extra = (index[..., None] == jnp.asarray(state.extra)[..., None, :]).any(axis=-1)
        return (base | extra).astype(jnp.float32)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.logical_or(
            _is_cliff(state.pos[0] * GRID + state.pos[1], state.extra), state.visited.all()
        )


# The base cliff map plus cell N_CELLS (off the grid), a cliff
_BASE_PADDED = np.concatenate([BASE_CLIFFS.reshape(-1), [True]])


def _is_cliff(cells: jax.Array, extra: jax.Array) -> jax.Array:
    """Whether each flat cell of `cells` (any shape) is a base, off-grid or `extra` cliff."""
    cells = jnp.asarray(cells)
    return jnp.asarray(_BASE_PADDED)[cells] | (cells[..., None] == extra).any(axis=-1)


def _uniform_below(words: jax.Array, spans: jax.Array) -> jax.Array:
    """`floor(words * spans / 2^32)` as int32: uint32 words to integers uniform on [0, span)
    (bias below span / 2^32), exact in uint32 from 16-bit halves (spans < 2^16)."""
    hi, lo = words >> 16, words & 0xFFFF
    t = hi * spans + ((lo * spans) >> 16)
    return (t >> 16).astype(jnp.int32)


@functools.cache
def _window_base_cliffs(side: int) -> np.ndarray:
    """(N_CELLS, side * side) bool: the base cliffs of each cell's window."""
    return _BASE_PADDED[_window_index(side)]


@functools.cache
def _window_index(side: int) -> np.ndarray:
    """(N_CELLS, side * side) int32: each cell's window, row-major, N_CELLS off the grid."""
    row, col = np.divmod(np.arange(N_CELLS), GRID)
    d_row, d_col = np.divmod(np.arange(side * side), side)
    r = row[:, None] + d_row[None] - side // 2
    c = col[:, None] + d_col[None] - side // 2
    inside = (r >= 0) & (r < GRID) & (c >= 0) & (c < GRID)
    return np.where(inside, r * GRID + c, N_CELLS).astype(np.int32)


def _nth_free(r: jax.Array, taken: list[jax.Array]) -> jax.Array:
    """The r-th index not in `taken` (traced scalars, ascending)."""
    for t in taken:
        r = r + (r >= t).astype(r.dtype)
    return r


def _sorted_insert(ascending: list[jax.Array], value: jax.Array) -> list[jax.Array]:
    """`ascending` (traced scalars) with `value` inserted in order."""
    out = []
    for t in ascending:
        out.append(jnp.minimum(t, value))
        value = jnp.maximum(t, value)
    return out + [value]


def make_state(pos, extra=(), visited=(), time: int = 0, n_extra_cliffs: int = 2) -> EnvState:
    """A hand-made state: agent at `pos`, extra cliffs at `(row, col)` cells, `visited` track
    indices; shaped for an env with `n_extra_cliffs` so it can meet that env's resets."""
    cells = [r * GRID + c for r, c in extra]
    cells += [NO_CLIFF] * max(0, n_extra_cliffs - len(cells))
    vis = np.zeros(N_TRACK, dtype=bool)
    vis[list(visited)] = True
    return EnvState(
        pos=jnp.array(pos, dtype=jnp.int32),
        extra=jnp.array(cells, dtype=jnp.int32).reshape(-1),
        visited=jnp.asarray(vis),
        time=jnp.int32(time),
    )


# Rendering (host side)

_TRACK_INDEX = {(int(r), int(c)): i for i, (r, c) in enumerate(TRACK_CELLS)}


def render_text(state: EnvState) -> str:
    """One state as text: `#` base cliff, `X` extra, `A` agent, `*` / `o` visited / unvisited
    track, `.` walkable."""
    pos = tuple(int(v) for v in np.asarray(state.pos))
    cliffs = np.asarray(state.cliffs).reshape(GRID, GRID)
    visited = np.asarray(state.visited)
    rows = []
    for r in range(GRID):
        line = []
        for c in range(GRID):
            if (r, c) == pos:
                ch = "A"
            elif BASE_CLIFFS[r, c]:
                ch = "#"
            elif cliffs[r, c]:
                ch = "X"
            elif (r, c) in _TRACK_INDEX:
                ch = "*" if visited[_TRACK_INDEX[(r, c)]] else "o"
            else:
                ch = "."
            line.append(ch)
        rows.append(" ".join(line))
    rows.append(f"t={int(state.time)} visited={int(visited.sum())}/{N_TRACK}")
    return "\n".join(rows)


COLOURS = {
    "cliff": (60, 60, 70),
    "extra_cliff": (200, 60, 40),
    "walkable": (235, 235, 225),
    "track": (170, 200, 235),
    "visited": (70, 150, 90),
    "agent": (240, 190, 20),
}


def render_rgb(state: EnvState, cell_px: int = 16) -> np.ndarray:
    """A top-down RGB picture of one state: uint8 (12 * cell_px, 12 * cell_px, 3)."""
    cliffs = np.asarray(state.cliffs).reshape(GRID, GRID)
    visited = np.asarray(state.visited)
    img = np.empty((GRID, GRID, 3), dtype=np.uint8)
    img[:] = COLOURS["walkable"]
    img[BASE_CLIFFS] = COLOURS["cliff"]
    img[cliffs & ~BASE_CLIFFS] = COLOURS["extra_cliff"]
    for i, (r, c) in enumerate(TRACK_CELLS):
        if not cliffs[r, c]:
            img[r, c] = COLOURS["visited"] if visited[i] else COLOURS["track"]
    r, c = (int(v) for v in np.asarray(state.pos))
    img[r, c] = COLOURS["agent"]
    img = np.kron(img, np.ones((cell_px, cell_px, 1), dtype=np.uint8))
    img[::cell_px, :] = img[:, ::cell_px] = 128  # grid lines
    return img


def make_cliff_circular(**overrides: Any) -> tuple[CliffCircular, EnvParams]:
    """`synjax.make("CliffCircular-v0", **overrides)`: overrides are `EnvParams` fields."""
    known = set(EnvParams.__dataclass_fields__)
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(
            f"unknown CliffCircular parameter(s) {sorted(unknown)}; expected some of {sorted(known)}"
        )
    for name, value in overrides.items():
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
            raise ValueError(f"{name} = {value!r}: expected an int")
    params = EnvParams(**overrides)
    if params.obs_side < 1 or params.obs_side % 2 == 0:
        raise ValueError(f"obs_side must be a positive odd int, got {params.obs_side}")
    if not 1 <= params.max_steps_in_episode < 2**31:
        raise ValueError(
            f"max_steps_in_episode = {params.max_steps_in_episode}: expected a positive int "
            "(steps before an episode is truncated)"
        )
    if not 0 <= int(params.n_extra_cliffs) <= N_WALKABLE - 1:
        raise ValueError(
            f"n_extra_cliffs must be in [0, {N_WALKABLE - 1}], got {params.n_extra_cliffs}"
        )
    return CliffCircular(), params


def frame_fn(env: CliffCircular, params: EnvParams):
    """The registry's frame: `render_rgb`."""
    return render_rgb
