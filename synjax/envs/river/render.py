"""A pure-JAX pinhole camera over the rasterized world, plus top-down maps and episode media.

A batch of frames is one flat batch of array ops (`Renderer.render` under `jax.vmap` hands the
whole batch to `render_batch`). How terrain hits are found (`"profiles"`, `"march"`) and the
shading: docs/vision.md ("The camera: terrain profiles"); a look per frame (colours, light,
fog, grading, noise, camera jitter): docs/environments.md ("Randomized looks").
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from synjax.batching import flat_batched
from synjax.envs.river.looks import Look
from synjax.envs.river.world import BANK_HEIGHT, SUN, World

VFOV_DEG = 60.0
PITCH_DEG = 20.0
T_FAR = 160.0
FOG_DIST = 110.0
N_MARCH = 48
N_BISECT_MARCH = 5
PLANES_PER_COLUMN = 2
N_PROFILE = 128
PROFILE_POWER = 1.6  # sample k of n at T_FAR (k / n) ** PROFILE_POWER: denser near the camera
N_BISECT_PROFILES = 1
CAMERA_METHODS = ("profiles", "march")
# A look's tint goes from the banks' to the grass's between these heights (m) above the water.
BANK_TO_GRASS_M = (0.5 * BANK_HEIGHT, 1.25 * BANK_HEIGHT)
LUMA = (0.2126, 0.7152, 0.0722)  # Rec. 709 luminance weights (a look's gamma)
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SKY_ZENITH = np.array([0.38, 0.58, 0.86])
FOG_RGB = np.array([0.76, 0.82, 0.88])
# The flat rasters are laid out in tiles of TILE x TILE cells, row-major within a tile and tile
# by tile: a tile of 4-byte cells is one 64-byte cache line, so a bilinear lookup's corners
# mostly share a line, and nearby rays read fewer lines than along rows.
TILE = 4


@functools.lru_cache(maxsize=8)
def camera_rays(height: int, width: int) -> np.ndarray:
    """(H * W, 3) unit ray directions of the camera at yaw 0 (facing +z), pitched down.

    Row 0 is the top of the image; x is right, y up, z forward.
    """
    tan_v = np.tan(np.radians(VFOV_DEG) / 2)
    tan_h = tan_v * width / height
    v = (1 - 2 * (np.arange(height) + 0.5) / height) * tan_v
    u = (2 * (np.arange(width) + 0.5) / width - 1) * tan_h
    uu, vv = np.meshgrid(u, v)
    d = np.stack([uu, vv, np.ones_like(uu)], -1).reshape(-1, 3)
    p = np.radians(PITCH_DEG)  # rotate about x: forward tilts down
    rot = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    d = d @ rot.T
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def _sky_base(dy, xp=np, rise=None):
    """The sky's colour without the sun's glow: a vertical gradient, fog under the horizon
    (`xp`: NumPy for the canonical camera's tables, jax.numpy for a look's; `rise`:
    `clip(dy, 0, 1) ** 0.6` if already known)."""
    t = xp.clip(dy, 0.0, 1.0) ** 0.6 if rise is None else rise
    dtype = None if xp is np else xp.float32
    horizon, zenith, fog = (xp.asarray(c, dtype=dtype) for c in (SKY_HORIZON, SKY_ZENITH, FOG_RGB))
    base = horizon + (zenith - horizon) * t[..., None]
    below = xp.clip(-dy * 4, 0.0, 1.0)[..., None]  # under the horizon: fog colour
    return base + (fog - base) * below


def _sine(x):
    """sin(x) to about 4e-6 for |x| < 1e5: Cody-Waite reduction to [-pi, pi], folded to
    [-pi/2, pi/2], then the Taylor polynomial of degree 9. XLA's CPU sine costs several times
    more, and the water's ripple, all it serves, is a 5% modulation."""
    k = jnp.round(x * (1 / (2 * np.pi)))
    y = x - k * 6.28125 - k * (2 * np.pi - 6.28125)  # 6.28125: 2 pi's high bits, exact in k
    half_pi = np.pi / 2
    y = jnp.where(y > half_pi, np.pi - y, jnp.where(y < -half_pi, -np.pi - y, y))
    y2 = y * y
    return y * (1 + y2 * (-1 / 6 + y2 * (1 / 120 + y2 * (-1 / 5040 + y2 * (1 / 362880)))))


# atan(a) = a * P(a * a) on [0, 1] (P of degree 7, fitted to within 1.5e-7 rad in float32).
_ATAN_POLY = (
    0.9999993443489075,
    -0.33329859375953674,
    0.19946566224098206,
    -0.1390862911939621,
    0.0964219719171524,
    -0.0559123270213604,
    0.021862957626581192,
    -0.004054567310959101,
)


def _arctan2(y, x):
    """atan2(y, x) to about 5e-7 rad: the polynomial on min / max of |x|, |y|, then the
    octant. XLA's CPU atan2 costs about 40 times more (a look's rays need one a pixel)."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    a = jnp.minimum(ax, ay) / jnp.maximum(jnp.maximum(ax, ay), 1e-30)
    r = a * _horner(_ATAN_POLY, a * a)
    r = jnp.where(ay > ax, np.pi / 2 - r, r)
    r = jnp.where(x < 0, np.pi - r, r)
    return jnp.where(y < 0, -r, r)


# log2(m) on [1, 2) as a polynomial in m - 1, 2 ** f on [0, 1) in f (degree 5, fitted).
_LOG2_POLY = (
    1.2538034752651583e-05,
    1.441684603691101,
    -0.7079926133155823,
    0.4136298894882202,
    -0.19219529628753662,
    0.044873449951410294,
)
_EXP2_POLY = (
    0.9999998807907104,
    0.6931547522544861,
    0.24013970792293549,
    0.05586624518036842,
    0.008942830376327038,
    0.001896460889838636,
)


def _horner(coefficients, x):
    p = coefficients[-1]
    for c in coefficients[-2::-1]:
        p = p * x + c
    return p


def _power(x, p):
    """x ** p for x >= 0 to about 6e-6 relative (0 at 0 and below the normal floats), for a
    look's sky and gamma: 2 ** (p log2 x) from the float's exponent and two polynomials.
    XLA's CPU power costs about 3 times more, its exp(p log x) about 1.6 times."""
    bits = jax.lax.bitcast_convert_type(x, jnp.int32)
    exponent = ((bits >> 23) & 0xFF) - 127
    mantissa = jax.lax.bitcast_convert_type((bits & 0x7FFFFF) | 0x3F800000, jnp.float32)
    y = jnp.maximum(p * (exponent.astype(jnp.float32) + _horner(_LOG2_POLY, mantissa - 1)), -126.0)
    whole = jnp.floor(y)
    scale = jax.lax.bitcast_convert_type((whole.astype(jnp.int32) + 127) << 23, jnp.float32)
    return jnp.where(x > 0, _horner(_EXP2_POLY, y - whole) * scale, 0.0)


