"""Combining a program's lane switches with values.

A program built for several methods (`synjax.agents.config.LaneValues`) asks each lane's
switch (`LaneValues.switch`, `LaneValues.chooses`): a Python bool where every lane of the
program agrees, so the other branch is never traced, or a traced bool where lanes differ. These
helpers take either, so the trainer's pieces read the same in both cases.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def lane_where(on: bool | jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """`a` in lanes whose switch is on, else `b` (a Python bool picks one statically)."""
    if isinstance(on, bool):
        return a if on else b
    return jnp.where(on, a, b)


def lane_and(on: bool | jax.Array, x: jax.Array) -> jax.Array:
    """`on & x`, with a Python bool `on` folded away."""
    if isinstance(on, bool):
        return x if on else jnp.zeros_like(x, bool)
    return on & x


def lane_not(on: bool | jax.Array) -> bool | jax.Array:
    """The switch `on` negated (a Python bool stays one)."""
    return (not on) if isinstance(on, bool) else ~on


def lane_select(on: bool | jax.Array, new: Any, old: Any) -> Any:
    """The pytree `new` in lanes whose switch is on, else `old` (leaf by leaf)."""
    if isinstance(on, bool):
        return new if on else old
    return jax.tree.map(lambda a, b: jnp.where(on, a, b), new, old)
