"""The rasterized world: a height field and an RGB colour field around a river (NumPy, once).

Water, banks, hills, trees, rocks and baked shading at `res` metres a cell; bridges stay boxes
that the camera intersects. `check_world_size` refuses a raster over `MAX_WORLD_CELLS` before it
is built. What each cell holds: docs/environments.md, "Geometry and the world".
"""

from __future__ import annotations

import dataclasses

import numpy as np

from synjax.envs.river import geometry
from synjax.envs.river.geometry import River

SUN = np.array([0.45, 0.75, 0.35]) / np.linalg.norm([0.45, 0.75, 0.35])
WATER_RGB = np.array([46, 92, 110])
SHALLOW_RGB = np.array([88, 120, 112])
MUD_RGB = np.array([122, 104, 78])
SAND_RGB = np.array([170, 152, 112])
GRASS_RGB = np.array([88, 138, 58])
DRY_GRASS_RGB = np.array([140, 150, 76])
FOREST_FLOOR_RGB = np.array([62, 96, 44])
TREE_RGB = np.array([38, 86, 36])
ROCK_RGB = np.array([128, 124, 118])
DECK_RGB = np.array([150, 112, 78])
PIER_RGB = np.array([136, 132, 126])
BANK_HEIGHT = 1.6
BANK_WIDTH = 3.5


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """A rasterized world.

    Attributes:
        x0, z0: world (x, z) of the corner of cell (0, 0); cell (r, c) covers
            x in [x0 + c res, x0 + (c + 1) res), z in [z0 + r res, z0 + (r + 1) res).
        res: metres per cell.
        height: (nz, nx) float32 world y of the surface.
        colour: (nz, nx, 3) uint8 shaded colour.
        water: (nz, nx) bool water cells.
        y_water: the river's water level.
        boxes: (B, 10) bridge boxes (`geometry.bridge_boxes`), box_rgb (B, 3) uint8 colours.
    """

    x0: float
    z0: float
    res: float
    height: np.ndarray
    colour: np.ndarray
    water: np.ndarray
    y_water: float
    boxes: np.ndarray
    box_rgb: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, z_min, z_max) of the raster."""
        nz, nx = self.height.shape
        return self.x0, self.x0 + nx * self.res, self.z0, self.z0 + nz * self.res


# Every use of the bank distance b below is saturated beyond 49.2 m (the hills reach their 7 m
# cap at b = 15 + 140 ** (1 / 1.4)), so it is computed exactly up to 50 m and clamped there.
BANK_CUTOFF_M = 50.0
WORLD_MARGIN_M = 30.0
# The largest raster (cells) a world, or the env's 1 m reset cover, may have: 2**23 = 8.4M
# cells (2896 x 2896: 1.45 km square at the default 0.5 m; the default river scaled x8 is
# 6.7M). Building a world takes about 370 bytes a cell of host memory at its peak (3 GiB at
# the limit) and CPU time linear in the cells (docs/environments.md); the renderer keeps 17
# bytes a cell on the device.
MAX_WORLD_CELLS = 2**23


def _polyline_bank_distance(xz: np.ndarray, pts: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Distance of each point to an open polyline minus the local half width (< 0 inside),
    exact below `BANK_CUTOFF_M` and clamped there."""
    d = geometry.segment_clearance(
        xz, pts[:-1], pts[1:], widths[:-1] / 2, widths[1:] / 2, BANK_CUTOFF_M
    )
    return np.minimum(d, BANK_CUTOFF_M)


def world_shape(river: River, res: float = 0.5, margin: float = WORLD_MARGIN_M) -> tuple[int, int]:
    """(nz, nx): the raster `build_world` makes for `river` at `res` m a cell (nothing built)."""
    x_min, x_max, z_min, z_max = river.bounds(margin)
    return int(np.ceil((z_max - z_min) / res)), int(np.ceil((x_max - x_min) / res))


def check_world_size(
    river: River, res: float = 0.5, margin: float = WORLD_MARGIN_M, field: str = "world_res"
) -> None:
    """A `RiverFileError` naming the river's file and `field` (the resolution) when the raster
    at `res` m a cell would have more than `MAX_WORLD_CELLS` cells."""
    source = river.source or f"river {river.name!r}"
    if not (np.isfinite(res) and res > 0):
        raise geometry.RiverFileError(source, field, res, "must be a positive number of metres")
    nz, nx = world_shape(river, res, margin)
    if nz * nx > MAX_WORLD_CELLS:
        x0, x1, z0, z1 = river.bounds(0.0)
        raise geometry.RiverFileError(
            source,
            field,
            res,
            f"the river spans {x1 - x0:.0f} x {z1 - z0:.0f} m (x by z), so its raster with a "
            f"{margin:g} m margin at {res:g} m a cell would be {nx} x {nz} = {nx * nz / 1e6:.1f}M "
            f"cells, over the limit of MAX_WORLD_CELLS = {MAX_WORLD_CELLS} "
            f"({MAX_WORLD_CELLS / 1e6:.1f}M); use a coarser resolution or a smaller river",
        )


