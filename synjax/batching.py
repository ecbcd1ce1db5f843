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
_WHERE_BATCH: dict[Any, Any] = {}


def where_any(fn: Callable[..., Any], pred: jax.Array, fallback: Any, *args: Any) -> Any:
    """`fn(*args)` where `pred`, else `fallback`, computed only when some `pred` holds.

    Under `jax.vmap` (nested too) the batch is flattened and `fn` runs inside one `lax.cond`
    on "any `pred`" (a vmapped `cond` would compute it everywhere); results equal computing
    `fn` everywhere and selecting. Arguments that no vmap batches (an env's params) stay
    unbatched: `fn` is vmapped over the others alone, so a large shared argument is never
    broadcast along the batch. `fn` is cached by identity: pass traced values as `args`, not
    in a closure.
    """
    if fn not in _WHERE_ANY:

        @jax.custom_batching.custom_vmap
        def one(pred, fallback, *args):
            return jax.lax.cond(pred, lambda _: fn(*args), lambda _: fallback, None)

        @one.def_vmap
        def _batch(axis_size, in_batched, pred, fallback, *args):
            pred, fallback = _with_batch_axis([pred, fallback], in_batched[:2], axis_size)
            leaves, tree = jax.tree.flatten(list(args))
            mask = tuple(bool(b) for b in jax.tree.leaves(list(in_batched[2:])))
            out = _where_batch(fn, tree, mask)(pred, fallback, *leaves)
            return out, jax.tree.map(lambda _: True, out)

        _WHERE_ANY[fn] = one
    return _WHERE_ANY[fn](pred, fallback, *args)


def _select(pred, new, old):
    return jax.tree.map(
        lambda r, s: jnp.where(pred.reshape(pred.shape + (1,) * (r.ndim - pred.ndim)), r, s),
        new,
        old,
    )


def _where_batch(fn: Callable[..., Any], tree: Any, mask: tuple[bool, ...]) -> Any:
    """`where_any`'s batch: `(pred, fallback, *leaves)` with `pred`, `fallback` and the leaves
    of `fn`'s arguments (`tree`) that `mask` marks batched along axis 0, the others shared; a
    `custom_vmap` function whose vmap rule flattens an outer vmap into the batch (a shared
    leaf that the outer vmap batches joins the batched ones)."""
    key = (fn, tree, mask)
    if key not in _WHERE_BATCH:
        in_axes = [0 if b else None for b in mask]

        def each(*leaves):
            return fn(*jax.tree.unflatten(tree, list(leaves)))

        @jax.custom_batching.custom_vmap
        def batch(pred, fallback, *leaves):
            return jax.lax.cond(
                jnp.any(pred),
                lambda _: _select(pred, jax.vmap(each, in_axes=in_axes)(*leaves), fallback),
                lambda _: fallback,
                None,
            )

        @batch.def_vmap
        def _flatten(axis_size, in_batched, pred, fallback, *leaves):
            pred, fallback = _with_batch_axis([pred, fallback], in_batched[:2], axis_size)
            n = pred.shape[1]

            def flat(x):
                return x.reshape((axis_size * n,) + x.shape[2:])

            new, new_mask = [], []
            for x, inner, outer in zip(leaves, mask, in_batched[2:], strict=True):
                if inner and not outer:
                    x = _broadcast(x, axis_size)
                elif outer and not inner:
                    x = jax.vmap(lambda y: _broadcast(y, n))(x)
                new.append(flat(x) if inner or outer else x)
                new_mask.append(bool(inner or outer))
            out = _where_batch(fn, tree, tuple(new_mask))(
                flat(pred), jax.tree.map(flat, fallback), *new
            )
            out = jax.tree.map(lambda x: x.reshape((axis_size, n) + x.shape[1:]), out)
            return out, jax.tree.map(lambda _: True, out)

        _WHERE_BATCH[key] = batch
    return _WHERE_BATCH[key]


def _broadcast(x: Any, size: int) -> Any:
    """`x` repeated along a new leading axis of `size` (PRNG keys too)."""
    return jax.vmap(lambda: x, axis_size=size)()


def flat_batched(fn: Callable[..., Any], shared: int = 0) -> Any:
    """`fn` (arguments and outputs with a batch axis 0) as a `custom_vmap` function that, under
    any nesting of `jax.vmap`, is called once on the flattened batch. Its last `shared`
    arguments are the batch's in common (an env's params): passed on as they are, never
    broadcast; a vmap that batches one is an error."""

    @jax.custom_batching.custom_vmap
    def flat(*args):
        return fn(*args)

    @flat.def_vmap
    def _flatten(axis_size, in_batched, *args):
        if not shared:
            return _flattened(flat, axis_size, in_batched, args)
        if any(jax.tree.leaves(in_batched[-shared:])):
            raise ValueError(
                f"flat_batched: its last {shared} argument(s) are shared by the batch, but a "
                "vmap batches them (vmap over them outside, with the other arguments inside)"
            )
        common = args[-shared:]
        return _flattened(
            lambda *own: flat(*own, *common), axis_size, in_batched[:-shared], args[:-shared]
        )

    return flat


def _with_batch_axis(args, in_batched, size: int):
    """`args` with every unbatched leaf broadcast along a new leading axis of `size`."""

    def one(x, batched):
        return x if batched else _broadcast(x, size)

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