def _sun_glow(sun_dot):
    return 0.25 * jnp.clip(sun_dot, 0.0, 1.0) ** 16


@dataclasses.dataclass(frozen=True)
class CameraTables:
    """Per-pixel constants of a camera image size (NumPy, float32 unless said; P = H * W).

    Attributes:
        sky: (P, 3) the sky's colour along each ray, without the sun's glow.
        reflected_sky: (P, 3) the same for the ray mirrored in the water.
        fresnel: (P,) the water's reflectance along each ray (Schlick, clipped at 0.65).
        tau: (P,) slope of each ray's elevation, rise over horizontal run.
        run: (P,) horizontal length of each unit ray.
        plane: (P,) int32, the profile plane nearest to each ray's azimuth.
        azimuths: (A,) the profile planes' azimuths (radians, 0 = forward, positive right).
        samples: (N,) the profiles' horizontal sample distances (m), increasing, last `T_FAR`.
    """

    sky: np.ndarray
    reflected_sky: np.ndarray
    fresnel: np.ndarray
    tau: np.ndarray
    run: np.ndarray
    plane: np.ndarray
    azimuths: np.ndarray
    samples: np.ndarray


@functools.lru_cache(maxsize=8)
def camera_tables(
    height: int, width: int, planes_per_column: int = PLANES_PER_COLUMN, n_profile: int = N_PROFILE
) -> CameraTables:
    """The per-pixel constants of an image size (cached)."""
    d = camera_rays(height, width)
    dd = d.astype(np.float64)
    cos_i = np.clip(-dd[:, 1], 0.0, 1.0)
    fresnel = np.clip(0.02 + 0.98 * (1 - cos_i) ** 5, 0.0, 0.65)
    phi = np.arctan2(dd[:, 0], dd[:, 2])
    run = np.hypot(dd[:, 0], dd[:, 2])
    n_planes = planes_per_column * width + 1
    azimuths = np.linspace(phi.min(), phi.max(), n_planes)
    plane = np.rint((phi - phi.min()) / max(azimuths[1] - azimuths[0], 1e-12))
    samples = T_FAR * (np.arange(1, n_profile + 1) / n_profile) ** PROFILE_POWER
    f32 = np.float32
    return CameraTables(
        sky=_sky_base(dd[:, 1]).astype(f32),
        reflected_sky=_sky_base(-dd[:, 1]).astype(f32),
        fresnel=fresnel.astype(f32),
        tau=(dd[:, 1] / run).astype(f32),
        run=run.astype(f32),
        plane=plane.astype(np.int32),
        azimuths=azimuths.astype(f32),
        samples=samples.astype(f32),
    )


def look_tables(look: Look, height: int, width: int, planes_per_column: int, n_profile: int):
    """The `CameraTables` of a batch of looks' cameras (their pitch and field of view): every
    per-pixel field (B, P) and `azimuths` (B, A), built as `camera_tables` builds them (in
    float32); and the camera-frame ray directions at yaw 0, x, y, z each (B, P)."""
    tan_v = jnp.tan(jnp.radians(look.fov_deg) / 2)[:, None]
    u = (2 * (np.arange(width) + 0.5) / width - 1).astype(np.float32)
    v = (1 - 2 * (np.arange(height) + 0.5) / height).astype(np.float32)
    uu, vv = (g.reshape(-1) for g in np.meshgrid(u, v))
    x, y = uu[None] * tan_v * (width / height), vv[None] * tan_v
    p = jnp.radians(PITCH_DEG + look.pitch_deg)[:, None]  # about x: forward tilts down
    c, s = jnp.cos(p), jnp.sin(p)
    y, z = c * y - s, s * y + c
    inv = jax.lax.rsqrt(x * x + y * y + z * z)
    x, y, z = x * inv, y * inv, z * inv
    cos_i = jnp.clip(-y, 0.0, 1.0)
    phi = _arctan2(x, z)
    run = jnp.sqrt(x * x + z * z)
    rise = _power(jnp.abs(y), 0.6)  # the sky's and its reflection's gradient: one a pixel
    n_planes = planes_per_column * width + 1
    # The extreme azimuths lie on the top or bottom row (along a column the azimuth moves
    # monotonically with the row's forward component): a reduction over those two rows.
    rim = phi.reshape(-1, height, width)[:, :: height - 1].reshape(phi.shape[0], -1)
    phi_lo, phi_hi = rim.min(axis=1, keepdims=True), rim.max(axis=1, keepdims=True)
    step = jnp.maximum((phi_hi - phi_lo) / (n_planes - 1), 1e-12)
    # Materialized: each is read by several lookups (and the colour's channels); the skies
    # below are a few operations on them, left to their one consumer.
    x, y, z, rise, run, fields = jax.lax.optimization_barrier(
        (
            x,
            y,
            z,
            rise,
            run,
            {
                "fresnel": jnp.clip(0.02 + 0.98 * (1 - cos_i) ** 5, 0.0, 0.65),
                "tau": y / run,
                "plane": jnp.rint((phi - phi_lo) / step).astype(jnp.int32),
                "azimuths": phi_lo + step * jnp.arange(n_planes, dtype=jnp.float32),
            },
        )
    )
    tables = CameraTables(
        sky=_sky_base(y, jnp, jnp.where(y > 0, rise, 0.0)),
        reflected_sky=_sky_base(-y, jnp, jnp.where(y < 0, rise, 0.0)),
        run=run,
        samples=camera_tables(height, width, planes_per_column, n_profile).samples,
        **fields,
    )
    return tables, (x, y, z)


def _rows(a):
    """A per-pixel table against a batch of frames: (P, ...) -> (1, P, ...); a look's (B, P,
    ...) as it is."""
    return a if isinstance(a, jax.Array) else a[None]


