"""Batch-level work under `jax.vmap`: `flat_batched` and `where_any`.

A `lax.cond` under `vmap` becomes a select that computes both branches for every element. For
work that only a few elements of a batch need at a time (an env reset where an episode ended,
a slot's next episode), `where_any` flattens the whole batch, across any nesting of vmaps, with
`jax.custom_batching.custom_vmap`, and runs the work inside one `lax.cond` on "any element
needs it", which XLA runs as a branch. `flat_batched` is the flattening on its own (the River
camera renders a batch of any shape as one flat batch with it). This module imports no env
library, so the trainer can use it without starting JAX's backend at import.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

_WHERE_ANY: dict[Any, Any] = {}


def where_any(fn: Callable[..., Any], pred: jax.Array, fallback: Any, *args: Any) -> Any:
    """`fn(*args)` where `pred`, else `fallback`, computed only when some `pred` holds.

    One element: `lax.cond(pred, fn(*args), fallback)`. Under `jax.vmap` (nested too) a
    vmapped `cond` would compute `fn` for every element at every call; here the whole batch
    is flattened (`jax.custom_batching.custom_vmap`) and `fn`, vmapped over it, runs inside one
    `lax.cond` on "any `pred`", which XLA runs as a branch. The results are exactly those of
    computing `fn` everywhere and selecting. `fn` must be a function of its arguments alone
    (pass traced values as `args`, not in a closure); it is cached by identity.
    """
    if fn not in _WHERE_ANY:

        def select(pred, new, old):
            return jax.tree.map(
                lambda r, s: jnp.where(
                    pred.reshape(pred.shape + (1,) * (r.ndim - pred.ndim)), r, s
                ),
                new,
                old,
            )

        @flat_batched
        def batch(pred, fallback, *args):  # every argument batched along axis 0
            return jax.lax.cond(
                jnp.any(pred),
                lambda _: select(pred, jax.vmap(fn)(*args), fallback),
                lambda _: fallback,
                None,
            )

        @jax.custom_batching.custom_vmap
        def one(pred, fallback, *args):
            return jax.lax.cond(pred, lambda _: fn(*args), lambda _: fallback, None)

        @one.def_vmap
        def _batch(axis_size, in_batched, *all_args):
            out = batch(*_with_batch_axis(all_args, in_batched, axis_size))
            return out, jax.tree.map(lambda _: True, out)

        _WHERE_ANY[fn] = one
    return _WHERE_ANY[fn](pred, fallback, *args)


def flat_batched(fn: Callable[..., Any]) -> Any:
    """`fn`, whose arguments all carry a batch axis 0, as a `custom_vmap` function: under
    `jax.vmap` the new axis and the batch axis are flattened into one (unbatched arguments
    broadcast), `fn` is called once on that, and the result is split back; nested vmaps
    flatten all the way. `fn`'s outputs carry the batch axis 0 too."""

    @jax.custom_batching.custom_vmap
    def flat(*args):
        return fn(*args)

    @flat.def_vmap
    def _flatten(axis_size, in_batched, *args):
        return _flattened(flat, axis_size, in_batched, args)

    return flat


def _with_batch_axis(args, in_batched, size: int):
    """`args` with every unbatched leaf broadcast along a new leading axis of `size`."""

    def one(x, batched):
        return x if batched else jax.vmap(lambda: x, axis_size=size)()  # PRNG keys too

    return [jax.tree.map(one, a, b) for a, b in zip(args, in_batched, strict=True)]


def _flattened(fn, axis_size: int, in_batched, args):
    """`flat_batched`'s vmap rule: `fn` (the custom_vmap function itself, so that nested vmaps
    flatten all the way) on the flattened arguments, the result split back."""
    args = _with_batch_axis(args, in_batched, axis_size)
    n = jax.tree.leaves(args[0])[0].shape[1]
    flat = jax.tree.map(lambda x: x.reshape((axis_size * n,) + x.shape[2:]), args)
    out = fn(*flat)
    out = jax.tree.map(lambda x: x.reshape((axis_size, n) + x.shape[1:]), out)
    return out, jax.tree.map(lambda _: True, out)
