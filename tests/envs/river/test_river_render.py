"""The River camera: shapes, determinism, water and bridges in view, batching; rgb obs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax

SIZE = 48
ENV, PARAMS = synjax.make("River-v0", img_size=SIZE)
RIVER = ENV.river
RENDER = jax.jit(lambda s: ENV.render(s, PARAMS))
RENDER_BATCH = jax.jit(jax.vmap(lambda s: ENV.render(s, PARAMS)))


def along(i, alt=3.0, yaw_off=0.0, back=0.0):
    t = RIVER.tangents[i, [0, 2]] / np.linalg.norm(RIVER.tangents[i, [0, 2]])
    p = RIVER.points[i, [0, 2]] - back * t
    return ENV.make_state(p[0], p[1], alt, np.degrees(np.arctan2(t[0], t[1])) + yaw_off)


def test_shape_dtype_and_determinism():
    s = along(10)
    a, b = RENDER(s), RENDER(s)
    assert a.shape == (SIZE, SIZE, 3) and a.dtype == jnp.uint8
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(a).std() > 10  # not a flat image


def test_non_square_and_paper_preset_shapes():
    img = jax.jit(lambda s: ENV.renderer.render(*ENV.camera_pose(s), 24, 40))(along(10))
    assert img.shape == (24, 40, 3) and img.dtype == jnp.uint8
    _, p128 = synjax.make("River-v0", img_size=128)
    assert ENV.observation_space(p128).shape == (128, 128, 3)


@pytest.mark.parametrize("i", [5, 40, 90, 160])
def test_water_below_the_horizon_sky_above(i):
    img = np.asarray(RENDER(along(i, alt=3.0))).astype(int)
    bottom = img[-SIZE // 6 :, SIZE // 3 : -SIZE // 3].reshape(-1, 3).mean(0)
    assert bottom[2] - bottom[0] > 25 and bottom.mean() < 170, bottom  # blue-green water
    high = np.asarray(RENDER(along(i, alt=14.0))).astype(int)
    top = high[:2].reshape(-1, 3)
    sky = (top[:, 2] > 180) & (top[:, 2] >= top[:, 0])
    assert sky.mean() > 0.5  # sky above the horizon (trees may stand in front of some)


def test_bridge_ahead_appears():
    b = RIVER.bridges[0]
    mid = (b.deck_bottom + b.deck_top) / 2
    ahead = np.asarray(RENDER(along(b.index, alt=mid + 1.0, back=8.0))).astype(int)
    away = np.asarray(RENDER(along(b.index, alt=mid + 1.0, back=8.0, yaw_off=180))).astype(int)

    def deck_like(img):  # the deck's brown: red over blue and green by a margin
        px = img.reshape(-1, 3)
        return np.mean((px[:, 0] - px[:, 2] > 40) & (px[:, 0] > px[:, 1] + 10))

    assert deck_like(ahead) > 0.12 and deck_like(away) < 0.02
    # The deck spans the image's width somewhere in its upper half.
    rows = [np.mean(r[:, 0] - r[:, 2] > 40) for r in ahead[: SIZE // 2]]
    assert max(rows) > 0.9


def test_batched_equals_single():
    states = [along(10), along(77, alt=9.0, yaw_off=20), along(150, alt=1.5, yaw_off=-25)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    imgs = np.asarray(RENDER_BATCH(batch)).astype(int)
    for k, s in enumerate(states):
        single = np.asarray(RENDER(s)).astype(int)
        assert np.abs(imgs[k] - single).max() <= 1
        assert np.mean(imgs[k] == single) > 0.999


def test_rgb_observations_through_gymnax():
    env, params = synjax.make("River-v0", img_size=16)
    obs, s = env.reset(jax.random.PRNGKey(0), params)
    assert obs.shape == (16, 16, 3) and obs.dtype == jnp.uint8
    assert env.observation_space(params).contains(obs)
    obs2, s2, r, term, trunc, info = env.step(
        jax.random.PRNGKey(1), s, jnp.array([1, 1, 0, 1]), params
    )
    assert obs2.shape == (16, 16, 3) and obs2.dtype == jnp.uint8
    assert info["final_observation"].shape == (16, 16, 3)
    np.testing.assert_array_equal(
        np.asarray(obs), np.asarray(env.reset(jax.random.PRNGKey(0), params)[0])
    )


def test_topdown_and_media(tmp_path):
    from synjax.envs.river import render_topdown, write_episode_media

    traj = RIVER.points[:50, [0, 2]]
    fig = render_topdown(ENV, [traj], path=tmp_path / "map.png", labels=["centreline"])
    assert (tmp_path / "map.png").stat().st_size > 1000 and fig is not None
    frames = np.stack([np.asarray(RENDER(along(i))) for i in (0, 1)])
    write_episode_media(frames, tmp_path / "a.gif", tmp_path / "strip.png", scale=2)
    from PIL import Image

    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == 2
    with Image.open(tmp_path / "strip.png") as strip:
        assert strip.size == (2 * 2 * SIZE + 2, 2 * SIZE)
