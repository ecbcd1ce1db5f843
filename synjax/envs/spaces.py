"""Spaces missing from gymnax 1.0: `MultiDiscrete`, with the gymnax `Space` interface."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from gymnax.environments import spaces


class MultiDiscrete(spaces.Space):
    """A vector of independent discrete choices; branch `i` takes values `0 .. nvec[i]-1`.

    Samples and members are int32 arrays of shape `(len(nvec),)`.
    """

    def __init__(self, nvec: Sequence[int]):
        nvec = tuple(int(n) for n in nvec)
        if not nvec or any(n < 1 for n in nvec):
            raise ValueError(f"MultiDiscrete needs a non-empty nvec of positive ints, got {nvec}")
        self.nvec = nvec
        self.shape = (len(nvec),)
        self.dtype = jnp.int32

    def __repr__(self) -> str:
        return f"MultiDiscrete({list(self.nvec)})"

    def sample(self, key: jax.Array) -> jax.Array:
        u = jax.random.uniform(key, self.shape)
        return jnp.floor(u * jnp.asarray(self.nvec)).astype(self.dtype)

    def contains(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        ok_shape = x.shape == self.shape
        in_range = jnp.all((x >= 0) & (x < jnp.asarray(self.nvec)))
        return jnp.logical_and(ok_shape, in_range)
