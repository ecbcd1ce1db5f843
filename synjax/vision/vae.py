"""A convolutional VAE over camera frames (`Encoder`, `Decoder`, `vae_loss`, `train_vae`, the
`PRESETS`) and its encoder's checkpoints; the frozen encoder gives the `latent` observations.
Frames enter as uint8 (H, W, 3) or float in [0, 1].

Specification/details: docs/vision.md#vision-the-vae-encoder-and-the-latent-observation-mode
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

CONFIG_FILE = "vae_config.json"
# What a pose-fit latent's first dims hold (`VAEConfig.pose_weight`): the pose a frame shows,
# relative to the river direction the camera faces (`view_pose`). A frame does not show which
# way the river's own direction runs, so the `state` observation's river-relative offset and
# heading (its entries 1 and 2) cannot be read off it.
POSE_LABELS = (
    "lateral offset, right of the view (river widths)",
    "sin(heading error to the river direction faced)",
)
ENCODER_DIR = "encoder"


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    """Sizes and training settings of a VAE: `image_size` the square input's side (a multiple
    of 2 ** len(channels)), `channels` those of the encoder's stride-2 convs, `beta` the KL
    term's weight, `lr` Adam's, `epochs` passes over the frames."""

    image_size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 128)
    latent_dim: int = 128
    beta: float = 0.00025
    lr: float = 1e-3
    batch_size: int = 128
    epochs: int = 20
    # > 0: the latent mean's first len(POSE_LABELS) dims are also fit to the frame's pose
    # (CM-VAE's constrained dims), with this weight on their mean squared error
    pose_weight: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if not self.channels:
            raise ValueError("channels must not be empty")
        if self.image_size % (2 ** len(self.channels)):
            raise ValueError(
                f"image_size {self.image_size} is not a multiple of 2 ** {len(self.channels)} "
                f"(one halving per conv of channels={self.channels})"
            )
        if self.latent_dim < 1 or self.batch_size < 1 or self.epochs < 0:
            raise ValueError("latent_dim and batch_size must be >= 1 and epochs >= 0")
        if self.pose_weight < 0 or (self.pose_weight > 0 and self.latent_dim < len(POSE_LABELS)):
            raise ValueError(
                f"pose_weight {self.pose_weight} with latent_dim {self.latent_dim}: expected a "
                f"weight >= 0, and > 0 only with at least {len(POSE_LABELS)} latent dims"
            )

    @property
    def feature_size(self) -> int:
        """Side of the encoder's last feature map."""
        return self.image_size // 2 ** len(self.channels)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VAEConfig:
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        return cls(**d)


PRESETS: dict[str, VAEConfig] = {
    "paper": VAEConfig(
        image_size=128, channels=(32, 64, 128, 256, 512, 1024), latent_dim=1024, epochs=100
    ),
    "default": VAEConfig(
        image_size=64, channels=(16, 32, 64, 128), latent_dim=128, batch_size=32, epochs=20
    ),
}


def to_float(frames: jax.Array) -> jax.Array:
    """uint8 frames -> float32 in [0, 1]; float frames are cast to float32 unchanged."""
    if frames.dtype == jnp.uint8:
        return frames.astype(jnp.float32) / 255.0
    return frames.astype(jnp.float32)


class Encoder(nn.Module):
    """Images `(..., S, S, 3)` -> `(mean, logvar)`, each `(..., latent_dim)`."""

    channels: tuple[int, ...]
    latent_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = to_float(x)
        batch = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        for c in self.channels:
            x = nn.relu(nn.Conv(c, (3, 3), strides=(2, 2), padding="SAME")(x))
        x = x.reshape((x.shape[0], -1))
        mean = nn.Dense(self.latent_dim, name="mean")(x)
        logvar = nn.Dense(self.latent_dim, name="logvar")(x)
        return mean.reshape(batch + (-1,)), logvar.reshape(batch + (-1,))


