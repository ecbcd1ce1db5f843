"""The expert dataset against a plain-Python reference of its documented semantics.

Reference semantics (`synjax.data.buffer` docstring): dedup over the whole dataset keeps the
earliest inserted row of each (observation, action) group; new rows fill free rows first, then
replace the oldest appended rows; demonstrations are never evicted; when one append brings more
rows than that leaves room for, only its latest rows are kept; insertion orders are a global
counter. Rows are compared as multisets of (obs, act, order, is_demo): which physical slot a
row lands in is not part of the contract.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from synjax.data import buffer

append_jit = jax.jit(buffer.append, static_argnames="dedup")
rows_of_jit = jax.jit(buffer.rows_of)
# Trees stacked on a new leading (lane) axis: one compile, not one per leaf.
stack_jit = jax.jit(lambda *trees: jax.tree.map(lambda *x: jnp.stack(x), *trees))


class RefDataset:
    """Plain-Python model of `ExpertDataset` (a list of rows; no slots)."""

    def __init__(self, obs, act, capacity):
        self.capacity = capacity
        self.rows = [
            (_key(o), _akey(a), i, True) for i, (o, a) in enumerate(zip(obs, act, strict=True))
        ]
        self.next_order = len(self.rows)

    def append(self, obs, act, keep, dedup):
        cands = [(_key(o), _akey(a)) for o, a, k in zip(obs, act, keep, strict=True) if k]
        if dedup:
            seen, rows = set(), []
            for r in sorted(self.rows, key=lambda r: r[2]):  # earliest first
                if (r[0], r[1]) not in seen:
                    seen.add((r[0], r[1]))
                    rows.append(r)
            self.rows = rows
            fresh = []
            for c in cands:
                if c not in seen:
                    seen.add(c)
                    fresh.append(c)
            cands = fresh
        n_demo = sum(r[3] for r in self.rows)
        room = self.capacity - n_demo
        cands = cands[len(cands) - room :] if len(cands) > room else cands  # keep the latest
        free = self.capacity - len(self.rows)
        evict = max(0, len(cands) - free)
        appended = sorted((r for r in self.rows if not r[3]), key=lambda r: r[2])
        gone = {r[2] for r in appended[:evict]}
        assert len(gone) == evict
        self.rows = [r for r in self.rows if r[2] not in gone]
        for c in cands:
            self.rows.append((c[0], c[1], self.next_order, False))
            self.next_order += 1
        return len(cands)

    def latest_orders(self, k):
        return sorted(r[2] for r in self.rows)[::-1][:k]


def _key(o):
    return tuple(np.asarray(o, np.float32).ravel().tolist())


def _akey(a):
    return tuple(np.atleast_1d(np.asarray(a)).tolist())


def rows_of(ds: buffer.ExpertDataset):
    valid = np.asarray(ds.valid)
    obs, act = np.asarray(ds.obs), np.asarray(ds.act)
    order, demo = np.asarray(ds.order), np.asarray(ds.is_demo)
    return sorted(
        (_key(obs[i]), _akey(act[i]), int(order[i]), bool(demo[i])) for i in np.flatnonzero(valid)
    )


def assert_same(ds: buffer.ExpertDataset, ref: RefDataset):
    assert rows_of(ds) == sorted(ref.rows)
    assert int(ds.next_order) == ref.next_order
    assert int(ds.size()) == len(ref.rows)
    for k in (1, 3, ds.capacity):
        idx, ok = buffer.latest_rows(ds, k)
        idx, ok = np.asarray(idx), np.asarray(ok)
        assert idx.shape == (min(k, ds.capacity),)
        got = sorted(int(np.asarray(ds.order)[i]) for i in idx[ok])[::-1]
        assert got == ref.latest_orders(k)
        assert np.asarray(ds.valid)[idx[ok]].all()


def demo_dataset(obs, act, capacity):
    return buffer.from_demonstrations(np.asarray(obs), np.asarray(act), capacity), RefDataset(
        obs, act, capacity
    )


def do_append(ds, ref, obs, act, keep, dedup):
    obs, act, keep = np.asarray(obs, np.float32), np.asarray(act, np.int32), np.asarray(keep)
    ds, added = append_jit(ds, jnp.asarray(obs), jnp.asarray(act), jnp.asarray(keep), dedup=dedup)
    assert int(added) == ref.append(obs, act, keep, dedup)
    assert_same(ds, ref)
    return ds


# --------------------------------------------------------------------------------------- units
def test_from_demonstrations_layout():
    obs = np.arange(6, dtype=np.float32).reshape(3, 2)
    ds = buffer.from_demonstrations(obs, np.array([0, 1, 2]), 5)
    np.testing.assert_array_equal(np.asarray(ds.valid), [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(np.asarray(ds.order), [0, 1, 2, -1, -1])
    np.testing.assert_array_equal(np.asarray(ds.is_demo), [1, 1, 1, 0, 0])
    assert ds.capacity == 5 and int(ds.next_order) == 3 and ds.obs.dtype == jnp.float32
    with pytest.raises(ValueError, match="dataset_capacity"):
        buffer.from_demonstrations(obs, np.array([0, 1, 2]), 3)


def test_append_respects_keep_mask_and_orders():
    ds, ref = demo_dataset([[0.0, 0.0]], [0], 6)
    obs = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]
    ds = do_append(ds, ref, obs, [1, 2, 3, 4], [True, False, True, False], dedup=False)
    assert rows_of(ds) == [
        ((0.0, 0.0), (0,), 0, True),
        ((1.0, 0.0), (1,), 1, False),
        ((3.0, 0.0), (3,), 2, False),
    ]


def test_dedup_keeps_earliest_over_whole_dataset():
    # Demos contain a duplicate (rows 0 and 2): the later one goes.
    ds, ref = demo_dataset([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]], [1, 1, 1], 8)
    # New: a duplicate of a demo, a fresh row twice, and a row equal in obs but not in action.
    obs = [[0.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 0.0]]
    ds = do_append(ds, ref, obs, [1, 0, 0, 2], [True] * 4, dedup=True)
    got = rows_of(ds)
    assert ((1.0, 0.0), (1,), 0, True) in got and ((1.0, 0.0), (1,), 2, True) not in got
    assert [r for r in got if not r[3]] == sorted(
        [((1.0, 1.0), (0,), 3, False), ((1.0, 0.0), (2,), 4, False)]
    )
    # Without dedup, identical rows are all kept.
    ds2, ref2 = demo_dataset([[1.0, 0.0]], [1], 8)
    ds2 = do_append(ds2, ref2, [[1.0, 0.0]] * 3, [1, 1, 1], [True] * 3, dedup=False)
    assert int(ds2.size()) == 4


@pytest.mark.parametrize("dedup", [False, True])
def test_append_switched_off_leaves_every_field_as_it_was(dedup):
    """`on` False (per lane, as a program of several methods passes it): nothing is added and
    nothing removed, not even the demonstrations' own duplicate that dedup would drop; `on`
    True is the plain append. Both under vmap, lanes on and off side by side."""
    ds, _ = demo_dataset([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]], [1, 1, 1], 8)
    obs = jnp.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    act, keep = jnp.array([1, 0, 2]), jnp.array([True, True, False])
    lanes = stack_jit(ds, ds)
    # Jitted (one compile, not one per op); the two sides stay different programs.
    on_off = jax.jit(jax.vmap(lambda d, on: buffer.append(d, obs, act, keep, dedup, on=on)))
    got, added = jax.device_get(on_off(lanes, jnp.array([True, False])))
    plain, plain_added = append_jit(ds, obs, act, keep, dedup=dedup)
    for a, b, c in zip(
        jax.tree.leaves(got), jax.tree.leaves(plain), jax.tree.leaves(ds), strict=True
    ):
        np.testing.assert_array_equal(a[0], b)  # on: the plain append
        np.testing.assert_array_equal(a[1], c)  # off: the dataset as it was
    assert int(added[0]) == int(plain_added) > 0 and int(added[1]) == 0


def test_overflow_evicts_free_then_oldest_appended_never_demos():
    ds, ref = demo_dataset([[9.0], [8.0]], [0, 0], 6)
    ds = do_append(
        ds, ref, [[1.0], [2.0], [3.0]], [0, 0, 0], [True] * 3, dedup=False
    )  # orders 2..4
    ds = do_append(
        ds, ref, [[4.0], [5.0]], [0, 0], [True] * 2, dedup=False
    )  # free row, then evict 2
    assert sorted(r[2] for r in rows_of(ds)) == [0, 1, 3, 4, 5, 6]
    ds = do_append(ds, ref, [[6.0], [7.0], [7.5]], [0, 0, 0], [True] * 3, dedup=False)
    got = rows_of(ds)
    assert sorted(r[2] for r in got) == [0, 1, 6, 7, 8, 9]  # 3, 4, 5 evicted, oldest first
    assert sorted(r[0] for r in got if r[3]) == [(8.0,), (9.0,)]


def test_more_new_rows_than_room_keeps_the_latest():
    ds, ref = demo_dataset([[100.0], [101.0]], [0, 0], 6)  # room for 4
    obs = [[float(i)] for i in range(7)]
    keep = [True, True, False, True, True, True, True]
    ds = do_append(ds, ref, obs, [0] * 7, keep, dedup=False)
    got = rows_of(ds)
    assert sorted(r[0][0] for r in got if not r[3]) == [3.0, 4.0, 5.0, 6.0]
    assert sum(r[3] for r in got) == 2
    idx, ok = buffer.latest_rows(ds, 2)
    assert sorted(np.asarray(ds.obs)[np.asarray(idx)[np.asarray(ok)], 0].tolist()) == [5.0, 6.0]


def test_latest_rows_masks_when_few():
    ds = buffer.from_demonstrations(np.zeros((2, 1)), np.zeros(2), 10)
    idx, ok = buffer.latest_rows(ds, 5)
    assert idx.shape == (5,) and np.asarray(ok).sum() == 2
    assert sorted(np.asarray(idx)[np.asarray(ok)].tolist()) == [0, 1]
    idx, ok = buffer.latest_rows(ds, 50)  # clipped to the capacity
    assert idx.shape == (10,)


def test_rows_of_copies_the_picked_lanes_rows_out():
    """Lane `lanes[i]`'s rows `rows[lanes[i]]`, as a dataset of its own, for a stack of lane
    datasets (each lane's rows tell its lane apart)."""
    lanes = [
        buffer.from_demonstrations(np.arange(6.0)[:, None] + 100 * i, np.arange(6) % 3 + i, 8)
        for i in range(3)
    ]
    stacked = stack_jit(*lanes)
    rows = jnp.asarray([[0, 1], [5, 2], [3, 3]])
    out = jax.device_get(rows_of_jit(stacked, rows, lanes=jnp.asarray([2, 0])))
    np.testing.assert_array_equal(out.obs[..., 0], [[203.0, 203.0], [0.0, 1.0]])
    np.testing.assert_array_equal(out.act, [[2, 2], [0, 1]])
    np.testing.assert_array_equal(out.order, [[3, 3], [0, 1]])
    assert out.valid.all() and out.is_demo.all() and out.capacity == 2
    np.testing.assert_array_equal(out.next_order, [6, 6])


def test_multi_discrete_actions():
    ds, ref = demo_dataset([[0.0], [1.0]], [[0, 1], [1, 0]], 5)
    obs = [[0.0], [0.0], [1.0]]
    act = [[0, 1], [1, 1], [1, 1]]
    ds = do_append(ds, ref, obs, act, [True] * 3, dedup=True)
    assert int(ds.size()) == 4 and ds.act.shape == (5, 2)


def test_dedup_is_exact_on_many_binary_rows():
    # Many distinct {0,1}-valued rows (the CliffCircular case): re-appending all of them must add
    # nothing. A plain weighted sum of float bits keeps ~9 bits of such rows, so hash collisions
    # between distinct rows interleaved in the sort let duplicates through (fixed: words mixed).
    rng = np.random.default_rng(0)
    obs = np.unique(rng.integers(0, 2, (3000, 25)).astype(np.float32), axis=0)
    act = np.zeros(len(obs), np.int32)
    ds = buffer.from_demonstrations(obs, act, 2 * len(obs) + 1)
    shuffled = rng.permutation(len(obs))
    ds, added = append_jit(
        ds, jnp.asarray(obs[shuffled]), jnp.asarray(act), jnp.ones(len(obs), bool), dedup=True
    )
    assert int(added) == 0
    assert int(ds.size()) == len(obs)
    mask = jax.jit(lambda o, a, v, i: buffer.duplicate_mask(buffer._flat_rows(o, a), v, i))
    n = 2 * len(obs)
    dup = mask(  # one compile, not one per op
        np.concatenate([obs, obs]),
        np.zeros(n, np.int32),
        np.ones(n, bool),
        np.arange(n, dtype=np.int32),
    )
    np.testing.assert_array_equal(np.asarray(dup), np.arange(2 * len(obs)) >= len(obs))


# ------------------------------------------------------------------------------------ property
CAP, M, OBS_DIM = 8, 5, 2
row = st.tuples(
    st.lists(st.sampled_from([0.0, 1.0]), min_size=OBS_DIM, max_size=OBS_DIM), st.integers(0, 1)
)
batch = st.lists(st.tuples(row, st.booleans()), min_size=M, max_size=M)


@settings(
    max_examples=80,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    demos=st.lists(row, min_size=0, max_size=CAP - 1),
    appends=st.lists(batch, min_size=1, max_size=4),
    dedup=st.booleans(),
)
def test_append_matches_reference(demos, appends, dedup):
    d_obs = np.array([r[0] for r in demos], np.float32).reshape(len(demos), OBS_DIM)
    d_act = np.array([r[1] for r in demos], np.int32)
    ds, ref = demo_dataset(d_obs, d_act, CAP)
    assert_same(ds, ref)
    for b in appends:
        obs = [r[0][0] for r in b]
        act = [r[0][1] for r in b]
        keep = [r[1] for r in b]
        ds = do_append(ds, ref, obs, act, keep, dedup)
        # Demonstrations that survive dedup are never evicted.
        demo_rows = {(r[0], r[1]) for r in ref.rows if r[3]}
        assert demo_rows == {(r[0], r[1]) for r in rows_of(ds) if r[3]}


def test_image_rows_are_stored_in_the_observation_dtype():
    """uint8 camera rows take a quarter of float32's memory; demonstrations must be exact in it."""
    rng = np.random.default_rng(0)
    demo = rng.integers(0, 256, (3, 4, 4, 3)).astype(np.float32)  # images read from a file
    ds = buffer.from_demonstrations(demo, np.zeros(3, np.int32), 8, np.uint8)
    assert ds.obs.dtype == jnp.uint8 and ds.obs.shape == (8, 4, 4, 3)
    np.testing.assert_array_equal(np.asarray(ds.obs[:3]), demo.astype(np.uint8))
    new = jnp.asarray(rng.integers(0, 256, (2, 4, 4, 3)), jnp.uint8)
    ds, added = append_jit(ds, new, jnp.ones(2, jnp.int32), jnp.ones(2, bool), dedup=True)
    assert int(added) == 2 and ds.obs.dtype == jnp.uint8
    np.testing.assert_array_equal(np.asarray(ds.obs[3:5]), np.asarray(new))
    with pytest.raises(ValueError, match="not exact in the observation dtype uint8"):
        buffer.from_demonstrations(demo + 0.5, np.zeros(3, np.int32), 8, np.uint8)


def test_each_row_keeps_its_river_through_dedup_and_eviction():
    """A row's river travels with it (demonstrations, appends, evictions); dedup still
    compares (obs, act) alone, so a repeat flown on another river is dropped and the kept
    row keeps the river it came with."""
    river_of = lambda obs: np.asarray(obs)[:, 0].astype(np.int32) // 100  # noqa: E731
    demo = np.array([[101.0], [202.0], [3.0]], np.float32)  # rivers 1, 2, 0
    ds = buffer.from_demonstrations(demo, np.zeros(3), 7, river=river_of(demo))
    assert ds.river.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(ds.river), [1, 2, 0, 0, 0, 0, 0])
    assert int(buffer.from_demonstrations(demo, np.zeros(3), 7).river.sum()) == 0  # none: 0
    batches = [[305.0, 406.0, 107.0], [508.0, 209.0, 610.0], [711.0, 812.0, 913.0]]
    for i, values in enumerate(batches):
        obs = jnp.asarray(values, jnp.float32)[:, None]
        keep = jnp.asarray([True, i != 1, True])
        ds, _ = append_jit(ds, obs, jnp.zeros(3, jnp.int32), keep, True, river=river_of(obs))
        valid = np.asarray(ds.valid)
        np.testing.assert_array_equal(np.asarray(ds.river)[valid], river_of(ds.obs)[valid])
    assert int(ds.valid.sum()) == 7 and set(np.asarray(ds.obs)[:, 0]) >= {101.0, 913.0}
    # The same (obs, act) again, said to be of river 3: a duplicate, not a row of river 3.
    again = jnp.asarray([[812.0]], jnp.float32)
    river = jnp.asarray([3])
    out, added = append_jit(
        ds, again, jnp.zeros(1, jnp.int32), jnp.ones(1, bool), True, river=river
    )
    assert int(added) == 0
    np.testing.assert_array_equal(np.asarray(out.river), np.asarray(ds.river))
    assert int(out.river[np.argmax(np.asarray(out.obs)[:, 0] == 812.0)]) == 8
    with pytest.raises(ValueError, match=r"rivers of shape \(2,\): expected one per row, \(1,\)"):
        buffer.append(
            ds, again, jnp.zeros(1, jnp.int32), jnp.ones(1, bool), True, river=jnp.zeros(2)
        )


