"""A pure-JAX pinhole camera over the rasterized world, plus top-down maps and episode media.

The camera sits at the drone's pose, pitched 20 degrees down, no roll, vertical field of view
60 degrees. Every pixel's ray is handled in one batched array op (no Python per pixel):

1. a fixed number of samples along the ray between where it can first meet the terrain (the
   top of the height field) and where it meets the water plane (or a far limit), denser near
   the camera, each a nearest-cell height lookup; the first sample below the surface brackets
   the hit;
2. the bracket is refined by bisection on the bilinear height field, then a final secant step;
3. bridge boxes are intersected analytically (slabs in each box's frame) and the nearer of the
   two hits wins;
4. colour: the world's baked, shaded colour (bilinear) on land; on water a mix of the water's
   colour and the sky's reflection by a Schlick Fresnel term; Lambert-shaded boxes; then
   exponential distance fog; the sky (a vertical gradient with a sun glow) where nothing is hit.

The output is uint8 RGB (H, W, 3). `render` is jit- and vmap-able.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from synjax.envs.river.world import SUN, World

VFOV_DEG = 60.0
PITCH_DEG = 20.0
T_FAR = 160.0
FOG_DIST = 110.0
N_MARCH = 48
N_BISECT = 5
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SKY_ZENITH = np.array([0.38, 0.58, 0.86])
FOG_RGB = np.array([0.76, 0.82, 0.88])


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


def sky_colour(dy: jax.Array, sun_dot: jax.Array) -> jax.Array:
    """(..., 3) sky colour for ray elevation dy (sin) and cos of the angle to the sun."""
    t = jnp.clip(dy, 0.0, 1.0) ** 0.6
    base = SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * t[..., None]
    glow = 0.25 * jnp.clip(sun_dot, 0.0, 1.0) ** 16
    below = jnp.clip(-dy * 4, 0.0, 1.0)[..., None]  # under the horizon: fog colour
    return base + glow[..., None] + (FOG_RGB - base) * below


class Renderer:
    """Renders camera images of one `World` (constants held as jnp arrays)."""

    def __init__(self, world: World, n_march: int = N_MARCH, n_bisect: int = N_BISECT):
        self.world = world
        self.n_march = int(n_march)
        self.n_bisect = int(n_bisect)
        nz, nx = world.shape
        self.nx, self.nz = nx, nz
        # Pad by one cell (edge values) so bilinear lookups need no bounds checks.
        h = np.pad(world.height, 1, mode="edge")
        c = np.pad(world.colour, ((1, 1), (1, 1), (0, 0)), mode="edge").astype(np.float32) / 255
        w = np.pad(world.water, 1, mode="edge")
        self._w = nx + 2
        self._height = h.reshape(-1).astype(np.float32)
        self._colour = c.reshape(-1, 3)
        self._water = w.reshape(-1)
        self._h_max = float(world.height.max()) + 0.05
        self._boxes = world.boxes.astype(np.float32)
        self._box_rgb = world.box_rgb.astype(np.float32) / 255

    # -- lookups (x, z world -> padded raster coordinates) -------------------------------------

    def _grid(self, x, z):
        w = self.world
        gx = jnp.clip((x - w.x0) / w.res + 0.5, 0.0, self.nx + 0.999)  # +1 pad, -0.5 centres
        gz = jnp.clip((z - w.z0) / w.res + 0.5, 0.0, self.nz + 0.999)
        return gx, gz

    def height_nearest(self, x, z):
        gx, gz = self._grid(x, z)
        idx = jnp.floor(gz + 0.5).astype(jnp.int32) * self._w + jnp.floor(gx + 0.5).astype(
            jnp.int32
        )
        return jnp.asarray(self._height)[idx]

    def _bilinear(self, table, x, z):
        gx, gz = self._grid(x, z)
        ix, iz = jnp.floor(gx).astype(jnp.int32), jnp.floor(gz).astype(jnp.int32)
        fx, fz = gx - ix, gz - iz
        i00 = iz * self._w + ix
        t = jnp.asarray(table)
        v00, v01, v10, v11 = t[i00], t[i00 + 1], t[i00 + self._w], t[i00 + self._w + 1]
        if t.ndim == 2:
            fx, fz = fx[..., None], fz[..., None]
        top = v00 + (v01 - v00) * fx
        bot = v10 + (v11 - v10) * fx
        return top + (bot - top) * fz

    def height_bilinear(self, x, z):
        return self._bilinear(self._height, x, z)

    def water_at(self, x, z):
        gx, gz = self._grid(x, z)
        idx = jnp.floor(gz + 0.5).astype(jnp.int32) * self._w + jnp.floor(gx + 0.5).astype(
            jnp.int32
        )
        return jnp.asarray(self._water)[idx]

    # -- the camera ----------------------------------------------------------------------------

    def rays(self, yaw: jax.Array, height: int, width: int) -> jax.Array:
        """(H * W, 3) world ray directions for a camera yaw in degrees."""
        d0 = jnp.asarray(camera_rays(height, width))
        rad = jnp.radians(yaw)
        c, s = jnp.cos(rad), jnp.sin(rad)
        x = d0[:, 0] * c + d0[:, 2] * s
        z = -d0[:, 0] * s + d0[:, 2] * c
        return jnp.stack([x, d0[:, 1], z], axis=1)

    def _march(self, o, d):
        """Terrain hit distance per ray (inf where none)."""
        dy = d[:, 1]
        down = dy < -1e-6
        t_water = jnp.where(down, (o[1] - self.world.y_water) / jnp.where(down, -dy, 1.0), T_FAR)
        reaches_water = down & (t_water < T_FAR)
        t_end = jnp.minimum(t_water * 1.0001 + 1e-3, T_FAR)  # just past the water plane
        above_top = o[1] > self._h_max
        t_top = jnp.where(down, (o[1] - self._h_max) / jnp.where(down, -dy, 1.0), T_FAR)
        t_start = jnp.where(above_top, t_top, 0.0)
        possible = ~(above_top & ~down) & (t_start < t_end)
        k = (jnp.arange(1, self.n_march + 1, dtype=jnp.float32) / self.n_march) ** 1.6
        t = t_start[:, None] + (t_end - t_start)[:, None] * k[None, :]  # (P, K)
        y = o[1] + t * dy[:, None]
        h = self.height_nearest(o[0] + t * d[:, 0:1], o[2] + t * d[:, 2:3])
        below = (y <= h).at[:, -1].set((y[:, -1] <= h[:, -1]) | reaches_water)
        hit = jnp.any(below, axis=1) & possible
        first = jnp.argmax(below, axis=1)
        t_hi = jnp.take_along_axis(t, first[:, None], axis=1)[:, 0]
        t_lo = jnp.where(first > 0, jnp.take_along_axis(t, (first - 1)[:, None], 1)[:, 0],
                         t_start)

        def f(tt):
            return o[1] + tt * dy - self.height_bilinear(o[0] + tt * d[:, 0], o[2] + tt * d[:, 2])

        def bisect(_, lohi):
            lo, hi = lohi
            mid = 0.5 * (lo + hi)
            above = f(mid) > 0
            return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

        t_lo, t_hi = jax.lax.fori_loop(0, self.n_bisect, bisect, (t_lo, t_hi))
        f_lo, f_hi = f(t_lo), f(t_hi)
        denom = f_lo - f_hi
        frac = jnp.where(jnp.abs(denom) > 1e-6, f_lo / jnp.where(denom == 0, 1.0, denom), 0.5)
        t_hit = t_lo + jnp.clip(frac, 0.0, 1.0) * (t_hi - t_lo)
        return jnp.where(hit, t_hit, jnp.inf)

    def _boxes_hit(self, o, d):
        """Nearest bridge-box hit per ray: distance (inf where none), world normal, colour."""
        p = d.shape[0]
        if len(self._boxes) == 0:
            return jnp.full((p,), jnp.inf), jnp.zeros((p, 3)), jnp.zeros((p, 3))
        bx = jnp.asarray(self._boxes)
        ux, uz = bx[:, 6], bx[:, 7]  # axis a (across); axis b = (uz, -ux)
        rel = o[None, :] - bx[:, 0:3]  # (B, 3)
        o_loc = jnp.stack(
            [rel[:, 0] * ux + rel[:, 2] * uz, rel[:, 1], rel[:, 0] * uz - rel[:, 2] * ux], -1
        )  # (B, 3)
        d_loc = jnp.stack(
            [
                d[None, :, 0] * ux[:, None] + d[None, :, 2] * uz[:, None],
                jnp.broadcast_to(d[None, :, 1], (bx.shape[0], p)),
                d[None, :, 0] * uz[:, None] - d[None, :, 2] * ux[:, None],
            ],
            -1,
        )  # (B, P, 3)
        half = bx[:, 3:6][:, None, :]
        safe = jnp.where(jnp.abs(d_loc) < 1e-9, 1e-9, d_loc)
        t1 = (-half - o_loc[:, None, :]) / safe
        t2 = (half - o_loc[:, None, :]) / safe
        tmin3, tmax3 = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
        t_near = jnp.max(tmin3, axis=-1)
        t_far = jnp.min(tmax3, axis=-1)
        hit = (t_far >= t_near) & (t_near > 0)
        t_box = jnp.where(hit, t_near, jnp.inf)  # (B, P)
        which = jnp.argmin(t_box, axis=0)  # (P,)
        t_best = jnp.min(t_box, axis=0)
        face = jnp.argmax(tmin3, axis=-1)  # (B, P) entry face axis
        face = jnp.take_along_axis(face, which[None], 0)[0]
        dl = jnp.take_along_axis(d_loc, which[None, :, None], 0)[0]  # (P, 3)
        n_loc = -jnp.sign(jnp.take_along_axis(dl, face[:, None], 1)[:, 0])[:, None] * (
            jax.nn.one_hot(face, 3)
        )
        uxw, uzw = ux[which], uz[which]
        n_world = jnp.stack(
            [n_loc[:, 0] * uxw + n_loc[:, 2] * uzw, n_loc[:, 1], n_loc[:, 0] * uzw - n_loc[:, 2] * uxw],
            -1,
        )
        return t_best, n_world, jnp.asarray(self._box_rgb)[which]

    def render(self, pos: jax.Array, yaw: jax.Array, height: int = 64, width: int = 64):
        """uint8 (height, width, 3) image from world position `pos` (3,) and yaw (degrees)."""
        o = jnp.asarray(pos, jnp.float32)
        d = self.rays(jnp.asarray(yaw, jnp.float32), height, width)
        t_ter = self._march(o, d)
        t_box, n_box, rgb_box = self._boxes_hit(o, d)
        sun = jnp.asarray(SUN, jnp.float32)
        sun_dot = d @ sun
        sky = sky_colour(d[:, 1], sun_dot)

        t = jnp.minimum(t_ter, t_box)
        hit = jnp.isfinite(t)
        tt = jnp.where(hit, t, 0.0)
        px, pz = o[0] + tt * d[:, 0], o[2] + tt * d[:, 2]
        land = self._bilinear(self._colour, px, pz)
        water = self.water_at(px, pz)
        cos_i = jnp.clip(-d[:, 1], 0.0, 1.0)
        fresnel = jnp.clip(0.02 + 0.98 * (1 - cos_i) ** 5, 0.0, 0.65)
        refl = sky_colour(-d[:, 1], sun_dot - 2 * d[:, 1] * sun[1])
        ripple = 1 + 0.05 * jnp.sin(px * 1.7 + pz * 0.9) * jnp.sin(pz * 2.3 - px * 0.6)
        water_rgb = (land * ripple[:, None]) * (1 - fresnel[:, None]) + refl * fresnel[:, None]
        ter_rgb = jnp.where(water[:, None], water_rgb, land)
        lam = 0.45 + 0.65 * jnp.clip(n_box @ sun, 0.0, 1.0)
        box_rgb = rgb_box * lam[:, None]
        colour = jnp.where((t_box < t_ter)[:, None], box_rgb, ter_rgb)
        fog = (1 - jnp.exp(-tt / FOG_DIST))[:, None]
        colour = colour * (1 - fog) + jnp.asarray(FOG_RGB, jnp.float32) * fog
        colour = jnp.where(hit[:, None], colour, sky)
        img = jnp.clip(colour * 255 + 0.5, 0, 255).astype(jnp.uint8)
        return img.reshape(height, width, 3)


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
                [c + sa * bx[3] * a + sb * bx[5] * b for sa, sb in ((1, 1), (1, -1), (-1, -1),
                                                                    (-1, 1), (1, 1))]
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
            gif_path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0,
            optimize=True,
        )
    if strip_path is not None:
        idx = np.linspace(0, len(frames) - 1, min(strip_frames, len(frames))).round().astype(int)
        gap = np.full((frames.shape[1], 2, 3), 255, np.uint8)
        parts = []
        for i in idx:
            parts += [frames[i], gap]
        Image.fromarray(np.concatenate(parts[:-1], axis=1)).save(strip_path)