class Decoder(nn.Module):
    """Latents `(..., latent_dim)` -> images `(..., S, S, 3)` in [0, 1], by upsample + conv
    (on XLA's CPU, stride-2 transposed convs' gradients are slower)."""

    channels: tuple[int, ...]
    image_size: int

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        batch = z.shape[:-1]
        z = z.reshape((-1, z.shape[-1]))
        s = self.image_size // 2 ** len(self.channels)
        x = nn.relu(nn.Dense(s * s * self.channels[-1])(z))
        x = x.reshape((-1, s, s, self.channels[-1]))
        for c in reversed(self.channels[:-1]):
            x = nn.relu(nn.Conv(c, (3, 3), padding="SAME")(upsample2(x)))
        x = nn.sigmoid(nn.Conv(3, (3, 3), padding="SAME")(upsample2(x)))
        return x.reshape(batch + x.shape[1:])


def upsample2(x: jax.Array) -> jax.Array:
    """2x nearest-neighbour upsampling of `(n, h, w, c)`."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


class VAE(nn.Module):
    """Encoder + reparameterised sample + decoder: `(x, key) -> (recon, mean, logvar)`."""

    config: VAEConfig

    def setup(self):
        self.encoder = make_encoder(self.config)
        self.decoder = Decoder(self.config.channels, self.config.image_size)

    def __call__(self, x: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        mean, logvar = self.encoder(x)
        z = mean + jnp.exp(0.5 * logvar) * jax.random.normal(key, mean.shape, mean.dtype)
        return self.decoder(z), mean, logvar

    def encode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        return self.encoder(x)

    def decode(self, z: jax.Array) -> jax.Array:
        return self.decoder(z)


def make_encoder(config: VAEConfig) -> Encoder:
    return Encoder(config.channels, config.latent_dim)


def init_vae(key: jax.Array, config: VAEConfig) -> dict:
    """Fresh VAE variables `{"params": {"encoder": ..., "decoder": ...}}`."""
    x = jnp.zeros((1, config.image_size, config.image_size, 3), jnp.float32)
    k_init, k_noise = jax.random.split(key)
    return VAE(config).init(k_init, x, k_noise)


def encoder_params(vae_params: dict) -> dict:
    """The encoder's own variables `{"params": ...}` out of the VAE's (or unchanged if given)."""
    p = vae_params["params"]
    return {"params": p["encoder"]} if "encoder" in p else vae_params


def encode_mean(params: dict, frames: jax.Array, config: VAEConfig | None = None) -> jax.Array:
    """Latent means `(..., latent_dim)` of frames (uint8 or float in [0, 1]), no sampling;
    `params` the VAE's variables or the encoder's, whose sizes give the module without `config`."""
    enc = encoder_params(params)
    module = make_encoder(config) if config is not None else _encoder_from_params(enc)
    mean, _ = module.apply(enc, frames)
    return mean


def _encoder_from_params(enc: dict) -> Encoder:
    p = enc["params"]
    n = sum(1 for name in p if name.startswith("Conv_"))
    channels = tuple(int(p[f"Conv_{i}"]["kernel"].shape[-1]) for i in range(n))
    return Encoder(channels, int(p["mean"]["kernel"].shape[-1]))


def reconstruct(vae_params: dict, frames: jax.Array, config: VAEConfig) -> jax.Array:
    """Decoded latent means: float images in [0, 1] (no sampling)."""
    model = VAE(config)
    mean, _ = model.apply(vae_params, frames, method=VAE.encode)
    return model.apply(vae_params, mean, method=VAE.decode)


def view_pose(state_obs: jax.Array) -> jax.Array:
    """The `POSE_LABELS` of River `state` observations `(..., 12)`: their lateral offset and
    sin(heading error) (entries 1 and 2), both negated where the camera faces against the
    river's direction (cos(heading error), entry 3, below 0)."""
    facing = jnp.where(state_obs[..., 3] < 0, -1.0, 1.0)
    return state_obs[..., 1:3] * facing[..., None]


def pose_error(mean: jax.Array, poses: jax.Array) -> jax.Array:
    """Mean squared error of latent means' pose dims `(n, latent_dim)` against `poses`
    `(n, len(POSE_LABELS))`."""
    return jnp.mean((mean[..., : len(POSE_LABELS)] - poses) ** 2)


