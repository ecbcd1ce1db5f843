"""River rules step by step against the independent NumPy reference (`RiverNP`), on the shipped
rivers, the Unity reference export and a Unity-like river with short segments at its seam."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.envs.reference import RiverNP
from synjax.envs.reference import river_np as ref_rules
from synjax.envs.river import env as river_env
from synjax.envs.river import follower_action, geometry
from synjax.envs.river.follower import follower_episodes

# Behaviours, drawn per episode so that every ending happens.
FOLLOW, FOLLOW_NOISY, IDLE, BOB, SPIN, TO_DECK, RANDOM = range(7)
N_MODES = 7
NOISE = 0.15
ENDINGS = {
    river_env.EVENT_BRIDGE,
    river_env.EVENT_IDLE,
    river_env.EVENT_OUT,
    river_env.EVENT_HEADING,
    river_env.EVENT_NO_PROGRESS,
    river_env.EVENT_LAP,
}
# A bridge at a bend of the held-out river (the short-seam river keeps its control points).
BEND_BRIDGE = [{"at": [74.0, 22.0]}]
KEY = jax.random.PRNGKey(5)


def _env(which, request):
    if which in ("default", "heldout"):
        return synjax.make("River-v0", river=which, obs_mode="state")
    if which == "reference":
        path = request.getfixturevalue("reference_path")
        return synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    path = request.getfixturevalue("short_seam_path")
    return synjax.make("River-file-v0", river_path=str(path), obs_mode="state", bridges=BEND_BRIDGE)


def _record(env, params, key, n_slots, n_steps):
    """(state before, action, state after, reward, terminated, event) of every step, (slots, T)."""
    deck_mid = None
    if env.river.bridges:
        b = env.river.bridges[0]
        deck_mid = (b.deck_bottom + b.deck_top) / 2

    def act(s, mode, t, k):
        k_noise, k_rand = jax.random.split(k)
        follow = follower_action(env, s)
        rand = jax.random.randint(k_rand, (4,), 0, 3)
        noisy = jnp.where(jax.random.uniform(k_noise) < NOISE, rand, follow)
        idle = jnp.full((4,), 1, jnp.int32)
        bob = jnp.where(t % 2 == 0, jnp.array([0, 1, 1, 1]), jnp.array([2, 1, 1, 1]))
        spin = jnp.array([1, 2, 1, 1])  # turns on the spot until the heading test fails
        deck = follow
        if deck_mid is not None:  # the follower's course at the deck's height
            alt_a = jnp.where(s.alt < deck_mid - 0.5, 0, jnp.where(s.alt > deck_mid + 0.5, 2, 1))
            deck = follow.at[0].set(alt_a)
        return jnp.stack([follow, noisy, idle, bob, spin, deck, rand])[mode].astype(jnp.int32)

    def body(carry, k):
        s, mode, t = carry
        k_act, k_step, k_reset, k_mode = jax.random.split(k, 4)
        a = act(s, mode, t, k_act)
        _, s2, r, term, info = env.step_env(k_step, s, a, params)
        fresh = env.reset_state(k_reset, params)
        nxt = jax.tree.map(lambda f, c: jnp.where(term, f, c), fresh, s2)
        new_mode = jax.random.randint(k_mode, (), 0, N_MODES)
        carry = (nxt, jnp.where(term, new_mode, mode), jnp.where(term, 0, t + 1))
        return carry, (s, a, s2, r, term, info["event"])

    def slot(k):
        k0, k_mode, k_run = jax.random.split(k, 3)
        s = env.reset_state(k0, params)
        init = (s, jax.random.randint(k_mode, (), 0, N_MODES), jnp.int32(0))
        return jax.lax.scan(body, init, jax.random.split(k_run, n_steps))[1]

    out = jax.jit(jax.vmap(slot))(jax.random.split(key, n_slots))
    return jax.tree.map(np.asarray, out)


# The held-out river is slow (CI time): the default and the short-seam rivers run the same rules.
@pytest.mark.parametrize(
    "which", ["default", pytest.param("heldout", marks=pytest.mark.slow), "reference", "short_seam"]
)
def test_steps_match_the_numpy_reference(which, request):
    env, params = _env(which, request)
    n = env.n_segments
    s, a, s2, r, term, event = _record(env, params, jax.random.PRNGKey(11), 6, 1200)
    ref = RiverNP(env.river, boxes=geometry.bridge_boxes(env.river))
    # Every step from the JAX run's own state before it: the reference's results are gathered
    # and compared at once, the first step that differs named.
    shape = a.shape[:2]
    want = dict(
        event=np.zeros(shape, int),
        term=np.zeros(shape, bool),
        r=np.zeros(shape),
        pose=np.zeros((*shape, 3)),
        visited=np.zeros(s2.visited.shape, bool),
        progressed=np.zeros(shape, bool),
        last_pair=np.zeros((*shape, 2), int),
        idle=np.zeros(shape, int),
    )
    seam_crossings = 0
    for e in range(shape[0]):
        for t in range(shape[1]):
            ref.set_state(
                s.pos[e, t, 0],
                s.pos[e, t, 1],
                s.alt[e, t],
                s.yaw[e, t],
                visited=s.visited[e, t],
                progressed=s.progressed[e, t],
                last_pair=tuple(s.last_pair[e, t]),
                idle=s.idle[e, t],
            )
            rr, rterm, revent, info = ref.step(a[e, t])
            st = ref.state
            want["event"][e, t], want["term"][e, t], want["r"][e, t] = revent, rterm, rr
            want["pose"][e, t] = st.x, st.z, st.alt
            want["visited"][e, t], want["progressed"][e, t] = st.visited, st.progressed
            want["last_pair"][e, t], want["idle"][e, t] = st.last_pair, st.idle
            marked = info["marked"]
            seam_crossings += bool(marked) and marked[0] == 0 and marked[-1] == n - 1
    got = dict(
        event=event,
        term=term,
        r=r,
        pose=np.concatenate([s2.pos, s2.alt[..., None]], -1),
        visited=s2.visited,
        progressed=s2.progressed,
        last_pair=s2.last_pair,
        idle=s2.idle,
    )
    tol = {"r": 1e-6, "pose": 1e-4}  # absolute; the rest exactly
    for k, w in want.items():
        g = np.asarray(got[k])
        assert g.shape == w.shape, f"{which}: {k} has shape {g.shape}, the reference {w.shape}"
        ok = np.isclose(g, w, rtol=0, atol=tol[k]) if k in tol else g == w
        ok = ok.reshape(*shape, -1).all(-1)
        if not ok.all():
            e, t = np.argwhere(~ok)[0]
            pytest.fail(
                f"{which}: {k} differs at slot {e}, step {t}, action {a[e, t]}: "
                f"JAX {g[e, t]}, reference {w[e, t]}"
            )
    seen = set(want["event"].ravel().tolist())
    assert seam_crossings > 0, "no step crossed the seam"
    assert seen >= ENDINGS, f"endings never seen: {ENDINGS - seen}"


def test_the_seam_pairs_are_not_adjacent():
    env, _ = synjax.make("River-v0", obs_mode="state")
    n = env.n_segments
    adj = lambda a, b: bool(env.adjacent(jnp.int32(a), jnp.int32(b)))  # noqa: E731
    assert adj(5, 6) and adj(6, 5) and adj(n - 1, n) and adj(0, 1)
    assert not adj(0, n) and not adj(n, 0) and not adj(n - 1, 0) and not adj(1, n)
    assert not adj(3, 3) and not adj(79, 81)


def test_seam_span_is_the_reference_constant():
    env, _ = synjax.make("River-v0", obs_mode="state")
    n = env.n_segments
    assert n > 101 and river_env.SEAM_SPAN == ref_rules.SEAM_SPAN == 100

    def marked(last, pair):
        m = env.progress_mask(
            jnp.asarray(True), jnp.array(last), jnp.int32(pair[0]), jnp.int32(pair[1])
        )
        return np.flatnonzero(np.asarray(m)).tolist()

    # A span of exactly 100 is not a seam crossing; 101 is (0 ..= lo and hi - 1 ..= N - 1).
    assert marked((0, 1), (100, 99)) == list(range(0, 100))
    assert marked((0, 1), (101, 100)) == [0] + list(range(100, n))
    # The crossing from the last pair before the seam to the first one after it.
    assert marked((n - 2, n - 1), (0, 1)) == [0, n - 2, n - 1]
    assert marked((1, 2), (n, n - 1)) == [0, 1, n - 1]


@pytest.mark.parametrize("which", ["short_seam", "reference"])
def test_follower_laps_a_river_with_short_seam_segments(which, request):
    env, params = _env(which, request)

    seg = np.diff(env.river.arclength)
    assert which == "reference" or min(seg[:2].min(), seg[-2:].min()) < 0.35
    ret, _, event, visited = follower_episodes(env, params, jax.random.split(KEY, 16), 1500)
    assert (np.asarray(visited) == env.n_segments).all(), np.asarray(visited)
    assert (np.asarray(event) == river_env.EVENT_LAP).all()
    np.testing.assert_allclose(np.asarray(ret), 10.0, atol=1e-4)
