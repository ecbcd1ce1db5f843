"""CliffCircular: the paper's 12 x 12 grid track-following task, as a gymnax 1.0 environment.

Rules (exactly those of the reference environment):

* Grid 12 x 12, cell `(row, col)`, flat index `row * 12 + col`. Base cliffs are the two-cell
  border and the central 2 x 2 block; the 60 walkable cells form three rings.
* The track is the 20-cell middle ring, indexed clockwise from (3, 3). Every walkable cell
  projects onto 1 or 3 track cells (`PROJECTION`, a fixed table that ignores extra cliffs).
* Reset: 2 extra cliffs drawn without replacement from the 60 walkable cells, then a start cell
  drawn uniformly from the remaining walkable ones; nothing is credited at reset.
* Observation: the 5 x 5 cliff window centred on the agent, row-major, 1 = cliff (float32).
* Actions `Discrete(5)`: 0 no-op, 1 up, 2 right, 3 down, 4 left.
* Step: move; a cliff gives -100 and terminates; otherwise the projected track cells are
  marked visited and the reward is how many were new (a first-step no-op credits the start
  cell). Terminated when all 20 are visited; truncated after `max_steps_in_episode` (128).

All tables are NumPy constants computed once at import and closed over by the jitted code.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from synjax.registry import register

GRID = 12
N_CELLS = GRID * GRID
CLIFF_REWARD = -100.0
NUM_ACTIONS = 5
ACTION_NAMES = ("noop", "up", "right", "down", "left")
# (d_row, d_col) per action, in the order above.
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
    """(GRID, GRID, N_TRACK) bool: the track cells each walkable cell projects onto.

    A track cell maps to itself; any other walkable cell to the track cells at Manhattan
    distance 1. The four outer-ring corners have none and take the one at distance 2; the four
    inner-ring corners have two, and also take the track corner between them (the cell at
    distance 1 from both), so they project onto three.
    """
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
PROJECTION = _projection(WALKABLE)
PROJECTION_FLAT = PROJECTION.reshape(N_CELLS, N_TRACK)


@struct.dataclass
class EnvState(environment.EnvState):
    """State of one episode.

    Attributes:
        pos: int32 (2,), the agent's (row, col).
        cliffs: bool (144,), the cliff map with this episode's extra cliffs, flat row-major.
        visited: bool (20,), track cells credited so far.
        time: int32, steps taken in this episode.
    """

    pos: jax.Array
    cliffs: jax.Array
    visited: jax.Array
    time: int


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Parameters. `obs_side` gives the observation's shape, so it is static (not traced)."""

    n_extra_cliffs: int = 2
    max_steps_in_episode: int = 128
    obs_side: int = struct.field(pytree_node=False, default=5)


class CliffCircular(environment.Environment[EnvState, EnvParams]):
    """The CliffCircular grid world (see the module docstring for the exact rules)."""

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
                "cliffs": spaces.Box(0, 1, (N_CELLS,), jnp.bool_),
                "visited": spaces.Box(0, 1, (N_TRACK,), jnp.bool_),
                "time": spaces.Discrete(params.max_steps_in_episode + 1),
            }
        )

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        key_cliff, key_start = jax.random.split(key)
        # Extra cliffs: the n walkable cells with the smallest uniform keys (uniform sampling
        # without replacement that also works when n is traced).
        u = jax.random.uniform(key_cliff, (N_WALKABLE,))
        # rank[i] = #{j : u[j] < u[i]} (ties broken by index), as argsort(argsort(u)) but
        # without two sorts: the reset runs at every step under gymnax's auto-reset.
        idx = jnp.arange(N_WALKABLE)
        before = (u[None, :] < u[:, None]) | ((u[None, :] == u[:, None]) & (idx[None] < idx[:, None]))
        rank = before.sum(axis=1)
        extra = rank < params.n_extra_cliffs
        cliffs = jnp.asarray(BASE_CLIFFS.reshape(-1)).at[WALKABLE_FLAT].set(extra)
        # Start: uniform over the remaining walkable cells.
        g = jax.random.uniform(key_start, (N_WALKABLE,))
        start = jnp.asarray(WALKABLE_FLAT)[jnp.argmax(jnp.where(extra, -1.0, g))]
        state = EnvState(
            pos=jnp.stack([start // GRID, start % GRID]).astype(jnp.int32),
            cliffs=cliffs,
            visited=jnp.zeros((N_TRACK,), dtype=bool),
            time=jnp.int32(0),
        )
        return self.get_obs(state, params), state

    def step_env(
        self, key: jax.Array, state: EnvState, action: int | jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        pos = state.pos + jnp.asarray(ACTION_DELTAS)[action]
        pos = jnp.clip(pos, 0, GRID - 1)  # never binds from a walkable cell; keeps indices valid
        cell = pos[0] * GRID + pos[1]
        fell = state.cliffs[cell]
        new = jnp.asarray(PROJECTION_FLAT)[cell] & ~state.visited & ~fell
        visited = state.visited | new
        reward = jnp.where(fell, CLIFF_REWARD, new.sum().astype(jnp.float32))
        state = EnvState(pos=pos, cliffs=state.cliffs, visited=visited, time=state.time + 1)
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
        side = (params or self.default_params).obs_side
        half = side // 2
        grid = jnp.pad(state.cliffs.reshape(GRID, GRID), half, constant_values=True)
        window = jax.lax.dynamic_slice(grid, (state.pos[0], state.pos[1]), (side, side))
        return window.reshape(-1).astype(jnp.float32)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.logical_or(state.cliffs[state.pos[0] * GRID + state.pos[1]], state.visited.all())


def make_state(pos, extra=(), visited=(), time: int = 0) -> EnvState:
    """A hand-made state: agent at `pos` (row, col), extra cliffs at the `(row, col)` cells in
    `extra`, the track indices in `visited` already credited, `time` steps taken."""
    cliffs = BASE_CLIFFS.copy()
    for r, c in extra:
        cliffs[r, c] = True
    vis = np.zeros(N_TRACK, dtype=bool)
    vis[list(visited)] = True
    return EnvState(
        pos=jnp.array(pos, dtype=jnp.int32),
        cliffs=jnp.asarray(cliffs.reshape(-1)),
        visited=jnp.asarray(vis),
        time=jnp.int32(time),
    )


# ---------------------------------------------------------------------------------------------
# Rendering (host side, for humans and figures)

_TRACK_INDEX = {(int(r), int(c)): i for i, (r, c) in enumerate(TRACK_CELLS)}


def render_text(state: EnvState) -> str:
    """A text picture of one (unbatched) state.

    `#` base cliff, `X` extra cliff, `A` agent, `*` visited track cell, `o` unvisited track
    cell, `.` other walkable cell.
    """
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
    params = EnvParams(**overrides)
    if params.obs_side < 1 or params.obs_side % 2 == 0:
        raise ValueError(f"obs_side must be a positive odd int, got {params.obs_side}")
    if not 0 <= int(params.n_extra_cliffs) <= N_WALKABLE - 1:
        raise ValueError(
            f"n_extra_cliffs must be in [0, {N_WALKABLE - 1}], got {params.n_extra_cliffs}"
        )
    return CliffCircular(), params


register("CliffCircular-v0", make_cliff_circular)