def test_env_state_river_looks_through_wrappers():
    from synjax.envs.history import HistoryState
    from synjax.envs.river.bank import BankState

    class Plain:
        pass

    assert buffer.env_state_river(Plain()) is None
    bank = BankState(
        time=0,
        pos=0,
        alt=0,
        yaw=0,
        visited=0,
        progressed=0,
        last_pair=0,
        idle=0,
        river=jnp.asarray([2, 0]),
    )
    np.testing.assert_array_equal(np.asarray(buffer.env_state_river(bank)), [2, 0])
    wrapped = HistoryState(inner=bank, past_obs=0, current_obs=0, past_actions=0)
    np.testing.assert_array_equal(np.asarray(buffer.env_state_river(wrapped)), [2, 0])


mixed_jit = jax.jit(buffer.latest_rows_mixed, static_argnums=1)


def _window(ds, idx_ok):
    """The first observation value of each valid row of a window, in window order."""
    idx, ok = (np.asarray(x) for x in idx_ok)
    return np.asarray(ds.obs)[idx[ok], 0].tolist()


def _sourced_dataset(batches, capacity=20):
    """Two demonstrations (100, 101), then `batches` of (values, by_advantage) appended in
    order (each padded to 6 rows not kept, so that one program appends them all): each value's
    row has that observation."""
    ds = buffer.from_demonstrations(np.array([[100.0], [101.0]], np.float32), np.zeros(2), capacity)
    for values, by_advantage in batches:
        obs = jnp.asarray(np.pad(values, (0, 6 - len(values))), jnp.float32)[:, None]
        keep = jnp.arange(6) < len(values)
        act = jnp.zeros(6, jnp.int32)
        ds, _ = append_jit(ds, obs, act, keep, False, by_advantage=jnp.bool_(by_advantage))
    return ds


