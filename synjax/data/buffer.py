"""The expert's dataset D_E: fixed-capacity (observation, action) rows, each with the river it
was flown on and whether the advantage selection chose it, that grow inside the jitted training
scan (pure jnp, static shapes); demonstration rows are never evicted.

Specification/details: docs/demonstrations.md#the-experts-dataset-synjaxdatabuffer
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# Odd multipliers for the two 32-bit row hashes (duplicates are then confirmed exactly).
_HASH_SEEDS = (0x9E3779B1, 0x85EBCA77)


@struct.dataclass
class ExpertDataset:
    obs: jax.Array  # (C, *obs_shape), the observations' dtype (float32, or uint8 for images)
    act: jax.Array  # (C,) or (C, k) int32
    valid: jax.Array  # (C,) bool
    order: jax.Array  # (C,) int32 insertion order, -1 for never-filled rows
    is_demo: jax.Array  # (C,) bool
    river: jax.Array  # (C,) int32 the river of each row (a bank's `BankState.river`), else 0
    by_advantage: jax.Array  # (C,) bool appended by the advantage selection (not demo/eval rows)
    next_order: jax.Array  # int32

    @property
    def capacity(self) -> int:
        return self.valid.shape[0]

    def size(self) -> jax.Array:
        return self.valid.sum()


def stored_observations(obs: np.ndarray, obs_dtype: np.dtype = np.float32) -> np.ndarray:
    """The host demonstration observations `obs` in the dataset's dtype (the env's: uint8 for
    camera images); a ValueError where they are not exact in it."""
    obs_dtype = np.dtype(obs_dtype)
    stored = np.asarray(obs).astype(obs_dtype)
    if not np.array_equal(stored.astype(np.float64), np.asarray(obs, np.float64)):
        raise ValueError(
            f"the demonstration observations are not exact in the observation dtype {obs_dtype} "
            f"(range {np.min(obs)} .. {np.max(obs)})"
        )
    return stored


def env_state_river(state: Any) -> jax.Array | None:
    """The `river` field of an env state (a bank's, `BankState`), looking through wrappers'
    `inner` states; None for an env state without one."""
    for _ in range(8):
        river = getattr(state, "river", None)
        if river is not None:
            return jnp.asarray(river, jnp.int32)
        state = getattr(state, "inner", None)
        if state is None:
            return None
    return None


def row_rivers(river: Any, n: int) -> jax.Array:
    """`river` `(n,)` as int32, or n zeros where it is None (rows of no known river)."""
    if river is None:
        return jnp.zeros((n,), jnp.int32)
    river = jnp.asarray(river).astype(jnp.int32)
    if river.shape != (n,):
        raise ValueError(f"rivers of shape {river.shape}: expected one per row, ({n},)")
    return river


def from_demonstrations(
    obs: np.ndarray | jax.Array,
    act: np.ndarray | jax.Array,
    capacity: int,
    obs_dtype: np.dtype = np.float32,
    river: np.ndarray | jax.Array | None = None,
) -> ExpertDataset:
    """A dataset of `capacity` rows whose first are the demonstrations, in `obs_dtype`, with
    their `river` (None: 0). JAX arrays (traced ones too) are taken as they are, so that a
    program can take the demonstrations as arguments instead of constants; host ones must be
    exact in `obs_dtype`."""
    n = obs.shape[0]
    if n >= capacity:
        raise ValueError(
            f"dataset_capacity={capacity} must exceed the number of demonstration rows ({n})"
        )
    pad = capacity - n
    if isinstance(obs, np.ndarray):
        obs = stored_observations(obs, obs_dtype)
    obs = jnp.asarray(obs).astype(obs_dtype)
    act = jnp.asarray(act).astype(jnp.int32)
    row = jnp.arange(capacity)
    return ExpertDataset(
        obs=jnp.concatenate([obs, jnp.zeros((pad,) + obs.shape[1:], obs.dtype)]),
        act=jnp.concatenate([act, jnp.zeros((pad,) + act.shape[1:], jnp.int32)]),
        valid=row < n,
        order=jnp.where(row < n, row, -1).astype(jnp.int32),
        is_demo=row < n,
        river=jnp.concatenate([row_rivers(river, n), jnp.zeros((pad,), jnp.int32)]),
        by_advantage=jnp.zeros((capacity,), bool),
        next_order=jnp.int32(n),
    )


def _flat_rows(obs: jax.Array, act: jax.Array) -> jax.Array:
    """(R, D) uint32 view of each row's observation bits and action."""
    r = obs.shape[0]
    o = jax.lax.bitcast_convert_type(obs.reshape(r, -1).astype(jnp.float32), jnp.uint32)
    a = act.reshape(r, -1).astype(jnp.uint32)
    return jnp.concatenate([o, a], axis=1)


def _mix32(x: jax.Array) -> jax.Array:
    """MurmurHash3's 32-bit finaliser (a bijection in which every input bit moves every output bit)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def duplicate_mask(rows: jax.Array, valid: jax.Array, order: jax.Array) -> jax.Array:
    """True for valid rows equal to an earlier-ordered valid row. `rows` (R, D) uint32."""
    d = rows.shape[1]
    w = [
        jnp.asarray(
            (np.random.default_rng(s).integers(0, 2**31, d, dtype=np.uint64) * 2 + 1).astype(
                np.uint32
            )
        )
        for s in _HASH_SEEDS
    ]
    # Mix each word first: a weighted sum of raw float bits keeps ~9 bits of a {0, 1} observation
    # (1.0f = 127 * 2^23), and collisions interleaved in the sort let true duplicates through.
    h1 = jnp.sum(_mix32(rows) * w[0], axis=1, dtype=jnp.uint32)
    h2 = jnp.sum(_mix32(rows ^ jnp.uint32(0x5BD1E995)) * w[1], axis=1, dtype=jnp.uint32)
    perm = jnp.lexsort((order, h2, h1, ~valid))  # last key is primary: valid rows first
    rs, vs, h1s, h2s = rows[perm], valid[perm], h1[perm], h2[perm]
    same_prev = (
        vs[1:]
        & vs[:-1]
        & (h1s[1:] == h1s[:-1])
        & (h2s[1:] == h2s[:-1])
        & jnp.all(rs[1:] == rs[:-1], axis=1)
    )
    dup_sorted = jnp.concatenate([jnp.zeros((1,), bool), same_prev])
    return jnp.zeros_like(valid).at[perm].set(dup_sorted)


def append(
    ds: ExpertDataset,
    obs: jax.Array,
    act: jax.Array,
    keep: jax.Array,
    dedup: bool,
    on: bool | jax.Array = True,
    river: jax.Array | None = None,
    by_advantage: bool | jax.Array = False,
) -> tuple[ExpertDataset, jax.Array]:
    """Insert the rows of `obs` (M, *obs_shape) and `act` (M,) or (M, k), flown on `river`
    (M,) (None: 0), where `keep` (M,) (later = newer), first removing duplicates of (obs, act)
    over the whole dataset with `dedup`; returns `(dataset, rows_added)`. The new rows are
    marked `by_advantage` (the advantage selection's; else evaluation rows). Where the traced
    `on` is False the dataset comes back unchanged, so the caller need not keep the old one
    beside it to select per lane."""
    c = ds.capacity
    obs = obs.astype(ds.obs.dtype)
    act = act.astype(jnp.int32)
    river = row_rivers(river, obs.shape[0])
    if on is not True:
        keep = keep & on
    new_order = ds.next_order + jnp.cumsum(keep) - 1
    valid, is_demo = ds.valid, ds.is_demo
    if dedup:
        rows = _flat_rows(jnp.concatenate([ds.obs, obs]), jnp.concatenate([ds.act, act]))
        all_valid = jnp.concatenate([ds.valid, keep])
        all_order = jnp.concatenate([ds.order, new_order])
        dup = duplicate_mask(rows, all_valid, all_order)
        valid = ds.valid & ~(dup[:c] if on is True else dup[:c] & on)
        keep = keep & ~dup[c:]
    n_new = keep.sum()
    # Slots by eviction priority: free rows, then appended rows oldest first; demos never.
    priority = jnp.where(~valid, -1, jnp.where(is_demo, jnp.iinfo(jnp.int32).max, ds.order))
    slots = jnp.argsort(priority)
    room = jnp.sum(~is_demo | ~valid)
    # Newest rows get rank 0: if they don't all fit, the oldest new ones are dropped.
    rank_from_newest = n_new - jnp.cumsum(keep)
    fits = keep & (rank_from_newest < room)
    # Oldest kept new row takes the first (most evictable) slot.
    slot_rank = jnp.cumsum(fits) - 1
    target = jnp.where(fits, slots[jnp.clip(slot_rank, 0, c - 1)], c)
    added = fits.sum()
    order_new = ds.next_order + jnp.cumsum(fits) - 1
    out = ExpertDataset(
        obs=ds.obs.at[target].set(obs, mode="drop"),
        act=ds.act.at[target].set(act, mode="drop"),
        valid=valid.at[target].set(True, mode="drop"),
        order=ds.order.at[target].set(order_new.astype(jnp.int32), mode="drop"),
        is_demo=is_demo.at[target].set(False, mode="drop"),
        river=ds.river.at[target].set(river, mode="drop"),
        by_advantage=ds.by_advantage.at[target].set(jnp.asarray(by_advantage, bool), mode="drop"),
        next_order=ds.next_order + added.astype(jnp.int32),
    )
    return out, added


def latest_rows(ds: ExpertDataset, k: int) -> tuple[jax.Array, jax.Array]:
    """`(indices (k,), valid (k,))`: the k newest valid rows (fewer valid when the set is small)."""
    k = min(k, ds.capacity)
    score = jnp.where(ds.valid, ds.order, -1)
    top, idx = jax.lax.top_k(score, k)
    return idx, top >= 0


def latest_rows_mixed(
    ds: ExpertDataset, k: int, advantage_share: float | jax.Array
) -> tuple[jax.Array, jax.Array]:
    """`(indices (k,), valid (k,))` like `latest_rows`, but with the window shared between the
    sources: the newest `round(advantage_share * k)` rows of the advantage selection (all of
    them where fewer), the rest of the window the newest other rows (demonstrations and
    evaluation rows), and where those run short, more of the newest advantage rows. A share of
    0 (traced or not) is `latest_rows` exactly: the newest rows whatever their source."""
    k = min(k, ds.capacity)
    plain = latest_rows(ds, k)
    if isinstance(advantage_share, (int, float)) and advantage_share == 0:
        return plain
    top_a, idx_a = jax.lax.top_k(jnp.where(ds.valid & ds.by_advantage, ds.order, -1), k)
    top_o, idx_o = jax.lax.top_k(jnp.where(ds.valid & ~ds.by_advantage, ds.order, -1), k)
    count_a, count_o = (top_a >= 0).sum(), (top_o >= 0).sum()
    share = jnp.asarray(advantage_share, jnp.float32)
    n_adv = jnp.minimum(jnp.round(share * k).astype(jnp.int32), count_a)
    n_other = jnp.minimum(k - n_adv, count_o)
    n_adv = jnp.minimum(count_a, k - n_other)
    rank = jnp.arange(k)
    taken = jnp.concatenate([rank < n_adv, rank < n_other])  # each top_k is newest first
    first = jnp.argsort(~taken, stable=True)[:k]  # the taken rows, advantage ones first
    mixed = jnp.concatenate([idx_a, idx_o])[first], taken[first]
    return jax.tree.map(lambda m, p: jnp.where(share > 0, m, p), mixed, plain)


def rows_of(ds: ExpertDataset, rows: jax.Array, lanes: jax.Array) -> ExpertDataset:
    """`m` datasets of capacity `k`: row `j` of the `i`-th is row `rows[lanes[i], j]` of lane
    `lanes[i]` of `ds` (leading lane axis; `rows` (L, k), `lanes` (m,)), in one gather."""
    r = rows[lanes]
    take = lambda x: x[lanes[:, None], r]  # noqa: E731
    return ExpertDataset(
        obs=take(ds.obs),
        act=take(ds.act),
        valid=take(ds.valid),
        order=take(ds.order),
        is_demo=take(ds.is_demo),
        river=take(ds.river),
        by_advantage=take(ds.by_advantage),
        next_order=ds.next_order[lanes],
    )
