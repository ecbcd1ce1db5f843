"""Networks and action distributions: `ActionSpec` (the one description of a discrete action
space), `ActorCritic` (the agent), `PolicyNet` (the BC expert), MLP and CNN torsos with
orthogonal initialisation as in SB3 / purejaxrl.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


def _split(x: jax.Array, action_dims: tuple[int, ...]) -> list[jax.Array]:
    return jnp.split(x, np.cumsum(action_dims)[:-1], axis=-1)


class MultiCategorical(distrax.Distribution):
    """Independent categoricals over branches: `logits (..., sum(action_dims))`, events int32
    `(..., k)`; log-prob and entropy sum over branches."""

    def __init__(self, logits: jax.Array, action_dims: tuple[int, ...]):
        self._logits = logits
        self._dims = tuple(action_dims)
        self._branches = [distrax.Categorical(logits=lg) for lg in _split(logits, self._dims)]

    @property
    def logits(self) -> jax.Array:
        return self._logits

    @property
    def event_shape(self) -> tuple[int, ...]:
        return (len(self._dims),)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self._logits.shape[:-1]

    def _sample_n(self, key: jax.Array, n: int) -> jax.Array:
        keys = jax.random.split(key, len(self._dims))
        samples = [b._sample_n(k, n) for b, k in zip(self._branches, keys, strict=True)]
        return jnp.stack(samples, axis=-1).astype(jnp.int32)

    def log_prob(self, value: jax.Array) -> jax.Array:
        return sum(b.log_prob(value[..., i]) for i, b in enumerate(self._branches))

    def entropy(self) -> jax.Array:
        return sum(b.entropy() for b in self._branches)

    def mode(self) -> jax.Array:
        return jnp.stack([b.mode() for b in self._branches], axis=-1).astype(jnp.int32)


@dataclass(frozen=True)
class ActionSpec:
    """A discrete action space as the agents see it; hashable, so a static value.

    `dims`: choices per branch, `(n,)` for `Discrete(n)`; `multi`: actions have a branch axis,
    `(..., k)` (`MultiDiscrete`, even with one branch), else `(...)`.
    """

    dims: tuple[int, ...]
    multi: bool

    def __post_init__(self):
        object.__setattr__(self, "dims", tuple(int(n) for n in self.dims))

    @classmethod
    def of(cls, space) -> ActionSpec:
        """The spec of a gymnax `Discrete` or synjax `MultiDiscrete` space."""
        if hasattr(space, "nvec"):
            return cls(tuple(space.nvec), True)
        if hasattr(space, "n"):
            return cls((space.n,), False)
        raise ValueError(
            f"unsupported action space {space!r}: expected Discrete(n) or MultiDiscrete(nvec)"
        )

    @property
    def n_logits(self) -> int:
        """Logits a policy emits, `sum(dims)`."""
        return sum(self.dims)

    def shape(self, *batch: int) -> tuple[int, ...]:
        """The shape of a `batch` of actions."""
        return (*batch, len(self.dims)) if self.multi else tuple(batch)

    def distribution(self, logits: jax.Array):
        """The distrax distribution over actions for `logits (..., n_logits)`."""
        if self.multi:
            return MultiCategorical(logits, self.dims)
        return distrax.Categorical(logits=logits)

    def one_hot(self, actions: jax.Array) -> jax.Array:
        """`(..., n_logits)` hard-target logits for `actions`: 0 at the action, -1e9 elsewhere."""
        acts = actions[..., None] if not self.multi else actions
        parts = [
            jnp.where(jax.nn.one_hot(acts[..., i], n) > 0, 0.0, -1e9)
            for i, n in enumerate(self.dims)
        ]
        return jnp.concatenate(parts, axis=-1)

    def cross_entropy(self, target_logits: jax.Array, logits: jax.Array) -> jax.Array:
        """`(...)`: `H(p_target, p)` summed over branches, for logits `(..., n_logits)`."""
        total = 0.0
        pairs = zip(_split(target_logits, self.dims), _split(logits, self.dims), strict=True)
        for t, lg in pairs:
            total = total - jnp.sum(jax.nn.softmax(t) * jax.nn.log_softmax(lg), axis=-1)
        return total

    def matches(self, a: jax.Array, b: jax.Array) -> jax.Array:
        """`(...)` bool: `a == b` on every branch."""
        return jnp.all(a == b, axis=-1) if self.multi else a == b


def _dense(features: int, scale: float) -> nn.Dense:
    return nn.Dense(
        features, kernel_init=nn.initializers.orthogonal(scale), bias_init=nn.initializers.zeros
    )


class MLP(nn.Module):
    """tanh MLP with orthogonal init (hidden gain sqrt 2); output `(..., out)`. `layer_norm`:
    Dense -> LayerNorm -> tanh, so the units cannot all saturate."""

    hidden: Sequence[int]
    out: int
    out_scale: float
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for h in self.hidden:
            x = _dense(h, np.sqrt(2.0))(x)
            x = nn.tanh(nn.LayerNorm()(x) if self.layer_norm else x)
        return _dense(self.out, self.out_scale)(x)


class PatchConv(nn.Module):
    """`nn.Conv(features, (k, k), strides=(s, s))`, 'SAME', with its parameters, as one matmul
    over image patches: XLA:CPU runs convolutions inside a `lax.scan` far slower (jax-ml/jax#12868,
    docs/benchmarks.md)."""

    features: int
    kernel_size: int = 3
    stride: int = 2
    kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k, s = self.kernel_size, self.stride
        kernel = self.param("kernel", self.kernel_init, (k, k, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        h, w = x.shape[-3], x.shape[-2]
        out_h, out_w = -(-h // s), -(-w // s)
        pad_h = max((out_h - 1) * s + k - h, 0)  # as XLA pads: the extra row at the end
        pad_w = max((out_w - 1) * s + k - w, 0)
        x = jnp.pad(
            x, ((0, 0), (pad_h // 2, pad_h - pad_h // 2), (pad_w // 2, pad_w - pad_w // 2), (0, 0))
        )
        patches = jnp.concatenate(
            [
                x[:, i : i + s * (out_h - 1) + 1 : s, j : j + s * (out_w - 1) + 1 : s, :]
                for i in range(k)
                for j in range(k)
            ],
            axis=-1,
        )
        return patches @ kernel.reshape(-1, self.features) + bias


class CNNTorso(nn.Module):
    """Images `(..., H, W, C)` of pixel values 0..255 (any dtype, scaled by 1/255) -> features:
    3 stride-2 3x3 `PatchConv`s, ReLU, a 256-unit dense layer."""

    channels: Sequence[int] = (16, 32, 32)
    features: int = 256

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = x.astype(jnp.float32) / 255.0
        batch = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        for i, c in enumerate(self.channels):
            conv = PatchConv(
                c, 3, 2, kernel_init=nn.initializers.orthogonal(np.sqrt(2)), name=f"Conv_{i}"
            )
            x = nn.relu(conv(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(_dense(self.features, np.sqrt(2.0))(x))
        return x.reshape(batch + (self.features,))


class _Head(nn.Module):
    """Torso + MLP producing `out` values."""

    hidden: Sequence[int]
    out: int
    out_scale: float
    torso: str
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = CNNTorso()(obs) if self.torso == "cnn" else obs.astype(jnp.float32)
        return MLP(self.hidden, self.out, self.out_scale, self.layer_norm)(x)


class ActorCritic(nn.Module):
    """Separate policy and value networks: `(logits (..., n_logits), value (...))`. `torso`:
    "mlp" or "cnn" (images `(H, W, C)`); losses read `action_spec` from the network."""

    action_spec: ActionSpec
    hidden: Sequence[int] = (64, 64)
    torso: str = "mlp"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        logits = _Head(self.hidden, self.action_spec.n_logits, 0.01, self.torso, name="policy")(obs)
        value = _Head(self.hidden, 1, 1.0, self.torso, name="value")(obs)
        return logits, value[..., 0]


# CNN rows per forward pass (`apply_rows`): patches are ~0.3 MB per 64 x 64 frame.
CNN_CHUNK_ROWS = 128


def apply_rows(network: nn.Module, params, obs: jax.Array):
    """`network.apply(params, obs)` for `obs (N, ...)`; with the CNN torso in chunks of
    `CNN_CHUNK_ROWS` (a `lax.map`), so the patches exist for one chunk at a time."""
    n, rows = obs.shape[0], CNN_CHUNK_ROWS
    if network.torso != "cnn" or n <= rows:
        return network.apply(params, obs)
    pad = (-n) % rows
    if pad:
        obs = jnp.concatenate([obs, jnp.zeros((pad, *obs.shape[1:]), obs.dtype)])
    out = jax.lax.map(
        lambda chunk: network.apply(params, chunk), obs.reshape((-1, rows, *obs.shape[1:]))
    )
    return jax.tree.map(lambda y: y.reshape((-1, *y.shape[2:]))[:n], out)


class PolicyNet(nn.Module):
    """A policy alone (the BC expert): `logits (..., action_spec.n_logits)`. With the CNN torso
    its head is layer-normalised, against the collapse in docs/river.md; the MLP keeps the
    shipped expert weights' format."""

    action_spec: ActionSpec
    hidden: Sequence[int] = (32, 32)
    torso: str = "mlp"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        n_logits, cnn = self.action_spec.n_logits, self.torso == "cnn"
        return _Head(self.hidden, n_logits, 0.01, self.torso, layer_norm=cnn, name="policy")(obs)