def _value_noise(rng: np.random.Generator, shape, cell: float, res: float) -> np.ndarray:
    """Smooth noise in [-1, 1]: a coarse random lattice, bicubic-smoothstep interpolated."""
    nz, nx = shape
    step = max(cell / res, 1.0)
    gz, gx = int(nz / step) + 3, int(nx / step) + 3
    lattice = rng.uniform(-1, 1, (gz, gx))
    zz = np.arange(nz) / step
    xx = np.arange(nx) / step
    iz, ix = zz.astype(int), xx.astype(int)
    fz, fx = zz - iz, xx - ix
    fz, fx = fz * fz * (3 - 2 * fz), fx * fx * (3 - 2 * fx)
    v00 = lattice[iz][:, ix]
    v01 = lattice[iz][:, ix + 1]
    v10 = lattice[iz + 1][:, ix]
    v11 = lattice[iz + 1][:, ix + 1]
    top = v00 + (v01 - v00) * fx[None]
    bot = v10 + (v11 - v10) * fx[None]
    return top + (bot - top) * fz[:, None]


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def build_world(
    river: River, res: float = 0.5, margin: float = WORLD_MARGIN_M, seed: int = 0
) -> World:
    """Rasterize the river's world (docs/environments.md, "Geometry and the world").
    Deterministic in `seed`.

    Raises a `RiverFileError` before building anything when the raster would have more than
    `MAX_WORLD_CELLS` cells (`check_world_size`). The time grows linearly with the cells and
    the river's length.
    """
    check_world_size(river, res, margin)
    rng = np.random.default_rng(seed)
    x_min, x_max, z_min, z_max = river.bounds(margin)
    nx = int(np.ceil((x_max - x_min) / res))
    nz = int(np.ceil((z_max - z_min) / res))
    xs = x_min + (np.arange(nx) + 0.5) * res
    zs = z_min + (np.arange(nz) + 0.5) * res
    gx, gz = np.meshgrid(xs, zs)
    xz = np.stack([gx.ravel(), gz.ravel()], axis=1)

    # Water: the valid polygon (the env's own rule) and the tributaries.
    b_main = _polyline_bank_distance(xz, river.points[:, [0, 2]], river.widths)
    near = b_main < 1.5  # the polygon's chords stay within this band of the centreline
    main = np.zeros(len(xz), bool)
    main[near] = geometry.points_in_polygon(xz[near], river.polygon)
    b = b_main.copy()
    for trib in river.tributaries:
        b = np.minimum(b, _polyline_bank_distance(xz, trib[:, [0, 2]], trib[:, 3]))
    water = main | (b < 0)
    b = np.where(water, np.minimum(b, 0.0), np.maximum(b, res / 2))
    b, water = b.reshape(nz, nx), water.reshape(nz, nx)

    # Ground above the water level.
    n_big = _value_noise(rng, (nz, nx), 40.0, res)
    n_mid = _value_noise(rng, (nz, nx), 12.0, res)
    n_fine = _value_noise(rng, (nz, nx), 3.0, res)
    bank = BANK_HEIGHT * _smoothstep(0.0, BANK_WIDTH, b)
    far = np.clip(b - 15.0, 0.0, None)
    hills = np.minimum(0.05 * far**1.4, 7.0) * (0.7 + 0.3 * n_big)
    rolling = (0.5 * n_mid + 0.15 * n_fine) * _smoothstep(2.0, 6.0, b)
    ground = np.where(water, 0.0, bank + hills + rolling + 0.02)
    ground = np.maximum(ground, np.where(water, 0.0, 0.02))

    # Ground colours: shallow edge of the water, mud, sand, grass with dry and dark patches.
    col = np.empty((nz, nx, 3))
    depth = np.clip(-b / 1.5, 0.0, 1.0)[..., None]
    col[:] = SHALLOW_RGB + (WATER_RGB - SHALLOW_RGB) * depth
    col *= (1 + 0.04 * n_fine)[..., None]
    land = ~water
    mud = _smoothstep(0.0, 1.2, b)[..., None]
    grass_t = _smoothstep(1.2, 3.0, b + 0.6 * n_fine)[..., None]
    dry = np.clip(0.5 + 0.8 * n_mid, 0, 1)[..., None]
    grass = GRASS_RGB + (DRY_GRASS_RGB - GRASS_RGB) * dry
    grass = grass + (FOREST_FLOOR_RGB - grass) * np.clip(n_big, 0, 1)[..., None]
    shore = MUD_RGB + (SAND_RGB - MUD_RGB) * mud
    land_col = shore + (grass - shore) * grass_t
    land_col *= (1 + 0.08 * n_fine + 0.05 * rng.uniform(-1, 1, (nz, nx)))[..., None]
    col[land] = land_col[land]

    # Bridge footprints (no trees or rocks there).
    boxes = geometry.bridge_boxes(river)
    free = land.copy()
    for bx in boxes:
        d = np.stack([gx - bx[0], gz - bx[2]], -1)
        across = np.abs(d @ bx[6:8])
        along = np.abs(d @ np.array([bx[7], -bx[6]]))
        free &= ~((across < bx[3] + 2.0) & (along < bx[5] + 2.0))

    height = ground.copy()
    # Trees: ellipsoid crowns on the ground, in clumps (denser where the big noise is high).
    area = nx * nz * res * res
    n_try = int(area / 30.0)
    tx = rng.uniform(x_min, x_max, n_try)
    tz = rng.uniform(z_min, z_max, n_try)
    ci = np.clip(((tz - z_min) / res).astype(int), 0, nz - 1)
    cj = np.clip(((tx - x_min) / res).astype(int), 0, nx - 1)
    keep = (
        free[ci, cj]
        & (b[ci, cj] > 2.5)
        & (rng.uniform(0, 1, n_try) < 0.25 + 0.6 * (n_big[ci, cj] > 0.1))
    )
    keep &= rng.uniform(0, 1, n_try) < np.clip(0.2 + 0.15 * b[ci, cj], 0, 1)  # sparse at banks
    for x, z, r0, c0 in zip(tx[keep], tz[keep], ci[keep], cj[keep], strict=True):
        radius = rng.uniform(1.3, 2.8)
        top = rng.uniform(3.0, 8.0)
        shade = rng.uniform(0.8, 1.15, 3) * np.array([1.0, rng.uniform(0.95, 1.1), 1.0])
        k = int(np.ceil(radius / res)) + 1
        r_lo, r_hi = max(r0 - k, 0), min(r0 + k + 1, nz)
        c_lo, c_hi = max(c0 - k, 0), min(c0 + k + 1, nx)
        dz = zs[r_lo:r_hi, None] - z
        dx = xs[None, c_lo:c_hi] - x
        q = 1 - (dx**2 + dz**2) / radius**2
        inside = q > 0
        base = ground[r0, c0]
        crown = base + top * (0.35 + 0.65 * np.sqrt(np.clip(q, 0, 1)))
        crown = crown * (1 + 0.03 * n_fine[r_lo:r_hi, c_lo:c_hi])
        patch = height[r_lo:r_hi, c_lo:c_hi]
        higher = inside & (crown > patch)
        patch[higher] = crown[higher]
        cpatch = col[r_lo:r_hi, c_lo:c_hi]
        leaf = TREE_RGB * shade * (0.8 + 0.35 * np.sqrt(np.clip(q, 0, 1)))[..., None]
        cpatch[higher] = leaf[higher]

    # Rocks: grey boulders, mostly at the banks.
    n_rock = int(river.length / 3)
    pick = rng.uniform(0, 1, (nz, nx)) < n_rock / (nz * nx) * 4
    cand = np.argwhere(pick & free & (b < 3.0) & (b > 0.3))
    cand = cand[rng.permutation(len(cand))[:n_rock]]
    for r0, c0 in cand:
        radius = rng.uniform(0.4, 1.1)
        top = rng.uniform(0.3, 0.9)
        k = int(np.ceil(radius / res)) + 1
        r_lo, r_hi = max(r0 - k, 0), min(r0 + k + 1, nz)
        c_lo, c_hi = max(c0 - k, 0), min(c0 + k + 1, nx)
        dz = zs[r_lo:r_hi, None] - zs[r0]
        dx = xs[None, c_lo:c_hi] - xs[c0]
        q = 1 - (dx**2 + dz**2) / radius**2
        rock = ground[r0, c0] + top * np.sqrt(np.clip(q, 0, 1))
        patch = height[r_lo:r_hi, c_lo:c_hi]
        higher = (q > 0) & (rock > patch)
        patch[higher] = rock[higher]
        col[r_lo:r_hi, c_lo:c_hi][higher] = ROCK_RGB * rng.uniform(0.85, 1.1)

    # Baked Lambert shading of the land from the height field's normals.
    dhdz, dhdx = np.gradient(height, res)
    normal = np.stack([-dhdx, np.ones_like(height), -dhdz], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    light = 0.5 + 0.62 * np.clip(normal @ SUN, 0.0, 1.0)
    col[land] *= light[land][:, None] / (0.5 + 0.62 * SUN[1])
    colour = np.clip(col, 0, 255).astype(np.uint8)

    box_rgb = np.array(
        [DECK_RGB if bx[9] == geometry.BOX_DECK else PIER_RGB for bx in boxes], dtype=np.uint8
    ).reshape(-1, 3)
    return World(
        x0=float(x_min),
        z0=float(z_min),
        res=float(res),
        height=(height + river.y_water).astype(np.float32),
        colour=colour,
        water=water,
        y_water=float(river.y_water),
        boxes=boxes,
        box_rgb=box_rgb,
    )