def test_rows_record_whether_the_advantage_selection_chose_them():
    ds = _sourced_dataset([([10.0, 11.0], False), ([20.0, 21.0, 22.0], True), ([30.0], False)])
    valid = np.asarray(ds.valid)
    chosen = np.asarray(ds.obs)[valid & np.asarray(ds.by_advantage), 0]
    assert sorted(chosen.tolist()) == [20.0, 21.0, 22.0] and ds.by_advantage.dtype == jnp.bool_
    assert not np.asarray(ds.by_advantage)[~valid].any()  # demonstrations and free rows: False
    sub = rows_of_jit(stack_jit(ds, ds), jnp.asarray([[2, 4], [0, 5]]), jnp.asarray([1]))
    sub = jax.device_get(sub)
    np.testing.assert_array_equal(
        np.asarray(sub.by_advantage[0]), np.asarray(ds.by_advantage)[[0, 5]]
    )


def test_the_mixed_window_holds_the_newest_rows_of_each_source():
    """k = 6 of 2 demos, evaluation rows 10-14, advantage rows 20-25, evaluation rows 30-33:
    the newest round(share * k) advantage rows, then the newest other rows; fewer advantage
    rows than the share leaves room for others; share 0 is `latest_rows` exactly."""
    ds = _sourced_dataset(
        [
            ([10.0, 11.0, 12.0, 13.0, 14.0], False),
            ([20.0, 21.0, 22.0, 23.0, 24.0, 25.0], True),
            ([30.0, 31.0, 32.0, 33.0], False),
        ]
    )
    assert _window(ds, mixed_jit(ds, 6, 0.5)) == [25.0, 24.0, 23.0, 33.0, 32.0, 31.0]
    assert _window(ds, mixed_jit(ds, 6, 1 / 3)) == [25.0, 24.0, 33.0, 32.0, 31.0, 30.0]
    # Only 6 advantage rows for a share of 10: the rest of the window the newest others.
    got = _window(ds, mixed_jit(ds, 10, 1.0))
    assert got == [25.0, 24.0, 23.0, 22.0, 21.0, 20.0, 33.0, 32.0, 31.0, 30.0]
    plain = buffer.latest_rows(ds, 6)
    assert _window(ds, plain) == [33.0, 32.0, 31.0, 30.0, 25.0, 24.0]
    for got_zero in (buffer.latest_rows_mixed(ds, 6, 0.0), mixed_jit(ds, 6, 0.0)):
        for got, want in zip(got_zero, plain, strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # Too few other rows (2 demos) for the rest of the window: more advantage rows fill it.
    few = _sourced_dataset([([20.0, 21.0, 22.0, 23.0, 24.0, 25.0], True)])
    assert _window(few, mixed_jit(few, 6, 0.5)) == [25.0, 24.0, 23.0, 22.0, 101.0, 100.0]
    # A window larger than the rows: every valid row once, the rest masked.
    idx, ok = mixed_jit(few, 12, 0.5)
    assert idx.shape == (12,) and int(ok.sum()) == 8
