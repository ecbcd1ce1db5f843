"""River following as a gymnax 1.0 environment: the reference rules exactly, rendered in JAX.

A drone camera flies along a closed river (`geometry`) and sees only its camera image (or a
privileged state vector). The rules, where they differ from the reference Unity build, and the
observations: docs/environments.md ("River-v0", "The rules exactly").
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from synjax.envs.river import geometry
from synjax.envs.river.geometry import River
from synjax.envs.river.looks import Look, LookRanges, draw_look, look_ranges
from synjax.envs.river.render import CAMERA_METHODS, Renderer
from synjax.envs.river.world import MAX_WORLD_CELLS, build_world
from synjax.envs.spaces import MultiDiscrete
from synjax.envs.state_obs import StateObsEnv

NVEC = (3, 3, 3, 3)
NOTHING = 1
ALT_MIN, ALT_MAX = 1.0, 15.0
IDLE_LIMIT = 50
SEAM_SPAN = 100  # a recorded span wider than this crossed the seam (the reference's constant)
HEADING_LIMIT_DEG = 75.0  # fails when more than 75 deg off the river line (15 of the normal)
RESET_SLACK_DEG = 45.0  # reset yaw: within 75 - 45 = 30 deg of the river line
YAW_STEP_DEG = 10.0
FORWARD_STEP = 1.0
SIDE_STEP = 0.5
ALT_STEP = 1.0
STEP_REACH = float(np.hypot(FORWARD_STEP, SIDE_STEP))  # the farthest (m) one step moves in (x, z)
AGENT_HALF = 0.25  # the drone's 0.5 m box
LAP_REWARD = 10.0
FAIL_REWARD = -1.0
RESET_POS_CANDIDATES = 64
LOOK_STREAM = 0x100C  # a reset's look: its key folded with this, so the start is unchanged
RESET_YAW_CANDIDATES = 128
BAND_M = 2.0  # horizontal bands of the polygon test's edge table
CELL_M = 1.0  # cells of the reset's proposal
FALLBACK_ALT = 2.0
STATE_DIM = 12
LOOKAHEAD_M = (5.0, 10.0, 20.0)
OBS_MODES = ("rgb", "state", "latent")
# What the scripted follower reads of a river (`follower`: its look-ahead, and the short
# segments next to the seam that make it careful there).
FOLLOWER_LOOKAHEAD_M = 5.0
SEAM_WINDOW = 4  # centreline points either side of the seam
SHORT_SEGMENT_M = 1.5

MAX_IMG_SIDE = 512  # pixels: a rollout of 16 envs x 1024 steps of 512 x 512 frames is 12 GiB
RIVER_OPTIONS = (
    "river, river_path, segment_length, bridges, world_res, world_seed, camera, img_size, randomize"
)

# info["event"] codes: why the step ended (0 = it did not).
EVENT_NONE, EVENT_BRIDGE, EVENT_IDLE, EVENT_OUT, EVENT_HEADING, EVENT_NO_PROGRESS, EVENT_LAP = (
    range(7)
)
EVENT_NAMES = ("none", "bridge", "idle", "out_of_volume", "heading", "no_progress", "lap")


@struct.dataclass
class EnvState(environment.EnvState):
    """State of one episode.

    Attributes:
        pos: float32 (2,), the drone's (x, z) in the river's local coordinates (those of
            `river.points`; a river file's are re-centred: file = local + `river.origin`).
        alt: float32, its height above `y_water` (world y = y_water + alt).
        yaw: float32, degrees in [0, 360).
        visited: bool (N,), segments credited so far.
        progressed: bool, whether progress has been recorded in this episode.
        last_pair: int32 (2,), the nearest pair at the last recorded progress.
        idle: int32, the idle / no-progress counter.
        time: int32, steps taken in this episode.
        look: the camera's `Look` of this episode (None: the canonical look).
    """

    pos: jax.Array
    alt: jax.Array
    yaw: jax.Array
    visited: jax.Array
    progressed: jax.Array
    last_pair: jax.Array
    idle: jax.Array
    time: int
    look: Look | None = None


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Parameters. The observation mode and image size fix shapes, so they are static;
    `looks` (None: the canonical look) are the ranges each reset draws the camera's look from
    (`synjax.envs.river.looks`)."""

    max_steps_in_episode: int = 1000
    obs_mode: str = struct.field(pytree_node=False, default="rgb")
    img_height: int = struct.field(pytree_node=False, default=64)
    img_width: int = struct.field(pytree_node=False, default=64)
    looks: LookRanges | None = None

    def for_evaluation(self) -> EnvParams:
        """The params evaluations use: the canonical look (training may randomize it)."""
        return self.replace(looks=None)


def river_params(
    img_size: int | None = None,
    world_res: Any = 0.5,
    encoder_path: Any = None,
    options: str = RIVER_OPTIONS,
    randomize: Any = False,
    **overrides: Any,
) -> EnvParams:
    """The `EnvParams` of a River id's keyword overrides (`img_size` sets both sides), each
    checked: one clear error naming the value (`options`: the id's other keywords, for the
    error on an unknown one). `world_res` and `encoder_path` are checked here too.
    `randomize`: False (the canonical look), True (looks drawn from the default ranges) or a
    dict of ranges ({field: (low, high)}, `looks.look_ranges`)."""
    known = set(EnvParams.__dataclass_fields__) - {"looks"}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(
            f"unknown River parameter(s) {sorted(unknown)}; expected some of {sorted(known)} "
            f"or {options}"
        )
    if img_size is not None:
        overrides.setdefault("img_height", img_size)
        overrides.setdefault("img_width", img_size)
    for name in ("img_height", "img_width", "max_steps_in_episode"):
        value = overrides.get(name)
        if value is not None and (
            not isinstance(value, (int, np.integer)) or isinstance(value, bool)
        ):
            shown = "img_size" if img_size is not None and name != "max_steps_in_episode" else name
            raise ValueError(f"{shown} = {value!r}: expected an int")
    if isinstance(randomize, dict):
        overrides["looks"] = look_ranges(randomize)
    elif randomize is True:
        overrides["looks"] = look_ranges()
    elif randomize is not False:
        raise ValueError(
            f"randomize = {randomize!r}: expected True, False or a dict of look ranges"
        )
    params = EnvParams(**overrides)
    if params.obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {params.obs_mode!r}")
    if params.looks is not None and params.obs_mode == "state":
        raise ValueError("randomize changes the camera's look; obs_mode='state' has no camera")
    if params.obs_mode == "latent":  # the rgb env through a frozen VAE encoder (synjax.vision)
        raise ValueError(
            "obs_mode='latent' wraps the rgb env in synjax.vision.latent: build it "
            "with synjax.make('River-v0', obs_mode='latent', encoder_path=...)"
        )
    if encoder_path is not None:
        raise ValueError("encoder_path is only used with obs_mode='latent'")
    if not (8 <= params.img_height <= MAX_IMG_SIDE and 8 <= params.img_width <= MAX_IMG_SIDE):
        raise ValueError(
            f"image sides {params.img_height}x{params.img_width}: expected 8 to {MAX_IMG_SIDE} "
            "pixels (a frame's memory grows with its area, per env and per rollout step)"
        )
    if int(params.max_steps_in_episode) < 1:
        raise ValueError("max_steps_in_episode must be >= 1")
    try:
        res_ok = math.isfinite(float(world_res)) and float(world_res) > 0
    except (TypeError, ValueError):
        res_ok = False
    if not res_ok:
        raise ValueError(f"world_res must be a positive number of metres, got {world_res!r}")
    return params


def wrap_deg(a):
    """Degrees into [-180, 180)."""
    return jnp.mod(a + 180.0, 360.0) - 180.0


@struct.dataclass
class RiverTables:
    """The per-river arrays and numbers that the rules, the `state` observation and the
    scripted policies read (NumPy and Python numbers for one river, `river_tables`). A bank of
    rivers (`synjax.envs.river.bank`) stacks them, padded to its largest river, and a step
    reads its river's row: padding never changes a result (far-away points, edges that
    straddle nothing, boxes that touch nothing, segments credited from the start).

    Attributes:
        n_segments: N. p_xz, t_xz, n_xz (N + 1, 2): centreline points, unit tangents and
            normals in (x, z); t_yaw (N + 1,) the tangents' headings; widths (N + 1,);
            bridge_gap (N + 1,): the state observation's distance to the next bridge.
        y_water: the water level. band_z0, n_bands, bands (n_bands, M, 4): the polygon's
            edges by horizontal bands (`_edge_bands`). cells (n_cells, 2): the reset's cover.
        boxes (B, 10): bridge boxes (`geometry.bridge_boxes`, float32), box_rel_y (B,) their
            centres' heights above the water. lookahead (3,): the state observation's
            look-ahead in points.
        follow_step: the follower's look-ahead in points; seg_mean: the mean segment length;
            needs_care: short segments next to the seam (`follower.needs_care`).
        state_low, state_high (STATE_DIM,): bounds of the state observation.
    """

    n_segments: Any
    p_xz: Any
    t_xz: Any
    t_yaw: Any
    n_xz: Any
    widths: Any
    bridge_gap: Any
    y_water: Any
    band_z0: Any
    n_bands: Any
    bands: Any
    cells: Any
    n_cells: Any
    boxes: Any
    box_rel_y: Any
    lookahead: Any
    follow_step: Any
    seg_mean: Any
    needs_care: Any
    state_low: Any
    state_high: Any


def river_tables(river: River) -> RiverTables:
    """The `RiverTables` of one river (NumPy float32 arrays, Python numbers)."""
    n = river.n_segments
    f32 = np.float32
    t = river.tangents[:, [0, 2]]
    band_z0, bands = _edge_bands(river.polygon)
    cells = _cover_cells(river)
    state_low, state_high = _state_obs_bounds(river)
    boxes = geometry.bridge_boxes(river)
    seg_mean = river.length / n
    # Downstream arc-length distance from each point to the next bridge.
    s = river.arclength[:n]
    if river.bridges:
        sb = river.arclength[[b.index for b in river.bridges]]
        gap = np.mod(sb[None, :] - s[:, None], river.length).min(axis=1)
    else:
        gap = np.full(n, np.inf)
    gap = np.concatenate([gap, gap[:1]])
    seg = np.diff(river.arclength)
    near_seam = np.concatenate([seg[: SEAM_WINDOW + 1], seg[-SEAM_WINDOW - 1 :]])
    return RiverTables(
        n_segments=n,
        p_xz=river.points[:, [0, 2]].astype(f32),
        t_xz=(t / np.linalg.norm(t, axis=1, keepdims=True)).astype(f32),
        t_yaw=np.degrees(np.arctan2(t[:, 0], t[:, 1])).astype(f32),
        n_xz=river.normals[:, [0, 2]].astype(f32),
        widths=river.widths.astype(f32),
        bridge_gap=np.minimum(gap / 100.0, 1.0).astype(f32),
        y_water=float(river.y_water),
        band_z0=band_z0,
        n_bands=len(bands),
        bands=bands,
        cells=cells,
        n_cells=len(cells),
        boxes=boxes.astype(f32),
        box_rel_y=(boxes[:, 1] - river.y_water).astype(f32),
        lookahead=np.array([max(1, round(d / seg_mean)) for d in LOOKAHEAD_M], np.int32),
        follow_step=max(1, round(FOLLOWER_LOOKAHEAD_M / seg_mean)),
        seg_mean=seg_mean,
        needs_care=bool(near_seam.min() < SHORT_SEGMENT_M),
        state_low=state_low,
        state_high=state_high,
    )


class RiverSpaces:
    """The action, observation and state spaces of a River env (one river or a bank): from its
    `_state_low`, `_state_high` (the state observation's bounds) and `_visited_len`."""

    @property
    def num_actions(self) -> int:
        return int(np.prod(NVEC))

    def action_space(self, params: EnvParams | None = None) -> MultiDiscrete:
        return MultiDiscrete(NVEC)

    def observation_space(self, params: EnvParams) -> spaces.Box:
        if params.obs_mode == "rgb":
            return spaces.Box(0, 255, (params.img_height, params.img_width, 3), jnp.uint8)
        if params.obs_mode == "state":
            return spaces.Box(self._state_low, self._state_high, (STATE_DIM,), jnp.float32)
        raise NotImplementedError(f"obs_mode {params.obs_mode!r} is not implemented yet")

    def state_space(self, params: EnvParams) -> spaces.Dict:
        n = self._visited_len
        return spaces.Dict(
            {
                "pos": spaces.Box(-jnp.inf, jnp.inf, (2,), jnp.float32),
                "alt": spaces.Box(ALT_MIN, ALT_MAX, (), jnp.float32),
                "yaw": spaces.Box(0.0, 360.0, (), jnp.float32),
                "visited": spaces.Box(0, 1, (n,), jnp.bool_),
                "progressed": spaces.Discrete(2),
                "last_pair": spaces.Box(0, n, (2,), jnp.int32),
                "idle": spaces.Discrete(IDLE_LIMIT + 2),
                "time": spaces.Discrete(params.max_steps_in_episode + 1),
            }
        )


class RiverEnv(RiverSpaces, StateObsEnv):
    """The River environment for one river (rules: docs/environments.md).

    A `StateObsEnv`: `step` is gymnax's, and `step_lazy` renders one image per step.

    Args:
        river: the segment table (`geometry.load_river(...)`).
        world_res: raster resolution (m) of the rendered world.
        world_seed: seed of the procedural scenery (trees, rocks).
        camera: how the camera finds terrain hits, "profiles" (default) or "march"
            (`synjax.envs.river.render`: the same picture, "march" several times slower).
    """

    def __init__(
        self, river: River, world_res: float = 0.5, world_seed: int = 0, camera: str = "profiles"
    ):
        super().__init__()
        if camera not in CAMERA_METHODS:
            raise ValueError(f"camera must be one of {CAMERA_METHODS}, got {camera!r}")
        self.camera = camera
        _check_cover_size(river)
        self.river = river
        self.world_res = float(world_res)
        self.world_seed = int(world_seed)
        f32 = np.float32
        self._poly = river.polygon.astype(f32)
        self._bbox = np.array(
            [
                river.polygon[:, 0].min(),
                river.polygon[:, 0].max(),
                river.polygon[:, 1].min(),
                river.polygon[:, 1].max(),
            ],
            dtype=f32,
        )
        self._use_tables(river_tables(river))

    def _use_tables(self, tables: RiverTables) -> None:
        """Read the river from `tables` (NumPy for one river; a bank's row, traced)."""
        self.tables = tables
        self.n_segments = tables.n_segments
        self._visited_len = int(np.shape(tables.p_xz)[0]) - 1  # N, or a bank's largest N
        self._p_xz, self._t_xz, self._t_yaw = tables.p_xz, tables.t_xz, tables.t_yaw
        self._n_xz, self._widths, self._bridge_gap = tables.n_xz, tables.widths, tables.bridge_gap
        self.y_water = tables.y_water
        self._band_z0, self._n_bands, self._bands = tables.band_z0, tables.n_bands, tables.bands
        self._cells, self._n_cells = tables.cells, tables.n_cells
        self._boxes, self._box_rel_y = tables.boxes, tables.box_rel_y
        self._lookahead = tables.lookahead
        self._follow_step, self._seg_mean = tables.follow_step, tables.seg_mean
        self._needs_care = tables.needs_care
        self._state_low, self._state_high = tables.state_low, tables.state_high

    @classmethod
    def over_tables(
        cls, tables: RiverTables, renderer: Any, camera: str, world_res: float, world_seed: int
    ) -> RiverEnv:
        """A `RiverEnv` that reads its river from `tables` (a bank's row inside a traced step)
        and renders with `renderer`: the rules are this class's, unchanged. It has no `River`
        behind it (`river` is None)."""
        env = cls.__new__(cls)
        StateObsEnv.__init__(env)
        env.camera, env.world_res, env.world_seed, env.river = camera, world_res, world_seed, None
        env._use_tables(tables)
        env.__dict__["renderer"] = renderer  # over the cached property
        return env

    def river_env(self, state: EnvState, params: Any = None) -> RiverEnv:
        """The `RiverEnv` that `state` lives in: this one (a bank's is its river's)."""
        return self

    def distinct(self, values: jax.Array) -> jax.Array:
        """Per-point values (N + 1, or a bank's padded length) with all but the N distinct
        points (the closing point, padding) set to inf: for an argmin over the distinct points."""
        k = jnp.arange(values.shape[0])
        return jnp.where(k < self.n_segments, values, jnp.inf)

    # -- gymnax interface ---------------------------------------------------------------------

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @property
    def name(self) -> str:
        return f"River[{self.river.name}]"

    # -- geometry in JAX ----------------------------------------------------------------------

    def inside_polygon(self, xz: jax.Array) -> jax.Array:
        """Even-odd test of (..., 2) points against the river polygon (same rule as NumPy's).

        Only the edges whose z-range meets the point's horizontal band of `BAND_M` metres are
        looked at (a precomputed, padded table): the others cannot straddle the point's z, so
        the count, and the answer, are those of the test over all edges.
        """
        px, pz = xz[..., 0:1], xz[..., 1:2]
        k = jnp.floor((xz[..., 1] - self._band_z0) / BAND_M).astype(jnp.int32)
        k = jnp.clip(k, 0, self._n_bands - 1)
        e = jnp.asarray(self._bands)[k]  # (..., M, 4): ax, az, bx, bz
        ax, az, bx, bz = e[..., 0], e[..., 1], e[..., 2], e[..., 3]
        straddle = (az > pz) != (bz > pz)
        dz = jnp.where(bz == az, 1.0, bz - az)
        x_cross = ax + (pz - az) * (bx - ax) / dz
        return jnp.sum(straddle & (px < x_cross), axis=-1) % 2 == 1

    def nearest_pair(self, xz: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Indices (i1, i2) of the nearest and second-nearest of the N + 1 centreline points."""
        d2 = jnp.sum((jnp.asarray(self._p_xz) - xz) ** 2, axis=-1)
        i1 = jnp.argmin(d2)
        i2 = jnp.argmin(d2.at[i1].set(jnp.inf))
        return i1.astype(jnp.int32), i2.astype(jnp.int32)

    def adjacent(self, i1: jax.Array, i2: jax.Array) -> jax.Array:
        """Whether `|i1 - i2| == 1` over the point indices 0..N (no wrap-around at the seam)."""
        return jnp.abs(i1 - i2) == 1

    def angle_to_line(self, yaw: jax.Array, i1: jax.Array, i2: jax.Array) -> jax.Array:
        """Degrees in [0, 90] between the heading and the river line (the two tangents' mean)."""
        t = jnp.asarray(self._t_xz)
        m = t[i1] + t[i2]
        m = m / jnp.maximum(jnp.linalg.norm(m), 1e-9)
        rad = jnp.radians(yaw)
        c = jnp.abs(jnp.sin(rad) * m[0] + jnp.cos(rad) * m[1])
        return jnp.degrees(jnp.arccos(jnp.clip(c, 0.0, 1.0)))

    def bridge_hit(
        self, xz: jax.Array, alt: jax.Array, yaw: jax.Array, half: float = AGENT_HALF
    ) -> jax.Array:
        """Whether the drone's box (half-size `half`, turned by yaw) overlaps any bridge box.

        Separating axes: the vertical, the drone's two horizontal axes and each box's two.
        """
        if len(self._boxes) == 0:
            return jnp.asarray(False)
        bx = jnp.asarray(self._boxes)
        rad = jnp.radians(yaw)
        f = jnp.broadcast_to(jnp.stack([jnp.sin(rad), jnp.cos(rad)]), (len(self._boxes), 2))
        r = jnp.broadcast_to(jnp.stack([jnp.cos(rad), -jnp.sin(rad)]), (len(self._boxes), 2))
        u = bx[:, 6:8]
        v = jnp.stack([bx[:, 7], -bx[:, 6]], axis=1)
        d = xz - bx[:, [0, 2]]  # (B, 2)

        def dot(p, q):
            return jnp.sum(p * q, axis=-1)

        sep = jnp.abs(alt - jnp.asarray(self._box_rel_y)) > half + bx[:, 4]
        for axis in (f, r, u, v):
            ra = half * (jnp.abs(dot(axis, f)) + jnp.abs(dot(axis, r)))
            rb = bx[:, 3] * jnp.abs(dot(axis, u)) + bx[:, 5] * jnp.abs(dot(axis, v))
            sep = sep | (jnp.abs(dot(d, axis)) > ra + rb)
        return jnp.any(~sep)

    def progress_mask(
        self, progressed: jax.Array, last_pair: jax.Array, i1: jax.Array, i2: jax.Array
    ) -> jax.Array:
        """(N,) bool: the segments this recorded progress marks (the bookkeeping rule)."""
        k = jnp.arange(self._visited_len)  # a bank's padding: credited from the start
        first = k == jnp.minimum(i1, i2)
        lo = jnp.minimum(jnp.minimum(last_pair[0], last_pair[1]), jnp.minimum(i1, i2))
        hi = jnp.maximum(jnp.maximum(last_pair[0], last_pair[1]), jnp.maximum(i1, i2))
        seam = hi - lo > SEAM_SPAN
        later = jnp.where(seam, (k <= lo) | (k >= hi - 1), (k >= lo) & (k < hi))
        return jnp.where(progressed, later, first)

    # -- dynamics -----------------------------------------------------------------------------

    def make_state(
        self, x, z, alt, yaw, visited=None, progressed=False, last_pair=(0, 0), idle=0, time=0
    ) -> EnvState:
        """A hand-made state (alt is the height above water, yaw in degrees)."""
        if visited is None:  # a bank's padding past N: credited from the start
            visited = jnp.arange(self._visited_len) >= self.n_segments
        visited = jnp.asarray(visited, bool)
        return EnvState(
            pos=jnp.asarray([x, z], jnp.float32),
            alt=jnp.asarray(alt, jnp.float32),
            yaw=jnp.mod(jnp.asarray(yaw, jnp.float32), 360.0),
            visited=visited,
            progressed=jnp.asarray(progressed, bool),
            last_pair=jnp.asarray(last_pair, jnp.int32),
            idle=jnp.asarray(idle, jnp.int32),
            time=jnp.asarray(time, jnp.int32),
        )

    def move(self, state: EnvState, action: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The pose after applying the four branches in order: (xz, alt, yaw)."""
        a = jnp.asarray(action, jnp.int32)
        sign = 1.0 - a.astype(jnp.float32)  # 0 -> +1, 1 -> 0, 2 -> -1
        alt = state.alt + ALT_STEP * sign[0]
        yaw = jnp.mod(state.yaw - YAW_STEP_DEG * sign[1], 360.0)
        rad = jnp.radians(yaw)
        fwd = jnp.stack([jnp.sin(rad), jnp.cos(rad)])
        right = jnp.stack([jnp.cos(rad), -jnp.sin(rad)])
        xz = state.pos + FORWARD_STEP * sign[2] * fwd
        xz = xz - SIDE_STEP * sign[3] * right
        return xz, alt, yaw

    def transition(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[EnvState, jax.Array, jax.Array, dict[str, Any]]:
        """The step rules (docs/environments.md); the observation comes from `get_obs`."""
        n = self.n_segments
        action = jnp.asarray(action, jnp.int32)
        is_idle = jnp.all(action == NOTHING)
        counted = state.idle + 1
        over = counted > IDLE_LIMIT

        xz, alt, yaw = self.move(state, action)
        hit = self.bridge_hit(xz, alt, yaw)
        in_band = (alt > ALT_MIN) & (alt < ALT_MAX)
        out = ~(in_band & self.inside_polygon(xz))
        i1, i2 = self.nearest_pair(xz)
        adj = self.adjacent(i1, i2)
        record = adj & ~hit & ~out
        mask = self.progress_mask(state.progressed, state.last_pair, i1, i2)
        new = mask & ~state.visited & record
        n_new = jnp.sum(new)
        heading_fail = record & (self.angle_to_line(yaw, i1, i2) > HEADING_LIMIT_DEG)
        no_progress = (n_new == 0) & over
        visited = state.visited | new
        lap = jnp.all(visited)

        moved_event = jnp.select(
            [hit, out, heading_fail, no_progress, lap],
            [EVENT_BRIDGE, EVENT_OUT, EVENT_HEADING, EVENT_NO_PROGRESS, EVENT_LAP],
            EVENT_NONE,
        )
        event = jnp.where(is_idle, jnp.where(over, EVENT_IDLE, EVENT_NONE), moved_event)
        failed = (event != EVENT_NONE) & (event != EVENT_LAP)
        progress_reward = LAP_REWARD * n_new.astype(jnp.float32) / n
        reward = jnp.where(failed, FAIL_REWARD, jnp.where(is_idle, 0.0, progress_reward))
        terminated = event != EVENT_NONE

        moved = state.replace(
            pos=xz,
            alt=alt,
            yaw=yaw,
            visited=visited,
            progressed=state.progressed | record,
            last_pair=jnp.where(record, jnp.stack([i1, i2]), state.last_pair),
            idle=jnp.where(n_new > 0, 0, counted).astype(jnp.int32),
            time=state.time + 1,
        )
        stayed = state.replace(idle=counted.astype(jnp.int32), time=state.time + 1)
        new_state = jax.tree.map(lambda s, m: jnp.where(is_idle, s, m), stayed, moved)
        info = {
            "discount": 1.0 - terminated.astype(jnp.float32),
            "event": event.astype(jnp.int32),
            "new_segments": jnp.where(is_idle, 0, n_new).astype(jnp.int32),
            "visited": (jnp.sum(new_state.visited) - (self._visited_len - n)).astype(jnp.int32),
        }
        return jax.lax.stop_gradient(new_state), reward.astype(jnp.float32), terminated, info

    def reset_state(self, key: jax.Array, params: EnvParams | None = None) -> EnvState:
        """A start state by the reset rule (fixed candidate counts, first accepted taken), and
        its look drawn from `params.looks` (from a key of its own: the start is unchanged)."""
        look = None
        if params is not None and params.looks is not None:
            look = draw_look(jax.random.fold_in(key, LOOK_STREAM), params.looks)
        k_pos, k_alt, k_yaw, k_fb = jax.random.split(key, 4)
        # Uniform over the cells that cover the polygon (a uniform proposal over a superset of
        # it), rejected by the polygon test: uniform over the polygon, as the reference's
        # uniform-over-the-bounding-box rejection, with a higher acceptance rate.
        k_cell, k_in = jax.random.split(k_pos)
        cell = jax.random.randint(k_cell, (RESET_POS_CANDIDATES,), 0, self._n_cells)
        u = jax.random.uniform(k_in, (RESET_POS_CANDIDATES, 2))
        cand = jnp.asarray(self._cells)[cell] + CELL_M * u
        alts = jax.random.uniform(k_alt, (RESET_POS_CANDIDATES,), minval=ALT_MIN, maxval=ALT_MAX)
        alts = jnp.clip(
            alts,
            jnp.nextafter(jnp.float32(ALT_MIN), jnp.float32(ALT_MAX)),
            jnp.nextafter(jnp.float32(ALT_MAX), jnp.float32(ALT_MIN)),
        )
        yaws = jax.random.uniform(k_yaw, (RESET_YAW_CANDIDATES,), minval=0.0, maxval=360.0)
        inside = self.inside_polygon(cand)
        # Clear of the bridges whatever the yaw: a square of half-size 0.25 * sqrt(2) holds
        # the drone's box turned any way.
        hit_any_yaw = jax.vmap(lambda p, h: self.bridge_hit(p, h, 0.0, AGENT_HALF * 2**0.5))
        clear = ~hit_any_yaw(cand, alts)
        ok = inside & clear
        j = jnp.argmax(ok)
        fb = jax.random.randint(k_fb, (), 0, self.n_segments)
        xz = jnp.where(ok[j], cand[j], jnp.asarray(self._p_xz)[fb])
        alt = jnp.where(ok[j], alts[j], FALLBACK_ALT)
        i1, i2 = self.nearest_pair(xz)
        adj = self.adjacent(i1, i2)
        ang = jax.vmap(lambda y: self.angle_to_line(y, i1, i2))(yaws)
        yaw_ok = ~adj | (ang <= HEADING_LIMIT_DEG - RESET_SLACK_DEG)
        m = jnp.asarray(self._t_xz)[i1] + jnp.asarray(self._t_xz)[i2]
        yaw_fb = jnp.mod(jnp.degrees(jnp.arctan2(m[0], m[1])), 360.0)
        jy = jnp.argmax(yaw_ok)
        yaw = jnp.where(yaw_ok[jy], yaws[jy], yaw_fb)
        return self.make_state(0.0, 0.0, 0.0, 0.0).replace(
            pos=xz.astype(jnp.float32),
            alt=alt.astype(jnp.float32),
            yaw=yaw.astype(jnp.float32),
            look=look,
        )

    # -- observations -------------------------------------------------------------------------

    def state_vector(self, state: EnvState, params: EnvParams | None = None) -> jax.Array:
        """The privileged `state` observation (docs/environments.md, "Observations"), whatever
        the params' `obs_mode` (which it does not read: the bank's signature)."""
        d2 = jnp.sum((jnp.asarray(self._p_xz) - state.pos) ** 2, axis=-1)
        i = jnp.argmin(self.distinct(d2))  # nearest of the N distinct points
        n = self.n_segments
        rel = state.pos - jnp.asarray(self._p_xz)[i]
        width = jnp.asarray(self._widths)[i]
        lateral = jnp.dot(rel, jnp.asarray(self._n_xz)[i]) / width
        t_yaw = jnp.asarray(self._t_yaw)
        err = jnp.radians(wrap_deg(state.yaw - t_yaw[i]))
        ahead = jnp.radians(wrap_deg(t_yaw[(i + jnp.asarray(self._lookahead)) % n] - state.yaw))
        look = jnp.stack([jnp.sin(ahead), jnp.cos(ahead)], axis=1).reshape(-1)
        return jnp.concatenate(
            [
                jnp.stack([state.alt / ALT_MAX, lateral, jnp.sin(err), jnp.cos(err)]),
                look,
                jnp.stack([jnp.asarray(self._bridge_gap)[i], width / 20.0]),
            ]
        ).astype(jnp.float32)

    @functools.cached_property
    def world(self):
        """The rasterised world (built on first use: only `rgb` observations need it)."""
        return build_world(self.river, res=self.world_res, seed=self.world_seed)

    @functools.cached_property
    def renderer(self):
        return Renderer(self.world, method=self.camera)

    def camera_pose(self, state: EnvState) -> tuple[jax.Array, jax.Array]:
        """World camera position (3,) and yaw (degrees) of a state."""
        pos = jnp.stack([state.pos[0], self.y_water + state.alt, state.pos[1]])
        return pos, state.yaw

    def render(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The camera image of one state, uint8 (H, W, 3)."""
        pos, yaw = self.camera_pose(state)
        return self.renderer.render(pos, yaw, params.img_height, params.img_width, state.look)

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        params = params or self.default_params
        if params.obs_mode == "rgb":
            return self.render(state, params)
        if params.obs_mode == "state":
            return self.state_vector(state)
        raise NotImplementedError(f"obs_mode {params.obs_mode!r} is not implemented yet")

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        in_band = (state.alt > ALT_MIN) & (state.alt < ALT_MAX)
        out = ~(in_band & self.inside_polygon(state.pos))
        return out | jnp.all(state.visited) | self.bridge_hit(state.pos, state.alt, state.yaw)


def _edge_bands(polygon: np.ndarray) -> tuple[float, np.ndarray]:
    """The polygon's edges bucketed by horizontal bands of BAND_M m: (z0, (n_bands, M, 4)).

    Band k (z in [z0 + k BAND_M, z0 + (k + 1) BAND_M)) holds every edge with
    `min(az, bz) < band top` and `max(az, bz) > band bottom` (all that can straddle a z in it),
    padded with edges that straddle nothing.
    """
    a = polygon.astype(np.float32)
    b = np.roll(a, -1, axis=0)
    zlo, zhi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    z0 = float(zlo.min())
    n_bands = int(np.ceil((float(zhi.max()) - z0) / BAND_M)) + 1
    members = []
    for k in range(n_bands):
        lo, hi = z0 + k * BAND_M, z0 + (k + 1) * BAND_M
        members.append(np.flatnonzero((zlo < hi) & (zhi > lo)))
    m = max(1, max(len(e) for e in members))
    table = np.zeros((n_bands, m, 4), np.float32)
    table[:, :, 1] = table[:, :, 3] = 1e30  # padding: never straddles
    for k, idx in enumerate(members):
        table[k, : len(idx)] = np.concatenate([a[idx], b[idx]], axis=1)
    return z0, table


def _cover_axes(river: River) -> tuple[np.ndarray, np.ndarray]:
    x0, x1, z0, z1 = river.bounds(0.0)
    xs = np.arange(np.floor(x0 / CELL_M) * CELL_M, x1 + CELL_M, CELL_M)
    zs = np.arange(np.floor(z0 / CELL_M) * CELL_M, z1 + CELL_M, CELL_M)
    return xs, zs


def _check_cover_size(river: River) -> None:
    """A `RiverFileError` when the reset's 1 m cover grid would exceed `MAX_WORLD_CELLS`."""
    xs, zs = _cover_axes(river)
    if len(xs) * len(zs) > MAX_WORLD_CELLS:
        x0, x1, z0, z1 = river.bounds(0.0)
        raise geometry.RiverFileError(
            river.source or f"river {river.name!r}",
            "extent (x, z)",
            (round(x1 - x0), round(z1 - z0)),
            f"the river's extent in metres needs {len(xs)} x {len(zs)} reset cells of "
            f"{CELL_M:g} m, over the limit of MAX_WORLD_CELLS = {MAX_WORLD_CELLS}",
        )


def _cover_reach(river: River) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The centreline segments' ends `a`, `b` (N, 2) in (x, z) and the reach (N,) in m within
    which of one of them every reset cover cell's centre lies (`_cover_cells`):
    `1.2 * half width + segment length / 2 + 0.5 m + the cell's half diagonal` (the polygon's
    points are within about the half width of the centreline; the Unity export's banks are up to
    8% off width / 2)."""
    p = river.points[:, [0, 2]]
    a, b = p[:-1], p[1:]
    seg_len = np.sqrt(np.maximum(((b - a) ** 2).sum(1), 1e-12))
    half = np.maximum(river.widths[:-1], river.widths[1:]) / 2
    return a, b, 1.2 * half + 0.5 * seg_len + 0.5 + CELL_M * 0.75


def _cover_cells(river: River) -> np.ndarray:
    """(C, 2) lower corners of the CELL_M cells that cover the river polygon (a superset): those
    whose centre is within `_cover_reach` of a centreline segment. The tests check the cover on
    many random points of each shipped river and the reference.
    """
    xs, zs = _cover_axes(river)
    gx, gz = np.meshgrid(xs, zs)
    corners = np.stack([gx.ravel(), gz.ravel()], axis=1)
    centres = corners + CELL_M / 2
    a, b, reach = _cover_reach(river)
    keep = geometry.segment_clearance(centres, a, b, reach, reach, 0.0) < 0
    return corners[keep].astype(np.float32)


def _state_obs_bounds(river: River) -> tuple[np.ndarray, np.ndarray]:
    """float32 (STATE_DIM,) low and high of the `state` observation of every state that a reset
    or a step reaches (bounds, not the range the river gives).

    A reset starts inside the polygon (or on the centreline), and a step moves the drone at most
    `STEP_REACH` m from a point inside it (the episode ends once it is out). A point of the
    polygon lies in a cover cell, within `CELL_M * sqrt(2) / 2` of its centre, which is within
    `reach_j` of some segment j (`_cover_reach`), whose nearer end is at most half the segment's
    length further, and point N at most `|p_N - p_0|` from point 0 (the offset is measured from
    the nearest of the N distinct points). So the nearest point is at most D m away, and
    `|lateral offset| / width <= D / least width` (about 3 on the shipped rivers, where flying
    within the banks gives about 0.5). Height above water / 15: the height is in (0, 16) m, one
    metre past the (1, 15) band on a step out of it. Sines and cosines: [-1, 1]; the bridge
    distance: [0, 1]; width / 20: the least and largest width / 20.
    """
    a, b, reach = _cover_reach(river)
    seg_len = np.sqrt(((b - a) ** 2).sum(1))
    seam = float(np.hypot(*(river.points[-1, [0, 2]] - river.points[0, [0, 2]])))
    far = float(np.max(reach + seg_len / 2)) + CELL_M * np.sqrt(2) / 2 + STEP_REACH + seam
    widths = river.widths[:-1].astype(np.float32)  # those of the N distinct points
    lateral = far / float(widths.min())
    low = np.full(STATE_DIM, -1.0, np.float32)
    high = np.full(STATE_DIM, 1.0, np.float32)
    low[0], high[0] = 0.0, (ALT_MAX + ALT_STEP) / ALT_MAX
    low[1], high[1] = -lateral, lateral
    low[10], high[10] = 0.0, 1.0
    low[11], high[11] = widths.min() / np.float32(20.0), widths.max() / np.float32(20.0)
    return low, high