def _noise(look: Look, shape: tuple[int, ...]) -> jax.Array:
    """Uniform pixel noise (B, P, 3) of standard deviation `look.noise`: an integer hash of the
    pixel, the channel and `look.noise_seed` (a few integer ops, not a random-number stream)."""
    idx = jnp.arange(int(np.prod(shape[1:])), dtype=jnp.uint32).reshape(shape[1:])[None]
    h = idx * jnp.uint32(0x9E3779B1) + look.noise_seed.astype(jnp.uint32).reshape(-1, 1, 1)
    for mul in (0x7FEB352D, 0x846CA68B):
        h = (h ^ (h >> 16)) * jnp.uint32(mul)
    h = h ^ (h >> 16)
    unit = (h >> 8).astype(jnp.float32) * (1 / 2**24) - 0.5  # uniform, standard dev. 1 / sqrt 12
    return unit * (np.sqrt(12.0) * look.noise).reshape(-1, 1, 1)


def _bilinear(v00, v01, v10, v11, fx, fz):
    """Bilinear interpolation of corner values (v01 is right of v00, v10 above it)."""
    top = v00 + (v01 - v00) * fx
    bot = v10 + (v11 - v10) * fx
    return top + (bot - top) * fz


def _tiles(n: int) -> int:
    """Tiles (`TILE`) that hold `n` cells along an axis."""
    return -(-n // TILE)


def raster_cells(nz: int, nx: int) -> int:
    """Cells of the flat rasters of a world of (nz, nx) cells: padded by one, in whole tiles."""
    return _tiles(nz + 2) * _tiles(nx + 2) * TILE * TILE


def _tiled(a: np.ndarray) -> np.ndarray:
    """(rows, cols, ...) -> flat in tiles (`TILE`), the last tiles filled with edge values."""
    tz, tx = _tiles(a.shape[0]), _tiles(a.shape[1])
    pad = ((0, tz * TILE - a.shape[0]), (0, tx * TILE - a.shape[1])) + ((0, 0),) * (a.ndim - 2)
    a = np.pad(a, pad, mode="edge").reshape(tz, TILE, tx, TILE, *a.shape[2:])
    return a.swapaxes(1, 2).reshape(-1, *a.shape[4:])


def _pack_colour(colour: np.ndarray, water: np.ndarray) -> np.ndarray:
    """uint32 per cell: red, green, blue in bytes 0-2, the water flag in byte 3."""
    c = colour.astype(np.uint32)
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16) | (water.astype(np.uint32) << 24)


# The columns of `WorldFrame.boxes`: centre, half extents (across, vertical, along), the
# across axis (ux, uz), and the Lambert terms of the two vertical faces (sun . face axis).
BOX_COLUMNS = ("cx", "cy", "cz", "half_a", "half_y", "half_b", "ux", "uz", "sun_a", "sun_b")


@struct.dataclass
class WorldFrame:
    """What the camera reads of one world besides its rasters: where the world's cells start
    in the flat rasters and how they are laid out, the height code, the water level, the
    bridge boxes. For one world the fields are Python and NumPy scalars and arrays, constants
    of the compiled camera; a bank of worlds (`synjax.envs.river.bank`) stacks them, and a
    batch of frames then carries one row per frame (a leading axis on every field).

    Attributes:
        base, stride: the world's first cell in the flat rasters, cells per row of tiles.
        x0, z0: world (x, z) of its corner; gx_max, gz_max: the grid coordinates' clip.
        h_low, h_step: the 16-bit height code (height = h_low + code * h_step).
        h_max: just above the highest terrain; y_water: the water plane.
        boxes: (NB, 10) float32 bridge boxes (`BOX_COLUMNS`), box_rgb (NB, 3) float32 colours
            in [0, 1], box_valid (NB,) bool (False: padding, never hit).
    """

    base: Any
    stride: Any
    x0: Any
    z0: Any
    gx_max: Any
    gz_max: Any
    h_low: Any
    h_step: Any
    h_max: Any
    y_water: Any
    boxes: Any
    box_rgb: Any
    box_valid: Any


@dataclasses.dataclass(frozen=True, eq=False)
class WorldRasters:
    """A world's rasters as the camera reads them, one flat array each over the world padded
    by one cell (edge values), in tiles (`TILE`): `height` float32, `height_pairs` uint32 (each
    cell's 16-bit height code with its right neighbour's: a bilinear lookup is two gathers),
    `colour` uint32 (`_pack_colour`), and the `frame` that says how to read them."""

    height: np.ndarray
    height_pairs: np.ndarray
    colour: np.ndarray
    frame: WorldFrame


def world_rasters(world: World) -> WorldRasters:
    """The camera's rasters and frame of `world` (NumPy; `Renderer` holds them as constants)."""
    nz, nx = world.shape
    h = np.pad(world.height, 1, mode="edge")
    c = np.pad(world.colour, ((1, 1), (1, 1), (0, 0)), mode="edge")
    w = np.pad(world.water, 1, mode="edge")
    h_low = float(h.min())
    h_step = max(float(h.max()) - h_low, 1e-3) / 65535
    q = np.rint((h - h_low) / h_step).astype(np.uint32)
    q = np.pad(q, ((0, 0), (0, 1)), mode="edge")
    sun = SUN.astype(np.float32)
    boxes = world.boxes.astype(np.float32)
    ux, uz = boxes[:, 6], boxes[:, 7]
    table = np.concatenate(
        [boxes[:, :8], (ux * sun[0] + uz * sun[2])[:, None], (uz * sun[0] - ux * sun[2])[:, None]],
        axis=1,
    )
    frame = WorldFrame(
        base=0,
        stride=_tiles(nx + 2) * TILE * TILE,
        x0=world.x0,
        z0=world.z0,
        gx_max=nx + 0.999,  # +1 pad, -0.5 centres
        gz_max=nz + 0.999,
        h_low=h_low,
        h_step=h_step,
        h_max=float(world.height.max()) + 0.05,
        y_water=world.y_water,
        boxes=table,
        box_rgb=world.box_rgb.astype(np.float32) / 255,
        box_valid=np.ones(len(boxes), bool),
    )
    return WorldRasters(
        height=_tiled(h.astype(np.float32)),
        height_pairs=_tiled(q[:, :-1] | (q[:, 1:] << 16)),
        colour=_tiled(_pack_colour(c, w)),
        frame=frame,
    )


