"""The VAE: shapes, the loss going down, and the encoder checkpoint round trip."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from synjax.vision import vae
from synjax.vision.vae import PRESETS, VAEConfig

TINY = VAEConfig(image_size=16, channels=(4, 8), latent_dim=8, batch_size=16, epochs=2)
# Jitted for speed (one compile, not one per op of the init or the loss).
init_jit = jax.jit(vae.init_vae, static_argnums=1)
loss_jit = jax.jit(vae.vae_loss, static_argnums=3)


@pytest.fixture(scope="module")
def frames():
    return _frames(jax.random.key(0))


@jax.jit  # one compile, not one per op
def _frames(key):
    # Smooth structured images (a gradient plus a per-image colour), uint8.
    k1, k2 = jax.random.split(key)
    ramp = jnp.linspace(0.0, 1.0, 16)[None, :, None, None] * jnp.ones((1, 16, 16, 3))
    colour = jax.random.uniform(k1, (32, 1, 1, 3))
    noise = 0.05 * jax.random.uniform(k2, (32, 16, 16, 3))
    return jnp.round(255 * jnp.clip(0.5 * ramp + 0.5 * colour + noise, 0, 1)).astype(jnp.uint8)


def test_config_validates_and_round_trips():
    with pytest.raises(ValueError, match="multiple"):
        VAEConfig(image_size=20, channels=(4, 8, 16))
    for c in PRESETS.values():
        assert VAEConfig.from_dict(c.to_dict()) == c
    paper = PRESETS["paper"]
    assert (paper.image_size, paper.channels, paper.latent_dim) == (
        128,
        (32, 64, 128, 256, 512, 1024),
        1024,
    )
    assert (paper.beta, paper.lr, paper.batch_size, paper.epochs) == (0.00025, 1e-3, 128, 100)


@pytest.mark.parametrize("name", ["default", "paper"])
def test_encode_decode_shapes(name):
    c = PRESETS[name]
    s, d = c.image_size, c.latent_dim
    x = jax.ShapeDtypeStruct((5, s, s, 3), jnp.uint8)
    params = jax.eval_shape(lambda k: vae.init_vae(k, c), jax.random.key(0))
    mean, logvar = jax.eval_shape(
        lambda p, x: vae.VAE(c).apply(p, x, method=vae.VAE.encode), params, x
    )
    assert mean.shape == logvar.shape == (5, d)
    z = jax.ShapeDtypeStruct((5, d), jnp.float32)
    img = jax.eval_shape(lambda p, z: vae.VAE(c).apply(p, z, method=vae.VAE.decode), params, z)
    assert img.shape == (5, s, s, 3) and img.dtype == jnp.float32
    m = jax.eval_shape(lambda p, x: vae.encode_mean(p, x, c), params, x)
    assert m.shape == (5, d)


@jax.jit  # one compile, not one per op
def _tiny_outputs(p, frames):
    recon = vae.reconstruct(p, frames[:3], TINY)
    # The sizes are read off the params when no config is given; uint8 == float input.
    a = vae.encode_mean(p, frames[:3])
    b = vae.encode_mean(vae.encoder_params(p), frames[:3].astype(jnp.float32) / 255.0, TINY)
    return recon, a, b, vae.encode_mean(p, frames[0])


def test_tiny_shapes_and_range(frames):
    p = init_jit(jax.random.key(1), TINY)
    recon, a, b, single = _tiny_outputs(p, frames)
    assert recon.shape == (3, 16, 16, 3)
    assert float(recon.min()) >= 0.0 and float(recon.max()) <= 1.0
    assert a.shape == (3, 8)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert single.shape == (8,)


def test_few_steps_reduce_the_loss_on_a_fixed_batch(frames):
    c = dataclasses.replace(TINY, lr=1e-2)
    p = init_jit(jax.random.key(2), c)
    o = jax.jit(vae.make_optimizer(c).init)(p)
    step = jax.jit(vae.make_train_step(c))
    key = jax.random.key(3)  # the same noise each evaluation: a fixed objective
    loss0 = float(loss_jit(p, frames, key, c)[0])
    for _ in range(20):
        p, o, _ = step(p, o, frames, key)
    loss1 = float(loss_jit(p, frames, key, c)[0])
    assert np.isfinite(loss1) and loss1 < 0.6 * loss0, (loss0, loss1)


def test_train_vae_metrics(frames):
    p, m = vae.train_vae(jax.random.key(4), frames, TINY)
    assert set(m) == {"loss", "mse", "kl", "pose_mse", "seconds"}
    assert np.all(np.isnan(m["pose_mse"]))  # no pose fit without a weight
    assert all(len(v) == TINY.epochs for v in m.values())
    assert np.all(np.isfinite(m["loss"]))
    with pytest.raises(ValueError, match="expected"):
        vae.train_vae(jax.random.key(4), frames[:, :8], TINY)


def _poses(frames):
    """A pose each frame's pixels determine: its mean red and green, in [-1, 1]."""
    return 2.0 * frames.astype(jnp.float32).mean(axis=(1, 2))[:, :2] / 255.0 - 1.0


