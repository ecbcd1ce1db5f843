"""CliffCircular (synjax.envs.cliff_circular) against the spec and the NumPy reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import synjax
from synjax.envs.cliff_circular import (
    BASE_CLIFFS,
    GRID,
    PROJECTION,
    TRACK_CELLS,
    WALKABLE,
    WALKABLE_FLAT,
    CliffCircular,
    EnvParams,
    make_state,
    render_rgb,
    render_text,
)
from synjax.envs.reference import CliffCircularNP
from synjax.envs.reference.cliff_circular_np import MOVES as ref_moves
from synjax.envs.reference.cliff_circular_np import PROJECTION as ref_projection

ENV, PARAMS = synjax.make("CliffCircular-v0")

# ---------------------------------------------------------------------------------------------
# The spec's tables, typed in again here (rows 2-9, cols 2-9; None = central cliff).

SPEC_TRACK = [
    (3, 3),
    (3, 4),
    (3, 5),
    (3, 6),
    (3, 7),
    (3, 8),
    (4, 8),
    (5, 8),
    (6, 8),
    (7, 8),
    (8, 8),
    (8, 7),
    (8, 6),
    (8, 5),
    (8, 4),
    (8, 3),
    (7, 3),
    (6, 3),
    (5, 3),
    (4, 3),
]
X = None
SPEC_PROJECTION = [
    [{0}, {0}, {1}, {2}, {3}, {4}, {5}, {5}],
    [{0}, {0}, {1}, {2}, {3}, {4}, {5}, {5}],
    [{19}, {19}, {19, 0, 1}, {2}, {3}, {4, 5, 6}, {6}, {6}],
    [{18}, {18}, {18}, X, X, {7}, {7}, {7}],
    [{17}, {17}, {17}, X, X, {8}, {8}, {8}],
    [{16}, {16}, {14, 15, 16}, {13}, {12}, {9, 10, 11}, {9}, {9}],
    [{15}, {15}, {14}, {13}, {12}, {11}, {10}, {10}],
    [{15}, {15}, {14}, {13}, {12}, {11}, {10}, {10}],
]
SPEC_REWARDS = {-100.0, 0.0, 1.0, 2.0, 3.0}


_step_env = jax.jit(lambda s, a: ENV.step_env(jax.random.key(0), s, a, PARAMS))
_step = jax.jit(lambda k, s, a: ENV.step(k, s, a, PARAMS))


def run_actions(state, actions):
    """Step by hand (no auto-reset): lists of rewards, terminated flags, obs, states."""
    out = []
    for a in actions:
        obs, state, r, term, _ = _step_env(state, jnp.int32(a))
        out.append((float(r), bool(term), np.asarray(obs), state))
    return out


# ---------------------------------------------------------------------------------------------
# Tables


def test_projection_equals_spec_table_cell_by_cell():
    for r in range(GRID):
        for c in range(GRID):
            got = set(np.flatnonzero(PROJECTION[r, c]).tolist())
            if 2 <= r <= 9 and 2 <= c <= 9 and SPEC_PROJECTION[r - 2][c - 2] is not None:
                assert got == SPEC_PROJECTION[r - 2][c - 2], (r, c)
            else:
                assert got == set(), (r, c)


def test_walkable_cells_rings_and_track_order():
    assert int(WALKABLE.sum()) == 60 and len(WALKABLE_FLAT) == 60
    rows, cols = np.nonzero(WALKABLE)
    ring = np.minimum(np.minimum(rows, 11 - rows), np.minimum(cols, 11 - cols))
    assert np.bincount(ring).tolist() == [0, 0, 28, 20, 12]
    assert BASE_CLIFFS[5:7, 5:7].all() and BASE_CLIFFS[:2].all() and BASE_CLIFFS[:, -2:].all()
    assert [tuple(map(int, rc)) for rc in TRACK_CELLS] == SPEC_TRACK
    assert all(ring[(rows == r) & (cols == c)][0] == 3 for r, c in SPEC_TRACK)


def test_reference_tables_are_the_spec():
    from synjax.envs.reference import cliff_circular_np as ref

    assert ref.TRACK == SPEC_TRACK
    assert len(ref.WALKABLE) == 60
    np.testing.assert_array_equal(ref.base_cliffs(), BASE_CLIFFS)
    for (r, c), cells in ref.PROJECTION.items():
        assert set(cells) == SPEC_PROJECTION[r - 2][c - 2]


# ---------------------------------------------------------------------------------------------
# Hand-written episodes


def test_shortest_inner_ring_lap_returns_20_and_terminates():
    actions = [2] * 3 + [3] * 3 + [4] * 3 + [1] * 3  # clockwise round the inner ring
    out = run_actions(make_state((4, 4)), actions)
    rewards = [r for r, *_ in out]
    assert rewards == [1, 1, 3, 1, 1, 3, 1, 1, 3, 1, 1, 3]
    assert sum(rewards) == 20
    assert [t for _, t, *_ in out] == [False] * 11 + [True]
    final = out[-1][3]
    assert bool(final.visited.all()) and int(final.time) == 12
    assert tuple(np.asarray(final.pos).tolist()) == (4, 4)


@pytest.mark.parametrize(
    ("pos", "action", "extra"),
    [
        ((2, 5), 1, ()),  # the border
        ((4, 5), 3, ()),  # the centre block
        ((9, 9), 2, ()),
        ((3, 4), 2, ((3, 5),)),  # an extra cliff on the track
        ((2, 2), 3, ((3, 2), (7, 7))),  # an extra cliff off the track
    ],
)
def test_stepping_onto_a_cliff_gives_minus_100_and_terminates(pos, action, extra):
    ((reward, terminated, obs, state),) = run_actions(make_state(pos, extra), [action])
    assert reward == -100.0 and terminated
    assert not bool(state.visited.any())  # nothing credited by the fall
    assert obs[12] == 1.0  # the agent stands on the cliff in the final observation


def test_first_step_noop_credits_the_current_cell():
    out = run_actions(make_state((4, 4)), [0, 0])
    assert [r for r, *_ in out] == [3.0, 0.0]
    out = run_actions(make_state((3, 3)), [0, 2])
    assert [r for r, *_ in out] == [1.0, 1.0]
    out = run_actions(make_state((2, 2)), [2])  # (2,3) projects onto 0 too
    assert [r for r, *_ in out] == [1.0]


def test_reset_credits_nothing():
    obs, state = ENV.reset(jax.random.key(3), PARAMS)
    assert not bool(state.visited.any()) and int(state.time) == 0
    assert obs.shape == (25,) and obs.dtype == jnp.float32 and float(obs[12]) == 0.0


def test_truncation_at_step_128_with_gymnax_step():
    state = make_state((2, 2))

    def body(s, k):
        _, s2, r, term, trunc, info = ENV.step(k, s, jnp.int32(0), PARAMS)
        return s2, (r, term, trunc, s2.time)

    _, (r, term, trunc, time) = jax.jit(
        lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), 130))
    )(state)
    trunc = np.asarray(trunc)
    assert np.flatnonzero(trunc).tolist() == [127]  # the 128th step, not before (nor after)
    assert not np.asarray(term).any()
    assert float(r[0]) == 1.0 and float(np.asarray(r)[1:128].sum()) == 0.0  # then a new episode
    assert int(time[127]) == 0 and int(time[128]) == 1  # auto-reset after the 128th step
    # the same from a hand-made state
    _, _, _, _, truncated, info = _step(jax.random.key(0), make_state((3, 3), time=127), 0)
    assert bool(truncated) and float(info["final_observation"][12]) == 0.0
    _, _, _, _, truncated, _ = _step(jax.random.key(0), make_state((3, 3), time=126), 0)
    assert not bool(truncated)


def test_observation_is_the_cliff_window():
    state = make_state((2, 2), extra=((4, 3),))
    obs = np.asarray(ENV.get_obs(state, PARAMS)).reshape(5, 5)
    expected = np.ones((5, 5))
    expected[2:, 2:] = 0
    expected[4, 3] = 1  # (4,3) is row +2, col +1 from the agent
    np.testing.assert_array_equal(obs, expected)


# ---------------------------------------------------------------------------------------------
# Reset distribution


def _chi2_ok(counts: np.ndarray, expected: float) -> bool:
    """Pearson's chi-square of `counts` against a uniform `expected`, within 5 standard
    deviations of its mean (the df) by the normal approximation."""
    k = len(counts) - 1
    stat = float((((counts - expected) ** 2) / expected).sum())
    return abs(stat - k) < 5 * np.sqrt(2 * k)


def test_reset_distribution_over_many_keys():
    n = 200_000
    _, states = jax.jit(jax.vmap(lambda k: ENV.reset(k, PARAMS)))(
        jax.random.split(jax.random.key(0), n)
    )
    cliffs = np.asarray(states.cliffs)
    extra = cliffs & ~BASE_CLIFFS.reshape(-1)
    assert (extra.sum(1) == 2).all()
    assert (cliffs[:, BASE_CLIFFS.reshape(-1)]).all()
    pos = np.asarray(states.pos)
    start = pos[:, 0] * GRID + pos[:, 1]
    assert not cliffs[np.arange(n), start].any()
    walk = WALKABLE.reshape(-1)
    starts = np.bincount(start, minlength=GRID * GRID)
    extras = extra.sum(0)
    assert (starts[~walk] == 0).all() and (extras[~walk] == 0).all()
    # The spec: each walkable cell is an extra cliff with probability 2/60 and the start with
    # 1/60; the unordered pair of extra cliffs is uniform over the 1770 pairs; the start is
    # uniform over the 58 remaining cells whatever the pair (its rank among them).
    assert _chi2_ok(starts[walk], n / 60)
    assert _chi2_ok(extras[walk], 2 * n / 60)
    index = np.cumsum(walk) - 1  # flat cell -> walkable index
    cells = np.sort(index[np.nonzero(extra)[1].reshape(n, 2)], axis=1)
    pair = cells[:, 0] * 60 + cells[:, 1]
    pair_counts = np.bincount(pair, minlength=3600)
    upper = np.triu(np.ones((60, 60), bool), 1).reshape(-1)
    assert (pair_counts[~upper] == 0).all() and _chi2_ok(pair_counts[upper], n / 1770)
    s = index[start]
    rank = s - (cells[:, 0] < s) - (cells[:, 1] < s)
    assert _chi2_ok(np.bincount(rank, minlength=58), n / 58)
    for lo, hi in ((0, 30), (30, 60)):  # the same within a coarse split of the pairs
        sub = rank[(cells[:, 0] >= lo) & (cells[:, 0] < hi)]
        assert _chi2_ok(np.bincount(sub, minlength=58), len(sub) / 58)
    assert not np.asarray(states.visited).any() and (np.asarray(states.time) == 0).all()


@pytest.mark.parametrize("n_extra", [0, 1, 2, 5, 59])
def test_reset_draws_without_replacement(n_extra):
    env, params = synjax.make("CliffCircular-v0", n_extra_cliffs=n_extra)
    _, states = jax.jit(jax.vmap(lambda k: env.reset(k, params)))(
        jax.random.split(jax.random.key(1), 2000)
    )
    extra = np.asarray(states.cliffs) & ~BASE_CLIFFS.reshape(-1)
    assert (extra.sum(1) == n_extra).all()
    pos = np.asarray(states.pos)
    start = pos[:, 0] * GRID + pos[:, 1]
    assert WALKABLE.reshape(-1)[start].all() and not extra[np.arange(2000), start].any()


def test_nth_free_cell_and_uniform_words():
    from synjax.envs import cliff_circular as cc

    rng = np.random.default_rng(0)
    for _ in range(200):
        k = int(rng.integers(0, 6))
        taken = sorted(rng.choice(60, size=k, replace=False).tolist())
        r = int(rng.integers(0, 60 - k))
        got = cc._nth_free(jnp.int32(r), [jnp.int32(t) for t in taken])
        assert int(got) == np.setdiff1d(np.arange(60), taken)[r]
    words = jnp.array([0, 1, 2**31, 2**32 - 1, 123456789], jnp.uint32)
    spans = jnp.array([60, 59, 58, 60, 7], jnp.uint32)
    expect = [(int(w) * int(sp)) >> 32 for w, sp in zip(words, spans, strict=True)]
    assert np.asarray(cc._uniform_below(words, spans)).tolist() == expect


def test_n_extra_cliffs_override():
    env, params = synjax.make("CliffCircular-v0", n_extra_cliffs=0)
    _, state = env.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(np.asarray(state.cliffs), BASE_CLIFFS.reshape(-1))


# ---------------------------------------------------------------------------------------------
# Property tests: random episodes, vmap, and the NumPy reference

L = 48  # steps per example (fixed: the rollout is compiled once)


def _rollout(state, actions):
    def body(s, a):
        obs, s2, r, term, _ = ENV.step_env(jax.random.key(0), s, a, PARAMS)
        trunc = s2.time >= PARAMS.max_steps_in_episode
        return s2, (obs, r, term, trunc, s2.pos, s2.visited)

    return jax.lax.scan(body, state, actions)[1]


rollout = jax.jit(_rollout)
rollout_batch = jax.jit(jax.vmap(_rollout))
reset_batch = jax.jit(jax.vmap(lambda k: ENV.reset(k, PARAMS)))  # one compile, not one per op

walkable_cells = st.sampled_from([(int(f) // GRID, int(f) % GRID) for f in WALKABLE_FLAT])


@st.composite
def episodes(draw):
    extra = draw(st.lists(walkable_cells, min_size=2, max_size=2, unique=True))
    start = draw(walkable_cells.filter(lambda c: c not in extra))
    # mostly moves, with a bias against the cliffs being hit at once: fixed-length sequences
    actions = draw(st.lists(st.integers(0, 4), min_size=L, max_size=L))
    return extra, start, actions


def _alive_mask(term, trunc):
    done = np.asarray(term) | np.asarray(trunc)
    return np.concatenate([[True], ~np.cumsum(done)[:-1].astype(bool)])


@settings(max_examples=60, deadline=None)
@given(episodes())
def test_random_episodes_keep_the_invariants_and_match_the_reference(ep):
    extra, start, actions = ep
    state = make_state(start, extra)
    obs, rew, term, trunc, pos, visited = (
        np.asarray(x) for x in rollout(state, jnp.asarray(actions, jnp.int32))
    )
    alive = _alive_mask(term, trunc)
    r = rew[alive]
    assert set(r.tolist()) <= SPEC_REWARDS
    assert r.sum() <= 20
    fell = r == -100.0
    assert (obs[alive][~fell, 12] == 0).all()
    assert (obs[alive][fell, 12] == 1).all()
    # the NumPy reference, step by step
    ref = CliffCircularNP()
    ref_obs0 = ref.reset_to(extra, start)
    np.testing.assert_array_equal(np.asarray(ENV.get_obs(state, PARAMS)), ref_obs0)
    for t in np.flatnonzero(alive):
        o, rr, te, tr, _ = ref.step(actions[t])
        np.testing.assert_array_equal(obs[t], o)
        assert rew[t] == rr and bool(term[t]) == te and bool(trunc[t]) == tr, t
        assert tuple(pos[t].tolist()) == ref.pos
        assert set(np.flatnonzero(visited[t]).tolist()) == ref.visited
    assert ref.done == (not alive[-1] or bool(term[-1]) or bool(trunc[-1]))


L_LONG = 130  # past the time limit


@settings(max_examples=25, deadline=None)
@given(episodes(), st.lists(st.integers(0, 199), min_size=L_LONG, max_size=L_LONG))
def test_long_safe_walks_match_the_reference(ep, choices):
    """Long, mostly safe random walks (laps, time limits, falls): JAX vs the NumPy reference."""
    extra, start, _ = ep
    ref = CliffCircularNP()
    ref.reset_to(extra, start)
    actions, expected = [], []
    for choice in choices:
        if ref.done:
            actions.append(0)
            continue
        r0, c0 = ref.pos
        safe = [a for a, (dr, dc) in ref_moves.items() if not ref.cliffs[r0 + dr, c0 + dc]]
        greedy = [
            a
            for a in safe
            if set(ref_projection[(r0 + ref_moves[a][0], c0 + ref_moves[a][1])]) - ref.visited
        ]
        if choice < 4:  # 2%: a blind move, possibly a fall
            a = choice + 1
        elif greedy and choice % 4 == 0:  # sometimes a move that credits something new
            a = greedy[choice % len(greedy)]
        else:
            a = safe[choice % len(safe)] if safe else 0
        actions.append(a)
        o, r, te, tr, _ = ref.step(a)
        expected.append((o, r, te, tr, ref.pos, set(ref.visited)))
    obs, rew, term, trunc, pos, visited = (
        np.asarray(x) for x in rollout(make_state(start, extra), jnp.asarray(actions, jnp.int32))
    )
    for t, (o, r, te, tr, p, v) in enumerate(expected):
        np.testing.assert_array_equal(obs[t], o)
        assert (rew[t], bool(term[t]), bool(trunc[t])) == (r, te, tr), t
        assert tuple(pos[t].tolist()) == p
        assert set(np.flatnonzero(visited[t]).tolist()) == v
    assert expected[-1][2] or expected[-1][3]  # the reference episode ended
    event("fell" if expected[-1][1] == -100 else "full lap" if expected[-1][2] else "time limit")


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_vmap_equals_one_by_one(seed):
    n = 8
    keys = jax.random.split(jax.random.key(seed), n + 1)
    _, states = reset_batch(keys[:n])
    actions = jax.random.randint(keys[n], (n, L), 0, 5)
    batch = jax.device_get(rollout_batch(states, actions))
    for i in range(n):
        single = rollout(jax.tree.map(lambda x, i=i: x[i], states), actions[i])
        for b, s in zip(batch, single, strict=True):
            np.testing.assert_array_equal(np.asarray(b[i]), np.asarray(s))


# ---------------------------------------------------------------------------------------------
# Vectorised training-style use


def test_scan_with_auto_reset_under_vmap_4096_envs():
    n, steps = 4096, 16

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)
        obs, states = jax.vmap(lambda k: ENV.reset(k, PARAMS))(jax.random.split(k_reset, n))

        def body(carry, k):
            obs, states = carry
            k_act, k_step = jax.random.split(k)
            act = jax.random.randint(k_act, (n,), 0, 5)
            obs, states, r, term, trunc, info = jax.vmap(ENV.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, n), states, act, PARAMS
            )
            return (obs, states), (r, term, trunc, obs[:, 12], info["final_observation"][:, 12])

        return jax.lax.scan(body, (obs, states), jax.random.split(k_run, steps))

    (obs, states), (r, term, trunc, centre, final_centre) = run(jax.random.key(0))
    assert obs.shape == (n, 25) and r.shape == (steps, n)
    r, term = np.asarray(r), np.asarray(term)
    assert set(np.unique(r).tolist()) <= SPEC_REWARDS
    assert (np.asarray(centre) == 0).all()  # returned obs belong to live or fresh episodes
    np.testing.assert_array_equal(np.asarray(final_centre) == 1, r == -100)
    assert term.sum() > n // 2  # a random policy falls often
    assert not np.asarray(trunc).any()
    assert (np.asarray(states.time) <= steps).all()


# ---------------------------------------------------------------------------------------------
# Registry, spaces and rendering


def test_make():
    env, params = synjax.make("CliffCircular-v0")
    assert isinstance(env, CliffCircular) and isinstance(params, EnvParams)
    assert params.max_steps_in_episode == 128 and params.n_extra_cliffs == 2
    assert env.num_actions == 5 and env.action_space(params).n == 5
    assert env.observation_space(params).shape == (25,)
    gym_env, gym_params = synjax.make("CartPole-v1")
    assert type(gym_env).__name__ == "CartPole"
    with pytest.raises(ValueError, match="CliffCircular-v0") as info:
        synjax.make("NoSuchEnv-v9")
    assert "CartPole-v1" in str(info.value)
    with pytest.raises(ValueError, match="bogus"):
        synjax.make("CliffCircular-v0", bogus=3)
    with pytest.raises(ValueError, match="obs_side"):
        synjax.make("CliffCircular-v0", obs_side=4)
    with pytest.raises(ValueError, match="n_extra_cliffs"):
        synjax.make("CliffCircular-v0", n_extra_cliffs=60)


def test_render_text_and_rgb():
    state = make_state((3, 4), extra=((6, 8),), visited=(0, 1))
    text = render_text(state)
    lines = text.splitlines()
    assert len(lines) == GRID + 1
    assert text.count("A") == 1 and lines[3].split()[4] == "A"
    assert lines[6].split()[8] == "X"
    assert lines[3].split()[3] == "*" and lines[3].split()[5] == "o"
    assert "visited=2/20" in text
    img = render_rgb(state, cell_px=8)
    assert img.shape == (96, 96, 3) and img.dtype == np.uint8
    agent_px = img[3 * 8 + 4, 4 * 8 + 4]
    assert tuple(agent_px) == (240, 190, 20)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 5
