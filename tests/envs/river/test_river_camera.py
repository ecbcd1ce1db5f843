"""The River camera's two methods: terrain profiles (default) against the per-pixel march.

Hand-made worlds with known answers (flat water, a pillar in front of the camera), the two
methods' pictures on fixed poses of the default river (a bound on their difference), and the
batching: one frame, a vmapped batch, a nested vmap and `render_batch` give the same images.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.envs.river.render import T_FAR, Renderer, camera_tables
from synjax.envs.river.world import World

ENV, _ = synjax.make("River-v0")
SIZE = 48


def flat_world(pillar=None, n=200, res=0.5):
    """A square of water at y = 0 (cells 0..n), with an optional land pillar (row, col,
    half-width in cells, height)."""
    height = np.zeros((n, n), np.float32)
    water = np.ones((n, n), bool)
    colour = np.full((n, n, 3), 90, np.uint8)
    if pillar is not None:
        r, c, k, h = pillar
        height[r - k : r + k, c - k : c + k] = h
        water[r - k : r + k, c - k : c + k] = False
        colour[r - k : r + k, c - k : c + k] = (200, 40, 40)
    return World(
        x0=0.0,
        z0=0.0,
        res=res,
        height=height,
        colour=colour,
        water=water,
        y_water=0.0,
        boxes=np.zeros((0, 10), np.float32),
        box_rgb=np.zeros((0, 3), np.uint8),
    )


def terrain_hits(renderer, pos, yaw, size=SIZE):
    @jax.jit  # one compile, not one per op
    def hits(o, y):
        dx, dy, dz = renderer._ray_components(y, size, size)
        if renderer.method == "profiles":
            tables = camera_tables(size, size, renderer.planes_per_column, renderer.n_profile)
            return renderer._profiles(o, y, dx, dy, dz, tables), dy
        return renderer._march(o, dx, dy, dz), dy

    t, dy = hits(jnp.asarray([pos], jnp.float32), jnp.asarray([yaw], jnp.float32))
    return np.asarray(t[0]), np.asarray(dy[0])


@pytest.mark.parametrize("method", ["profiles", "march"])
@pytest.mark.parametrize("alt", [1.5, 7.0])
def test_flat_water_hits_where_the_rays_meet_the_plane(method, alt):
    renderer = Renderer(flat_world(), method=method)
    t, dy = terrain_hits(renderer, (50.0, alt, 20.0), 10.0)
    exact = np.where(dy < 0, alt / np.maximum(-dy, 1e-9), np.inf)
    seen = exact <= T_FAR * 0.98  # clear of the far limit, where a bracket may end past it
    assert np.isinf(t[dy >= 0]).all()  # at or above the horizon: sky
    np.testing.assert_allclose(t[seen], exact[seen], rtol=2e-4)


@pytest.mark.parametrize("method", ["profiles", "march"])
def test_a_pillar_ahead_is_hit_at_its_near_face(method):
    # Camera at x = 50 m, z = 10 m facing +z (yaw 0); a 1 m pillar 6 m tall centred 12 m
    # ahead (cells 42..44 in z, 98..100 in x): its near face is at z = 21.0 m.
    renderer = Renderer(flat_world(pillar=(44, 100, 2, 6.0)), method=method)
    t, dy = terrain_hits(renderer, (50.0, 3.0, 10.0), 0.0)
    d = np.asarray(renderer.rays(jnp.float32(0.0), SIZE, SIZE))
    x_hit = 50.0 + t * d[:, 0]
    y_hit = 3.0 + t * d[:, 1]
    z_hit = 10.0 + t * d[:, 2]
    col = d.reshape(SIZE, SIZE, 3)[0, :, 0]
    centre = np.argmin(np.abs(col))  # the image column nearest straight ahead
    rows = np.arange(SIZE) * SIZE + centre
    on_face = rows[(y_hit[rows] > 0.5) & (y_hit[rows] < 5.5)]
    assert len(on_face) >= 5  # the pillar fills part of the centre column
    # Each such ray stops at the pillar's near face, within the bilinear ramp of half a cell.
    assert np.all(np.abs(z_hit[on_face] - 21.0) < 0.5), z_hit[on_face]
    assert np.all(np.abs(x_hit[on_face] - 50.0) < 0.5)


def test_profiles_and_march_draw_the_same_picture():
    """The difference on fixed poses of the default river (those of docs/environments.md's
    frames), bounded at about 1.5 times what it is; docs/vision.md ("The camera") has it on
    more poses and both rivers."""
    r = ENV.river
    states = []
    for frac, alt, yaw_off in [
        (0.02, 2.0, 0.0),
        (0.15, 5.0, 0.0),
        (0.30, 12.0, 15.0),
        (0.45, 3.0, -20.0),
        (0.60, 8.0, 0.0),
        (0.80, 1.5, 10.0),
    ]:
        i = int(round(frac * ENV.n_segments)) % ENV.n_segments
        t = r.tangents[i, [0, 2]] / np.linalg.norm(r.tangents[i, [0, 2]])
        states.append(
            ENV.make_state(*r.points[i, [0, 2]], alt, np.degrees(np.arctan2(t[0], t[1])) + yaw_off)
        )
    b = r.bridges[0]
    t = r.tangents[b.index, [0, 2]] / np.linalg.norm(r.tangents[b.index, [0, 2]])
    p = r.points[b.index, [0, 2]] - 9.0 * t
    states.append(
        ENV.make_state(
            *p, (b.deck_bottom + b.deck_top) / 2 + 1.0, np.degrees(np.arctan2(t[0], t[1])) + 12.0
        )
    )
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    pos, yaw = jax.jit(jax.vmap(ENV.camera_pose))(batch)
    images = {}
    for method in ("profiles", "march"):
        renderer = Renderer(ENV.world, method=method)
        render = jax.jit(lambda p, y, r=renderer: r.render_batch(p, y, 64, 64))
        images[method] = np.asarray(render(pos, yaw)).astype(int)
    diff = np.abs(images["profiles"] - images["march"])
    per_channel = diff.reshape(-1, 3).mean(0)
    worst_frame = diff.reshape(len(states), -1).mean(1).max()
    # Measured: 1.43 / 1.31 / 1.45 grey levels, worst frame 1.82, 1.4% of pixels off by > 32.
    assert per_channel.max() < 2.2, per_channel
    assert worst_frame < 2.8, worst_frame
    assert np.mean(diff.max(-1) > 32) < 0.022  # silhouettes move, the picture does not


def test_batching_renders_every_frame_alike():
    renderer = ENV.renderer
    keys = jax.random.split(jax.random.key(3), 6)
    _, states = jax.jit(jax.vmap(ENV.reset))(keys)  # jitted: op by op costs more
    pos, yaw = jax.jit(jax.vmap(ENV.camera_pose))(states)
    one = jax.jit(lambda p, y: renderer.render(p, y, 24, 32))
    singles = np.stack([np.asarray(one(pos[k], yaw[k])) for k in range(6)])
    batched = np.asarray(jax.jit(jax.vmap(lambda p, y: renderer.render(p, y, 24, 32)))(pos, yaw))
    nested = jax.jit(jax.vmap(jax.vmap(lambda p, y: renderer.render(p, y, 24, 32))))(
        pos.reshape(2, 3, 3), yaw.reshape(2, 3)
    )
    flat = np.asarray(jax.jit(lambda p, y: renderer.render_batch(p, y, 24, 32))(pos, yaw))
    assert singles.shape == (6, 24, 32, 3)
    np.testing.assert_array_equal(batched, flat)
    np.testing.assert_array_equal(np.asarray(nested).reshape(6, 24, 32, 3), flat)
    # One frame alone is the same program on a batch of one: equal but for float rounding.
    assert np.abs(singles.astype(int) - flat).max() <= 2
    # An unbatched argument under vmap (one yaw for every position) is broadcast.
    same_yaw = jax.jit(jax.vmap(lambda p: renderer.render(p, yaw[0], 24, 32)))(pos)
    np.testing.assert_array_equal(np.asarray(same_yaw)[0], flat[0])


def test_bad_camera_settings_are_named():
    with pytest.raises(ValueError, match="camera must be one of"):
        synjax.make("River-v0", camera="raytrace")
    with pytest.raises(ValueError, match="method must be one of"):
        Renderer(flat_world(n=8), method="raytrace")
    with pytest.raises(ValueError, match="n_profile must be an integer >= 2, got 1"):
        Renderer(flat_world(n=8), n_profile=1)
    with pytest.raises(ValueError, match="render_batch needs pos"):
        Renderer(flat_world(n=8)).render_batch(jnp.zeros(3), jnp.zeros(()), 8, 8)
