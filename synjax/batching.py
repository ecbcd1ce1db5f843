"""Batch-level work under `jax.vmap`: `where_any` (work few elements need, as one real branch)
and `flat_batched` (nested vmaps flattened into one batch). Imports no env library, so the
trainer can use it without starting JAX's backend at import.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

_WHERE_ANY: dict[Any, Any] = {}


def where_any(fn: Callable[..., Any], pred: jax.Array, fallback: Any, *args: Any) -> Any:
    """`fn(*args)` where `pred`, else `fallback`, computed only when some `pred` holds.

    Under `jax.vmap` (nested too) the batch is flattened and `fn` runs inside one `lax.cond`
    on "any `pred`" (a vmapped `cond` would compute it everywhere); results equal computing
    `fn` everywhere and selecting. `fn` is cached by identity: pass traced values as `args`,
    not in a closure.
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
    """`fn` (arguments and outputs with a batch axis 0) as a `custom_vmap` function that, under
    any nesting of `jax.vmap`, is called once on the flattened batch."""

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
    """`flat_batched`'s vmap rule; `fn` is the custom_vmap function itself, so nested vmaps
    flatten all the way."""
    args = _with_batch_axis(args, in_batched, axis_size)
    n = jax.tree.leaves(args[0])[0].shape[1]
    flat = jax.tree.map(lambda x: x.reshape((axis_size * n,) + x.shape[2:]), args)
    out = fn(*flat)
    out = jax.tree.map(lambda x: x.reshape((axis_size, n) + x.shape[1:]), out)
    return out, jax.tree.map(lambda _: True, out)