def _per_frame(v, like):
    """A frame field against an array `like` (B, ...) of per-frame values: a constant as it
    is, a (B,) row of a batch of frames broadcast along `like`'s other axes."""
    if np.ndim(v) == 0:
        return v
    return jnp.reshape(v, jnp.shape(v) + (1,) * (jnp.ndim(like) - jnp.ndim(v)))


class Renderer:
    """Renders camera images of one `World` (constants held as NumPy arrays, jnp in traces).

    Args:
        world: the rasterized world (or, with `rasters`, the world whose frame is read).
        method: "profiles" (default) or "march", how terrain hits are found (docs/vision.md).
        n_march: samples per ray of the "march" method.
        n_bisect: bisection steps refining a hit (default 1 for "profiles", 5 for "march").
        planes_per_column, n_profile: the "profiles" method's planes per image column and
            samples per plane.
        rasters: the flat rasters to read (default `world_rasters(world)`); a bank's renderer
            passes its stacked rasters, and a `WorldFrame` per frame to `render_batch`.
        res: metres a cell (default the world's). axis_groups: for a bank, each box slot's
            first slot with the same axis wherever both are real (`bank.axis_groups`).
    """

    def __init__(
        self,
        world: World | None,
        method: str = "profiles",
        n_march: int = N_MARCH,
        n_bisect: int | None = None,
        planes_per_column: int = PLANES_PER_COLUMN,
        n_profile: int = N_PROFILE,
        rasters: WorldRasters | None = None,
        res: float | None = None,
        axis_groups: tuple[int, ...] | None = None,
    ):
        if method not in CAMERA_METHODS:
            raise ValueError(f"method must be one of {CAMERA_METHODS}, got {method!r}")
        for name, value, low in (
            ("n_march", n_march, 1),
            ("planes_per_column", planes_per_column, 1),
            ("n_profile", n_profile, 2),
        ):
            if int(value) != value or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if n_bisect is None:
            n_bisect = N_BISECT_PROFILES if method == "profiles" else N_BISECT_MARCH
        if int(n_bisect) != n_bisect or n_bisect < 0:
            raise ValueError(f"n_bisect must be an integer >= 0, got {n_bisect!r}")
        self.world = world
        self.method = method
        self.n_march = int(n_march)
        self.n_bisect = int(n_bisect)
        self.planes_per_column = int(planes_per_column)
        self.n_profile = int(n_profile)
        if rasters is None:
            rasters = world_rasters(world)
        self.res = float(world.res if res is None else res)
        self.axis_groups = axis_groups or tuple(range(len(rasters.frame.box_valid)))
        self.rasters = rasters
        self.frame = rasters.frame
        self._batched = {}

    # -- lookups (x, z world -> padded raster coordinates) -------------------------------------

    def _grid(self, x, z, f):
        inv = 1 / self.res
        x0, z0 = _per_frame(f.x0, x), _per_frame(f.z0, z)
        if inv == 1.0 and not isinstance(f.x0, float):
            # At 1 m a cell XLA folds one world's constant corner into x + (0.5 - x0) (f32): a
            # bank's traced corner is read the same way, so its lookups stay those of alone.
            gx, gz = x + (0.5 - x0), z + (0.5 - z0)
        else:
            gx, gz = (x - x0) * inv + 0.5, (z - z0) * inv + 0.5
        return jnp.clip(gx, 0.0, _per_frame(f.gx_max, x)), jnp.clip(
            gz, 0.0, _per_frame(f.gz_max, z)
        )

    def _index(self, ix, iz, f):
        """Flat index of padded cell (ix, iz) of the frame's world (`TILE`)."""
        shift, mask = TILE.bit_length() - 1, TILE - 1
        idx = (
            (iz >> shift) * _per_frame(f.stride, iz)
            + ((ix >> shift) << (2 * shift))
            + ((iz & mask) << shift)
            + (ix & mask)
        )
        return idx if isinstance(f.base, int) and f.base == 0 else idx + _per_frame(f.base, idx)

    def height_nearest(self, x, z, w: WorldRasters | None = None):
        w = self.rasters if w is None else w
        gx, gz = self._grid(x, z, w.frame)
        ix = jnp.floor(gx + 0.5).astype(jnp.int32)
        idx = self._index(ix, jnp.floor(gz + 0.5).astype(jnp.int32), w.frame)
        return jnp.asarray(w.height)[idx]

    def _cell(self, x, z, f):
        """Padded cell (ix, iz) at or below-left of (x, z) and the fractions (fx, fz) of the
        way to the next cell centres."""
        gx, gz = self._grid(x, z, f)
        ix, iz = jnp.floor(gx).astype(jnp.int32), jnp.floor(gz).astype(jnp.int32)
        return ix, iz, gx - ix, gz - iz

    def _corners(self, ix, iz, f):
        """Flat indices of cells (ix, iz), (ix + 1, iz), (ix, iz + 1), (ix + 1, iz + 1)."""
        return tuple(self._index(ix + i, iz + j, f) for j in (0, 1) for i in (0, 1))

    def height_bilinear(self, x, z, w: WorldRasters | None = None):
        w = self.rasters if w is None else w
        ix, iz, fx, fz = self._cell(x, z, w.frame)
        t = jnp.asarray(w.height)
        i00, i01, i10, i11 = self._corners(ix, iz, w.frame)
        return _bilinear(t[i00], t[i01], t[i10], t[i11], fx, fz)

    def height_bilinear_packed(self, x, z, w: WorldRasters | None = None):
        """`height_bilinear` from the 16-bit heights (two gathers instead of four)."""
        w = self.rasters if w is None else w
        f = w.frame
        ix, iz, fx, fz = self._cell(x, z, f)
        t = jnp.asarray(w.height_pairs)
        near, far = t[self._index(ix, iz, f)], t[self._index(ix, iz + 1, f)]
        corners = ((v & 0xFFFF).astype(jnp.float32) for v in (near, near >> 16, far, far >> 16))
        return _per_frame(f.h_low, x) + _bilinear(*corners, fx, fz) * _per_frame(f.h_step, x)

    def colour_at(self, x, z, w: WorldRasters | None = None):
        """Bilinear colours (..., 3) in [0, 1] and the nearest cell's water flag (...)."""
        w = self.rasters if w is None else w
        ix, iz, fx, fz = self._cell(x, z, w.frame)
        t = jnp.asarray(w.colour)
        i00, i01, i10, i11 = self._corners(ix, iz, w.frame)
        corners = t[i00], t[i01], t[i10], t[i11]
        shift = jnp.array([0, 8, 16], jnp.uint32)  # a channel axis by broadcasting
        rgb = _bilinear(
            *(((c[..., None] >> shift) & 0xFF).astype(jnp.float32) for c in corners),
            fx[..., None],
            fz[..., None],
        ) * (1 / 255)
        right, up = fx >= 0.5, fz >= 0.5  # the nearest cell: floor(g + 0.5)
        near = jnp.where(
            up, jnp.where(right, corners[3], corners[2]), jnp.where(right, corners[1], corners[0])
        )
        return rgb, (near >> 24) > 0

    # -- the camera ----------------------------------------------------------------------------

    def rays(self, yaw: jax.Array, height: int, width: int) -> jax.Array:
        """(H * W, 3) world ray directions for a camera yaw in degrees."""
        dx, dy, dz = self._ray_components(jnp.asarray(yaw)[None], height, width)
        return jnp.stack([dx[0], dy[0], dz[0]], axis=1)

    def _ray_components(self, yaw, height, width):
        """World ray directions of cameras with yaws (B,) degrees: x, y, z, each (B, P)."""
        d0 = camera_rays(height, width)
        rad = jnp.radians(yaw)[:, None]
        c, s = jnp.cos(rad), jnp.sin(rad)
        dx = d0[None, :, 0] * c + d0[None, :, 2] * s
        dz = -d0[None, :, 0] * s + d0[None, :, 2] * c
        return dx, jnp.broadcast_to(d0[None, :, 1], dx.shape), dz

    def _refine(self, o, dx, dy, dz, t_lo, t_hi, height):
        """Bisection on a bilinear height field `height(x, z)`, then a secant step: the hit in
        each bracket [t_lo, t_hi] (B, P) along rays from o (B, 3)."""
        ox, oy, oz = o[:, 0:1], o[:, 1:2], o[:, 2:3]

        def f(tt):
            return oy + tt * dy - height(ox + tt * dx, oz + tt * dz)

        # The bracket halves at every step, so its lower end is the only state; the barrier
        # keeps XLA from recomputing earlier steps inside later ones.
        width = t_hi - t_lo
        if self.n_bisect == 0:
            t_hi = t_lo + width
            f_lo, f_hi = f(t_lo), f(t_hi)
        else:
            for k in range(1, self.n_bisect):
                mid = t_lo + width * 0.5**k
                t_lo = jax.lax.optimization_barrier(jnp.where(f(mid) > 0, mid, t_lo))
            # The last midpoint is one end of the final bracket: its value is reused, and only
            # the other end is looked up (the same values, one lookup fewer).
            mid = t_lo + width * 0.5**self.n_bisect
            f_mid = f(mid)
            up = f_mid > 0
            t_lo = jnp.where(up, mid, t_lo)
            t_lo, f_mid, up = jax.lax.optimization_barrier((t_lo, f_mid, up))
            t_hi = t_lo + width * 0.5**self.n_bisect
            f_new = f(jnp.where(up, t_hi, t_lo))
            f_lo, f_hi = jnp.where(up, f_mid, f_new), jnp.where(up, f_new, f_mid)
        denom = f_lo - f_hi
        frac = jnp.where(jnp.abs(denom) > 1e-6, f_lo / jnp.where(denom == 0, 1.0, denom), 0.5)
        return t_lo + jnp.clip(frac, 0.0, 1.0) * (t_hi - t_lo)

    def _march(self, o, dx, dy, dz, w: WorldRasters | None = None):
        """Terrain hit distance per ray (inf where none) by marching each ray; o (B, 3), the
        ray components (B, P)."""
        w = self.rasters if w is None else w
        f = w.frame
        oy = o[:, 1:2]
        y_water, h_max = _per_frame(f.y_water, oy), _per_frame(f.h_max, oy)
        down = dy < -1e-6
        t_water = jnp.where(down, (oy - y_water) / jnp.where(down, -dy, 1.0), T_FAR)
        reaches_water = down & (t_water < T_FAR)
        t_end = jnp.minimum(t_water * 1.0001 + 1e-3, T_FAR)  # just past the water plane
        above_top = oy > h_max
        t_top = jnp.where(down, (oy - h_max) / jnp.where(down, -dy, 1.0), T_FAR)
        t_start = jnp.where(above_top, t_top, 0.0)
        possible = ~(above_top & ~down) & (t_start < t_end)
        k = (jnp.arange(1, self.n_march + 1, dtype=jnp.float32) / self.n_march) ** 1.6
        t = t_start[..., None] + (t_end - t_start)[..., None] * k  # (B, P, K)
        y = oy[..., None] + t * dy[..., None]
        h = self.height_nearest(
            o[:, 0, None, None] + t * dx[..., None], o[:, 2, None, None] + t * dz[..., None], w
        )
        below = (y <= h).at[..., -1].set((y[..., -1] <= h[..., -1]) | reaches_water)
        hit = jnp.any(below, axis=-1) & possible
        first = jnp.argmax(below, axis=-1)
        t_hi = jnp.take_along_axis(t, first[..., None], axis=-1)[..., 0]
        t_lo = jnp.where(
            first > 0, jnp.take_along_axis(t, (first - 1)[..., None], -1)[..., 0], t_start
        )
        t_hit = self._refine(o, dx, dy, dz, t_lo, t_hi, lambda x, z: self.height_bilinear(x, z, w))
        return jnp.where(hit, t_hit, jnp.inf)

    def _profiles(self, o, yaw, dx, dy, dz, tables: CameraTables, w: WorldRasters | None = None):
        """Terrain hit distance per ray (inf where none) from terrain profiles along vertical
        planes (docs/vision.md); o (B, 3), yaw (B,) degrees, the ray components (B, P)."""
        w = self.rasters if w is None else w
        f = w.frame
        b = o.shape[0]
        n = self.n_profile
        n_planes = np.shape(tables.azimuths)[-1]
        r = tables.samples
        azimuth = _rows(tables.azimuths) + jnp.radians(yaw)[:, None]  # (B, A)
        sx, sz = jnp.sin(azimuth)[..., None], jnp.cos(azimuth)[..., None]
        h = self.height_nearest(o[:, 0, None, None] + sx * r, o[:, 2, None, None] + sz * r, w)
        slope = (h - o[:, 1, None, None]) * (1 / r)  # (B, A, N): seen from the camera
        # A max tree over each plane's slopes, flat: level L holds 2**L nodes a plane, and a
        # node's children are 2i, 2i + 1 one level down (padding: -inf). Built by strided
        # slices of the flat array, which XLA's CPU backend runs far faster than a reduction
        # over pairs; the barriers keep XLA from recomputing a level inside each consumer.
        depth = (n - 1).bit_length()
        slope = jax.lax.optimization_barrier(slope)
        if 2**depth > n:
            slope = jnp.pad(slope, ((0, 0), (0, 0), (0, 2**depth - n)), constant_values=-jnp.inf)
        levels = [slope.reshape(-1)]
        for _ in range(depth):
            levels.append(
                jax.lax.optimization_barrier(jnp.maximum(levels[-1][0::2], levels[-1][1::2]))
            )
        levels = levels[::-1]
        tau = _rows(tables.tau)
        row = jnp.arange(b, dtype=jnp.int32)[:, None] * n_planes + _rows(tables.plane)  # (B, P)
        node = jnp.zeros(row.shape, jnp.int32)
        for lv in range(1, depth + 1):  # descend to the first sample at or above the ray
            left = levels[lv][row * 2**lv + 2 * node]
            node = jax.lax.optimization_barrier(2 * node + (left < tau).astype(jnp.int32))
        # No sample at or above the ray: no hit within T_FAR. The height field never lies
        # below the water plane, so a descending ray has crossed a sample by the one at or past
        # where it meets the water plane (r_water); r_water bounds the bracket.
        j = jnp.where(levels[0][row] >= tau, node, n)
        oy = o[:, 1:2]
        down = tau < 0
        y_water = _per_frame(f.y_water, oy)
        r_water = jnp.where(down, (oy - y_water) / jnp.where(down, -tau, 1.0), jnp.inf)
        r_ext = jnp.asarray(np.concatenate([r, [np.inf]]).astype(np.float32))
        r_hi = jnp.minimum(r_ext[j], r_water)
        r_lo = jnp.where(j > 0, r_ext[jnp.maximum(j - 1, 0)], 0.0)
        run = _rows(tables.run)
        hit = (j < n) & (r_hi <= T_FAR * run)
        t_hit = self._refine(
            o,
            dx,
            dy,
            dz,
            r_lo / run,
            r_hi / run,
            lambda x, z: self.height_bilinear_packed(x, z, w),
        )
        return jnp.where(hit, t_hit, jnp.inf)

    def _boxes_hit(self, o, dx, dy, dz, w: WorldRasters | None = None):
        """Nearest bridge-box hit per ray: distance (inf where none) and the box's Lambert-shaded
        colour (B, P, 3; where no box is hit, any colour); o (B, 3), the ray components (B, P).

        XLA computes each output of the box loop in a pass of its own, every box in each: so
        there are two, the distance and a small code of which box, which entry face and the
        sign of the ray along its normal; the shading is read from the code."""
        f = (self.rasters if w is None else w).frame
        sun = SUN.astype(np.float32)
        t_best = jnp.full(dx.shape, jnp.inf)
        code = jnp.zeros(dx.shape, jnp.int32)
        padded = not isinstance(f.box_valid, np.ndarray)  # a bank's (traced) box slots

        def reciprocal(d):
            return 1 / jnp.where(jnp.abs(d) < 1e-9, 1e-9, d)

        def col(box, j):  # one column of a box row, against (B, P)
            return _per_frame(box[..., j], dx)

        inv_y = reciprocal(dy)
        # The ray along each box's two horizontal axes and their reciprocals, shared by boxes
        # across one axis: one world's by their axes, a bank's slots by `axis_groups` (slots
        # whose axes agree on every river where both are real).
        along = {}
        n_boxes = np.shape(f.boxes)[-2]
        for k in range(n_boxes):
            box = f.boxes[..., k, :]
            ux, uz = col(box, 6), col(box, 7)  # axis a (across); axis b = (uz, -ux)
            axes = self.axis_groups[k] if padded else (float(box[6]), float(box[7]))
            if axes not in along:
                d_a, d_b = dx * ux + dz * uz, dx * uz - dz * ux
                along[axes] = (d_a, d_b, reciprocal(d_a), reciprocal(d_b))
            d_a, d_b, inv_a, inv_b = along[axes]
            inv = (inv_a, inv_y, inv_b)
            rel = o - box[..., 0:3]  # (B, 3)
            o_loc = (
                rel[:, 0:1] * ux + rel[:, 2:3] * uz,
                rel[:, 1:2],
                rel[:, 0:1] * uz - rel[:, 2:3] * ux,
            )
            t_min, t_max = [], []
            for axis in range(3):
                half = col(box, 3 + axis)
                t1 = (-half - o_loc[axis]) * inv[axis]
                t2 = (half - o_loc[axis]) * inv[axis]
                t_min.append(jnp.minimum(t1, t2))
                t_max.append(jnp.maximum(t1, t2))
            t_near = jnp.maximum(jnp.maximum(t_min[0], t_min[1]), t_min[2])
            t_far = jnp.minimum(jnp.minimum(t_max[0], t_max[1]), t_max[2])
            entered = (t_far >= t_near) & (t_near > 0)
            if padded:
                entered = entered & _per_frame(f.box_valid[..., k], dx)
            t_box = jnp.where(entered, t_near, jnp.inf)
            # The entry face (the first axis whose slab is entered last) and the sign of the
            # ray along its axis: code = 16 box + 4 face + (sign + 1).
            face_a = (t_min[0] >= t_min[1]) & (t_min[0] >= t_min[2])
            face_y = ~face_a & (t_min[1] >= t_min[2])
            sign = jnp.sign(jnp.where(face_a, d_a, jnp.where(face_y, dy, d_b)))
            face = jnp.where(face_a, 0, jnp.where(face_y, 1, 2))
            nearer = t_box < t_best  # ties keep the earlier box
            t_best = jnp.where(nearer, t_box, t_best)
            code = jnp.where(nearer, (k << 4) | (face << 2) | (sign + 1).astype(jnp.int32), code)
        t_best, code = jax.lax.optimization_barrier((t_best, code))
        which, face = code >> 4, (code >> 2) & 3
        sign = ((code & 3) - 1).astype(jnp.float32)
        sun_face, rgb = jnp.zeros(dx.shape), jnp.zeros((*dx.shape, 3))
        for k in range(n_boxes):
            box = f.boxes[..., k, :]
            box_sun = jnp.where(face == 0, col(box, 8), jnp.where(face == 1, sun[1], col(box, 9)))
            sun_face = jnp.where(which == k, box_sun, sun_face)
            box_rgb = f.box_rgb[..., k, :]
            if jnp.ndim(box_rgb) == 2:  # a row per frame: (B, 1, 3) against (B, P, 3)
                box_rgb = box_rgb[:, None, :]
            rgb = jnp.where((which == k)[..., None], box_rgb, rgb)
        # The face's normal . sun, as -sign(ray along it) times the sun along its axis.
        lam = 0.45 + 0.65 * jnp.clip(-sign * sun_face, 0.0, 1.0)
        return t_best, lam[..., None] * rgb

    def render(
        self,
        pos: jax.Array,
        yaw: jax.Array,
        height: int = 64,
        width: int = 64,
        look: Look | None = None,
    ):
        """uint8 (height, width, 3) image from world position `pos` (3,) and yaw (degrees),
        in `look` (`synjax.envs.river.looks`; None: the canonical look).

        Under `jax.vmap` (nested too) the whole batch goes to `render_batch` in one call."""
        fn = self._batched_fn(int(height), int(width), look is not None)
        one = (jnp.asarray(pos, jnp.float32)[None], jnp.asarray(yaw, jnp.float32)[None])
        if look is not None:
            one = (*one, jax.tree.map(lambda v: jnp.asarray(v)[None], look))
        if self._one_world:  # its rasters and frame are constants of the program
            return fn(*one)[0]
        r = self.rasters
        frame = jax.tree.map(lambda v: jnp.asarray(v)[None], r.frame)
        return fn(*one, frame, (r.height, r.height_pairs, r.colour))[0]

    @property
    def _one_world(self) -> bool:
        return isinstance(self.frame.box_valid, np.ndarray)

    def _batched_fn(self, height: int, width: int, looks: bool = False):
        """`render_batch` at one image size as a `flat_batched` function (cached): of the
        poses, then a `Look` per frame if `looks`. A bank's frame is an argument batched with
        the poses, its rasters one shared by the batch (arguments, not closures: a vmap
        outside a jit re-runs the batching rule later)."""
        key = (height, width, looks)
        if key not in self._batched:
            if self._one_world:

                def one_world(pos, yaw, *look):
                    return self.render_batch(pos, yaw, height, width, look=(look or [None])[0])

                fn = flat_batched(one_world)
            else:

                def frames(pos, yaw, *rest):
                    *look, frame, flat = rest
                    world = WorldRasters(*flat, frame=frame)
                    return self.render_batch(
                        pos, yaw, height, width, world, look=(look or [None])[0]
                    )

                fn = flat_batched(frames, shared=1)
            self._batched[key] = fn
        return self._batched[key]

    def render_batch(
        self,
        pos: jax.Array,
        yaw: jax.Array,
        height: int = 64,
        width: int = 64,
        world: WorldRasters | None = None,
        look: Look | None = None,
    ):
        """uint8 (B, height, width, 3) images from positions `pos` (B, 3) and yaws (B,) deg
        (`world`: the rasters and each frame's `WorldFrame` row, default this world's; `look`:
        a `Look` per frame, default the canonical look)."""
        o = jnp.asarray(pos, jnp.float32)
        yaw = jnp.asarray(yaw, jnp.float32)
        if o.ndim != 2 or o.shape[-1] != 3 or yaw.shape != o.shape[:1]:
            raise ValueError(
                f"render_batch needs pos (B, 3) and yaw (B,), got {o.shape} and {yaw.shape}"
            )
        w = self.rasters if world is None else world
        if look is None:
            tables = camera_tables(height, width, self.planes_per_column, self.n_profile)
            dx, dy, dz = self._ray_components(yaw, height, width)
        else:
            o = o.at[:, 1].add(look.height_m)
            tables, (cx, cy, cz) = look_tables(
                look, height, width, self.planes_per_column, self.n_profile
            )
            rad = jnp.radians(yaw)[:, None]
            c, s = jnp.cos(rad), jnp.sin(rad)
            # Materialized: every lookup below reads the rays, none recomputes them.
            dx, dz = jax.lax.optimization_barrier((cx * c + cz * s, -cx * s + cz * c))
            dy = cy
        if self.method == "profiles":
            t_ter = self._profiles(o, yaw, dx, dy, dz, tables, w)
        else:
            t_ter = self._march(o, dx, dy, dz, w)
        t_ter = jax.lax.optimization_barrier(t_ter)  # one terrain for the hit tests below
        t_box, box_rgb = self._boxes_hit(o, dx, dy, dz, w)
        sun = SUN.astype(np.float32)
        sun_dot = dx * sun[0] + dy * sun[1] + dz * sun[2]
        glow = _sun_glow(sun_dot)
        glow_reflected = _sun_glow(sun_dot - 2 * dy * sun[1])

        t = jnp.minimum(t_ter, t_box)
        hit = jnp.isfinite(t)
        tt = jnp.where(hit, t, 0.0)
        px, pz = o[:, 0:1] + tt * dx, o[:, 2:3] + tt * dz
        # Materialize the hits, so that XLA does not recompute the terrain and boxes in every
        # lookup of the colours below.
        px, pz, tt, hit, box_wins, box_rgb = jax.lax.optimization_barrier(
            (px, pz, tt, hit, t_box < t_ter, box_rgb)
        )
        land, water = self.colour_at(px, pz, w)
        sky, reflected_sky = _rows(tables.sky), _rows(tables.reflected_sky)
        fog_dist, fog_rgb = FOG_DIST, FOG_RGB.astype(np.float32)
        if look is not None:  # tints by what was hit, the scene's light, the sky and fog
            above = o[:, 1:2] + tt * dy - _per_frame(w.frame.y_water, tt)
            low, high = BANK_TO_GRASS_M
            grass = jnp.clip((above - low) / (high - low), 0.0, 1.0)
            bank_rgb, grass_rgb = look.bank_rgb[:, None, :], look.grass_rgb[:, None, :]
            land_tint = bank_rgb + (grass_rgb - bank_rgb) * grass[..., None]
            tint = jnp.where(water[..., None], look.water_rgb[:, None, :], land_tint)
            light = look.light[:, None, None]
            land = land * tint * light
            box_rgb = box_rgb * light
            sky_rgb = look.sky_rgb[:, None, :]
            sky, reflected_sky = sky * sky_rgb, reflected_sky * sky_rgb
            fog_dist, fog_rgb = look.fog_dist[:, None], fog_rgb * look.fog_rgb[:, None, :]
        ripple = 1 + 0.05 * _sine(px * 1.7 + pz * 0.9) * _sine(pz * 2.3 - px * 0.6)
        fog = 1 - jnp.exp(-tt / fog_dist)
        # Per-pixel values once, not once per channel.
        ripple, fog, glow, glow_reflected = jax.lax.optimization_barrier(
            (ripple, fog, glow, glow_reflected)
        )
        fresnel = _rows(tables.fresnel)[..., None]
        reflected = reflected_sky + glow_reflected[..., None]
        water_rgb = land * ripple[..., None] * (1 - fresnel) + reflected * fresnel
        colour = jnp.where(
            box_wins[..., None], box_rgb, jnp.where(water[..., None], water_rgb, land)
        )
        fog = fog[..., None]
        colour = colour * (1 - fog) + fog_rgb * fog
        colour = jnp.where(hit[..., None], colour, sky + glow[..., None])
        if look is not None:  # grading, then the sensor's noise
            gamma, contrast, brightness = (
                v[:, None, None] for v in (look.gamma, look.contrast, look.brightness)
            )
            colour = jax.lax.optimization_barrier(jnp.clip(colour, 0.0, 1.0))  # once, not per use
            # Gamma on the luminance (one power a pixel, not three): c * Y ** (gamma - 1).
            rgb = [colour[..., i] for i in range(3)]
            luma = rgb[0] * LUMA[0] + rgb[1] * LUMA[1] + rgb[2] * LUMA[2]
            luma = jnp.maximum(luma, 1e-4)[..., None]
            colour = colour * _power(luma, gamma - 1)
            colour = (colour - 0.5) * contrast + 0.5 + brightness
            colour = colour + _noise(look, colour.shape)
        img = jnp.clip(colour * 255 + 0.5, 0, 255).astype(jnp.uint8)
        return img.reshape(o.shape[0], height, width, 3)