def vae_loss(
    vae_params: dict,
    frames: jax.Array,
    key: jax.Array,
    config: VAEConfig,
    poses: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """`(loss, {"loss", "mse", "kl", "pose_mse"})`: MSE (mean over pixels) + beta * KL (sum
    over dims) + pose_weight * `pose_error` (NaN without `poses` or a weight)."""
    x = to_float(frames)
    recon, mean, logvar = VAE(config).apply(vae_params, x, key)
    mse = jnp.mean((recon - x) ** 2)
    kl = jnp.mean(-0.5 * jnp.sum(1.0 + logvar - mean**2 - jnp.exp(logvar), axis=-1))
    loss = mse + config.beta * kl
    pose_mse = jnp.float32(jnp.nan)
    if config.pose_weight > 0 and poses is not None:
        pose_mse = pose_error(mean, poses)
        loss = loss + config.pose_weight * pose_mse
    return loss, {"loss": loss, "mse": mse, "kl": kl, "pose_mse": pose_mse}


def make_optimizer(config: VAEConfig) -> optax.GradientTransformation:
    return optax.adam(config.lr)


def make_train_step(config: VAEConfig) -> Callable:
    """`(params, opt_state, batch, key, poses=None) -> (params, opt_state, metrics)`, one Adam
    step (`poses`: the batch's, for a pose-fit latent)."""
    opt = make_optimizer(config)

    def step(params, opt_state, batch, key, poses=None):
        grads, metrics = jax.grad(vae_loss, has_aux=True)(params, batch, key, config, poses)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, metrics

    return step


def make_epoch(config: VAEConfig, n_frames: int) -> Callable:
    """An epoch: `(params, opt_state, frames, key, poses=None) -> (params, opt_state, mean
    metrics)` over
    `n_frames // batch_size` shuffled minibatches, a Python loop of jitted steps (on XLA's CPU a
    `lax.scan` body's convolutions run far slower)."""
    bs = min(config.batch_size, n_frames)
    n_batches = n_frames // bs
    step = jax.jit(make_train_step(config))

    @jax.jit
    def shuffle(key):
        k_perm, k_steps = jax.random.split(key)
        idx = jax.random.permutation(k_perm, n_frames)[: n_batches * bs].reshape(n_batches, bs)
        return idx, jax.random.split(k_steps, n_batches)

    take = jax.jit(lambda frames, i: frames[i])

    def epoch(params, opt_state, frames, key, poses=None):
        idx, keys = shuffle(key)
        ms = []
        for b in range(n_batches):
            batch_poses = None if poses is None else take(poses, idx[b])
            batch = take(frames, idx[b])
            params, opt_state, m = step(params, opt_state, batch, keys[b], batch_poses)
            ms.append(m)
        return params, opt_state, jax.tree.map(lambda *v: jnp.mean(jnp.stack(v)), *ms)

    return epoch


def train_vae(
    key: jax.Array,
    frames: jax.Array,
    config: VAEConfig,
    on_epoch: Callable[[int, dict[str, float]], None] | None = None,
    poses: jax.Array | None = None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """Train a VAE on frames `(n, S, S, 3)` (uint8 or float in [0, 1]): `(vae_params, metrics)`,
    metrics "loss", "mse", "kl", "pose_mse" (epoch means) and "seconds" (the first with the
    compile), each `(config.epochs,)`; `on_epoch(epoch, metrics)` is called after each epoch.
    `poses` `(n, len(POSE_LABELS))`: each frame's, which a config with a `pose_weight` needs."""
    frames = jnp.asarray(frames)
    if frames.shape[1:] != (config.image_size, config.image_size, 3):
        raise ValueError(
            f"frames of shape {frames.shape}; expected (n, {config.image_size}, "
            f"{config.image_size}, 3) for this config"
        )
    if config.pose_weight > 0:
        want = (frames.shape[0], len(POSE_LABELS))
        if poses is None or tuple(jnp.shape(poses)) != want:
            got = None if poses is None else tuple(jnp.shape(poses))
            raise ValueError(
                f"poses of shape {got}: expected {want} (one pose a frame) for pose_weight "
                f"{config.pose_weight}"
            )
        poses = jnp.asarray(poses, jnp.float32)
    else:
        poses = None
    k_init, k_train = jax.random.split(key)
    params = jax.jit(init_vae, static_argnums=1)(k_init, config)
    opt_state = make_optimizer(config).init(params)
    epoch = make_epoch(config, int(frames.shape[0]))
    history: dict[str, list[float]] = {
        "loss": [],
        "mse": [],
        "kl": [],
        "pose_mse": [],
        "seconds": [],
    }
    for e, k in enumerate(jax.random.split(k_train, config.epochs)):
        t0 = time.perf_counter()
        params, opt_state, m = epoch(params, opt_state, frames, k, poses)
        m = {name: float(v) for name, v in m.items()}
        m["seconds"] = time.perf_counter() - t0
        for name in history:
            history[name].append(m[name])
        if on_epoch is not None:
            on_epoch(e, m)
    return params, {name: np.asarray(v) for name, v in history.items()}


# -- checkpoints ------------------------------------------------------------------------------


def abstract_encoder_params(config: VAEConfig) -> Any:
    """ShapeDtypeStructs of the encoder's variables (no compile, no allocation)."""
    x = jax.ShapeDtypeStruct((1, config.image_size, config.image_size, 3), jnp.float32)
    return jax.eval_shape(make_encoder(config).init, jax.random.key(0), x)


def save_encoder(path: str | Path, params: dict, config: VAEConfig) -> Path:
    """Write the encoder's variables (orbax, `path/encoder`; from the VAE's or its own) and
    `path/vae_config.json`, replacing a checkpoint there; returns the directory."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    enc = jax.tree.map(np.asarray, encoder_params(params))
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path / ENCODER_DIR, enc, force=True)
        ckpt.wait_until_finished()
    (path / CONFIG_FILE).write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    return path


def load_config(path: str | Path) -> VAEConfig:
    """The `VAEConfig` saved at an encoder directory (a ValueError naming the file when it is
    missing or not a VAE configuration)."""
    f = Path(path) / CONFIG_FILE
    if not f.is_file():
        raise ValueError(f"no VAE encoder at {path}: {f} does not exist")
    try:
        return VAEConfig.from_dict(json.loads(f.read_text()))
    except (ValueError, TypeError, KeyError, AttributeError) as e:
        raise ValueError(f"{f}: not a VAE configuration ({type(e).__name__}: {e})") from None


def load_encoder(path: str | Path) -> tuple[dict, VAEConfig]:
    """`(encoder_variables, config)` from a directory written by `save_encoder`; missing weights
    or shapes other than the config's are a ValueError, checked before anything is read."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    config = load_config(path)
    weights = path / ENCODER_DIR
    if not weights.is_dir():
        raise ValueError(
            f"no VAE encoder weights at {path}: {weights} does not exist "
            f"(only {CONFIG_FILE}); save them with save_encoder"
        )
    abstract = abstract_encoder_params(config)
    with ocp.StandardCheckpointer() as ckpt:
        try:
            stored = ckpt.metadata(weights).item_metadata
        except Exception as e:  # noqa: BLE001 (orbax and tensorstore raise their own kinds)
            raise ValueError(
                f"{weights}: not readable encoder weights ({type(e).__name__})"
            ) from None
        _check_shapes(path, config, abstract, stored)
        params = ckpt.restore(weights, abstract)
    return params, config


def _check_shapes(path: Path, config: VAEConfig, expected: Any, stored: Any) -> None:
    """A ValueError naming the first variable whose stored shape is not the configuration's."""
    leaf = lambda x: hasattr(x, "shape")  # noqa: E731
    want = {
        jax.tree_util.keystr(k): v.shape for k, v in jax.tree_util.tree_leaves_with_path(expected)
    }
    have = {
        jax.tree_util.keystr(k): tuple(v.shape)
        for k, v in jax.tree_util.tree_leaves_with_path(stored, is_leaf=leaf)
    }
    for name in sorted(set(want) | set(have)):
        if want.get(name) != have.get(name):
            raise ValueError(
                f"{path}: the encoder weights do not match {CONFIG_FILE} (image_size "
                f"{config.image_size}, channels {list(config.channels)}, latent_dim "
                f"{config.latent_dim}): {name} is {have.get(name)} in the weights, "
                f"{want.get(name)} for that configuration"
            )