def test_a_pose_weight_fits_the_first_latent_dims_to_the_poses(frames):
    c = dataclasses.replace(TINY, lr=1e-2, pose_weight=1.0)
    poses = _poses(frames)
    p = init_jit(jax.random.key(2), c)
    o = jax.jit(vae.make_optimizer(c).init)(p)
    step = jax.jit(vae.make_train_step(c))
    error = jax.jit(lambda p: vae.pose_error(vae.encode_mean(p, frames, c), poses))
    key = jax.random.key(3)
    before = float(error(p))
    for _ in range(30):
        p, o, m = step(p, o, frames, key, poses)
    after = float(error(p))
    assert np.isfinite(float(m["pose_mse"])) and after < 0.2 * before, (before, after)
    # the loss holds the weighted pose error beside the reconstruction's
    loss, parts = loss_jit(p, frames, key, c, poses)
    expected = parts["mse"] + c.beta * parts["kl"] + c.pose_weight * parts["pose_mse"]
    np.testing.assert_allclose(float(loss), float(expected), rtol=1e-6)


def test_a_pose_weight_needs_a_pose_a_frame(frames):
    c = dataclasses.replace(TINY, pose_weight=1.0)
    with pytest.raises(ValueError, match=r"poses of shape None: expected \(32, 2\)"):
        vae.train_vae(jax.random.key(4), frames, c)
    with pytest.raises(ValueError, match=r"poses of shape \(31, 2\)"):
        vae.train_vae(jax.random.key(4), frames, c, poses=_poses(frames)[:31])
    with pytest.raises(ValueError, match="pose_weight -1.0"):
        VAEConfig(pose_weight=-1.0)
    with pytest.raises(ValueError, match="at least 2 latent dims"):
        VAEConfig(latent_dim=1, pose_weight=1.0)
    assert VAEConfig.from_dict(c.to_dict()) == c


def test_save_load_round_trip_bit_exact(tmp_path, frames):
    p = init_jit(jax.random.key(5), TINY)
    out = vae.save_encoder(tmp_path / "enc", p, TINY)
    assert (out / vae.CONFIG_FILE).is_file()
    loaded, config = vae.load_encoder(tmp_path / "enc")
    assert config == TINY
    want = vae.encoder_params(p)
    assert jax.tree.structure(loaded) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(want), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    encode = jax.jit(vae.encode_mean, static_argnums=2)  # one compile, not one per op
    np.testing.assert_array_equal(encode(loaded, frames, config), encode(p, frames, TINY))
    # Saving again over it replaces it.
    p2 = init_jit(jax.random.key(6), TINY)
    vae.save_encoder(tmp_path / "enc", p2, TINY)
    loaded2, _ = vae.load_encoder(tmp_path / "enc")
    np.testing.assert_array_equal(
        np.asarray(jax.tree.leaves(loaded2)[0]),
        np.asarray(jax.tree.leaves(vae.encoder_params(p2))[0]),
    )


def test_load_missing_raises(tmp_path):
    with pytest.raises(ValueError, match="no VAE encoder"):
        vae.load_encoder(tmp_path / "nothing")