# ---------------------------------------------------------------------------------------------
# Top-down maps and episode media (host side, matplotlib / PIL)


def render_topdown(
    env,
    trajectories=(),
    path: str | Path | None = None,
    ax=None,
    labels=None,
    title: str | None = None,
    show_bridges: bool = True,
    show_polygon: bool = False,
    dpi: int = 120,
):
    """The world's colour field as a map, with trajectories drawn on it.

    Args:
        env: a `RiverEnv` (its world is built on first use).
        trajectories: a sequence of (T, 2) arrays of (x, z) positions (e.g. `state.pos` over an
            episode), each drawn as a line from a circle (start) to a cross (end).
        path: if given, the figure is saved there.
        ax: draw into this matplotlib axes instead of a new figure.
        labels: a legend label per trajectory.
        show_polygon: draw the valid polygon's outline too.

    Returns:
        The matplotlib figure.
    """
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: no global state, any backend

    world = env.world
    x0, x1, z0, z1 = world.extent
    if ax is None:
        aspect = (z1 - z0) / (x1 - x0)
        fig = Figure(figsize=(7, 7 * aspect + 0.4))
        ax = fig.subplots()
    else:
        fig = ax.figure
    ax.imshow(world.colour, origin="lower", extent=(x0, x1, z0, z1), interpolation="bilinear")
    if show_polygon:
        poly = np.concatenate([env.river.polygon, env.river.polygon[:1]])
        ax.plot(poly[:, 0], poly[:, 1], color="white", lw=0.6, alpha=0.7)
    if show_bridges:
        for bx in world.boxes:
            a = bx[6:8]
            b = np.array([bx[7], -bx[6]])
            c = bx[[0, 2]]
            corners = np.array(
                [
                    c + sa * bx[3] * a + sb * bx[5] * b
                    for sa, sb in ((1, 1), (1, -1), (-1, -1), (-1, 1), (1, 1))
                ]
            )
            ax.fill(corners[:, 0], corners[:, 1], color=world.box_rgb[0] / 255 * 0.9, zorder=3)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, traj in enumerate(trajectories):
        traj = np.asarray(traj)
        c = ["#ffd21f", "#ff5a36", "#ffffff", "#d040ff"][k % 4] if k < 4 else colours[k % 10]
        label = None if labels is None else labels[k]
        ax.plot(traj[:, 0], traj[:, 1], color=c, lw=1.6, label=label, zorder=4)
        ax.plot(*traj[0], "o", color=c, ms=6, mec="k", zorder=5)
        ax.plot(*traj[-1], "X", color=c, ms=7, mec="k", zorder=5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(z0, z1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("z (m, north)")
    if title:
        ax.set_title(title)
    if labels is not None:
        ax.legend(loc="upper right", fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return fig


def write_episode_media(
    frames,
    gif_path: str | Path | None = None,
    strip_path: str | Path | None = None,
    every: int = 1,
    fps: int = 12,
    strip_frames: int = 8,
    scale: int = 1,
) -> None:
    """Write an episode's frames (T, H, W, 3) uint8 as a GIF and/or a strip of a few frames.

    Args:
        every: keep every `every`-th frame in the GIF.
        strip_frames: how many evenly spaced frames the strip shows (side by side).
        scale: integer upscaling (nearest) of every frame.
    """
    from PIL import Image

    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be (T, H, W, 3) uint8, got {frames.shape}")
    if scale > 1:
        frames = frames.repeat(scale, axis=1).repeat(scale, axis=2)
    if gif_path is not None:
        sel = frames[:: max(1, every)]
        images = [Image.fromarray(f) for f in sel]
        images[0].save(
            gif_path,
            save_all=True,
            append_images=images[1:],
            duration=int(1000 / fps),
            loop=0,
            optimize=True,
        )
    if strip_path is not None:
        idx = np.linspace(0, len(frames) - 1, min(strip_frames, len(frames))).round().astype(int)
        gap = np.full((frames.shape[1], 2, 3), 255, np.uint8)
        parts = []
        for i in idx:
            parts += [frames[i], gap]
        Image.fromarray(np.concatenate(parts[:-1], axis=1)).save(strip_path)
