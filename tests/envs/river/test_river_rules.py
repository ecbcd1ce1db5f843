"""River rules: hand-made poses for each failure, the bookkeeping, a scripted lap, resets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.envs.river import env as river_env
from synjax.envs.river import geometry
from synjax.envs.river.follower import follower_episodes

ENV, PARAMS = synjax.make("River-v0", obs_mode="state")
N = ENV.n_segments
KEY = jax.random.PRNGKey(0)
STEP = jax.jit(lambda s, a: ENV.step_env(KEY, s, jnp.asarray(a, jnp.int32), PARAMS))
IDLE = (1, 1, 1, 1)
UP, DOWN = (0, 1, 1, 1), (2, 1, 1, 1)
LEFT_TURN, RIGHT_TURN = (1, 0, 1, 1), (1, 2, 1, 1)
FORWARD, BACK = (1, 1, 0, 1), (1, 1, 2, 1)
SIDE_LEFT, SIDE_RIGHT = (1, 1, 1, 0), (1, 1, 1, 2)


def pose(i, along=0.0, across=0.0, alt=4.0, yaw_off=0.0, env=ENV, **kw):
    """A state at centreline point i (+ metres along the tangent / across the normal)."""
    r = env.river
    t = r.tangents[i, [0, 2]] / np.linalg.norm(r.tangents[i, [0, 2]])
    p = r.points[i, [0, 2]] + along * t + across * r.normals[i, [0, 2]]
    yaw = np.degrees(np.arctan2(t[0], t[1])) + yaw_off
    return env.make_state(p[0], p[1], alt, yaw, **kw)


def run(state, actions):
    out = []
    for a in actions:
        _, state, r, term, info = STEP(state, a)
        out.append((float(r), bool(term), int(info["event"]), state))
    return out


def test_spaces():
    assert str(ENV.action_space(PARAMS)) == "MultiDiscrete([3, 3, 3, 3])"
    obs, s = ENV.reset(KEY, PARAMS)
    assert obs.shape == (river_env.STATE_DIM,) and obs.dtype == jnp.float32
    assert ENV.observation_space(PARAMS).contains(obs)
    rgb_env, rgb_params = synjax.make("River-v0")
    assert rgb_env.observation_space(rgb_params).shape == (64, 64, 3)
    assert rgb_env.observation_space(rgb_params).dtype == jnp.uint8


def test_action_magnitudes_and_order():
    s = pose(40, alt=5.0)
    xz, alt, yaw = ENV.move(s, jnp.array([0, 2, 0, 2]))  # up, right turn, forward, right step
    assert float(alt) == 6.0
    np.testing.assert_allclose(float(yaw), (float(s.yaw) + 10) % 360, atol=1e-4)
    rad = np.radians(float(yaw))
    fwd, right = np.array([np.sin(rad), np.cos(rad)]), np.array([np.cos(rad), -np.sin(rad)])
    np.testing.assert_allclose(np.asarray(xz), np.asarray(s.pos) + fwd + 0.5 * right, atol=1e-4)
    xz, alt, yaw = ENV.move(s, jnp.array([2, 0, 2, 0]))  # down, left turn, back, left step
    assert float(alt) == 4.0
    rad = np.radians(float(yaw))
    fwd, right = np.array([np.sin(rad), np.cos(rad)]), np.array([np.cos(rad), -np.sin(rad)])
    np.testing.assert_allclose(np.asarray(xz), np.asarray(s.pos) - fwd - 0.5 * right, atol=1e-4)
    np.testing.assert_allclose(float(yaw), (float(s.yaw) - 10) % 360, atol=1e-4)


@pytest.mark.parametrize("alt, action", [(2.0, DOWN), (14.0, UP)])
def test_altitude_band_is_strict(alt, action):
    ((r, term, event, s),) = run(pose(30, alt=alt), [action])
    assert float(s.alt) in (1.0, 15.0)
    assert (r, term, event) == (-1.0, True, river_env.EVENT_OUT)
    ((r, term, event, _),) = run(pose(30, alt=alt), [UP if action == DOWN else DOWN])
    assert not term and r >= 0


def test_outside_the_bank():
    w = ENV.river.widths[30]
    ((r, term, event, _),) = run(pose(30, across=w / 2 - 0.3), [SIDE_RIGHT])
    assert (r, term, event) == (-1.0, True, river_env.EVENT_OUT)
    ((r, term, event, _),) = run(pose(30, across=-(w / 2 - 0.3)), [SIDE_LEFT])
    assert (r, term, event) == (-1.0, True, river_env.EVENT_OUT)
    ((r, term, _, _),) = run(pose(30, across=w / 2 - 0.6), [SIDE_RIGHT])
    assert not term and r > 0


@pytest.mark.parametrize(
    "off, turn, fails",
    [
        (70, RIGHT_TURN, True),
        (60, RIGHT_TURN, False),
        (-70, LEFT_TURN, True),
        (-60, LEFT_TURN, False),
        (170, RIGHT_TURN, False),
        (110, LEFT_TURN, True),
        (120, LEFT_TURN, False),
        (-110, RIGHT_TURN, True),
    ],
)
def test_heading(off, turn, fails):
    # After the turn: 80 degrees off the line fails, 70 passes (either way along the line).
    s = pose(60, along=0.3, yaw_off=off)
    i1, i2 = ENV.nearest_pair(s.pos)
    assert bool(ENV.adjacent(i1, i2))
    ((r, term, event, s2),) = run(s, [turn])
    if fails:
        assert (r, term, event) == (-1.0, True, river_env.EVENT_HEADING)
        assert bool(s2.progressed)  # progress is recorded before the test fails
    else:
        assert not term and r == pytest.approx(10 / N)


def test_bridge_hit_and_pass():
    b = ENV.river.bridges[0]
    deck_mid = (b.deck_bottom + b.deck_top) / 2
    start = pose(
        b.index, along=-3.0, alt=deck_mid, progressed=True, last_pair=(b.index - 2, b.index - 1)
    )
    out = run(start, [FORWARD, FORWARD])
    assert not out[0][1]
    assert out[1][:3] == (-1.0, True, river_env.EVENT_BRIDGE)
    # Under the deck bottom - 0.25 (the box's half size) and over its top + 0.25: no hit.
    for alt in (b.deck_bottom - 0.3, b.deck_top + 0.3):
        s = pose(
            b.index, along=-3.0, alt=alt, progressed=True, last_pair=(b.index - 2, b.index - 1)
        )
        assert not any(term for _, term, _, _ in run(s, [FORWARD] * 6))
    # The box is 0.5 m: just inside its reach from below hits.
    s = pose(b.index, alt=b.deck_bottom - 1.2)
    assert run(s, [UP])[0][2] == river_env.EVENT_BRIDGE  # box top 6.05 .. 6.55 > 6.5


def test_idle_limit():
    out = run(pose(20), [IDLE] * 51)
    assert all(r == 0.0 and not term for r, term, _, _ in out[:50])
    assert out[49][3].idle == 50 and np.allclose(out[49][3].pos, pose(20).pos)
    assert out[50][:3] == (-1.0, True, river_env.EVENT_IDLE)


def test_no_progress_limit():
    # Bobbing up and down on the spot: the first move is progress, then 51 moves without.
    out = run(pose(20, along=0.5), [UP] + [DOWN, UP] * 26)
    assert out[0][0] == pytest.approx(10 / N)
    assert all(r == 0.0 and not term for r, term, _, _ in out[1:51])
    assert out[51][:3] == (-1.0, True, river_env.EVENT_NO_PROGRESS)


def test_idle_and_no_progress_share_the_counter():
    out = run(pose(20, along=0.5), [UP] + [IDLE] * 25 + [DOWN, UP] * 13)
    assert out[0][0] > 0 and not any(term for _, term, _, _ in out[1:51])
    assert out[51][:3] == (-1.0, True, river_env.EVENT_NO_PROGRESS)


def test_first_progress_marks_min_of_pair():
    for i in (10, 50, 100):
        s = pose(i, along=0.9)  # nearest pair (i + 1, i) (segments are 2 m long)
        assert sorted(map(int, ENV.nearest_pair(s.pos))) == [i, i + 1]
        ((r, term, _, s2),) = run(s, [UP])
        assert np.flatnonzero(np.asarray(s2.visited)).tolist() == [i]
        assert r == pytest.approx(10 / N) and tuple(np.asarray(s2.last_pair)) in {
            (i, i + 1),
            (i + 1, i),
        }


def test_later_progress_spans_pairs():
    m = ENV.progress_mask(jnp.asarray(True), jnp.array([10, 11]), jnp.int32(14), jnp.int32(13))
    assert np.flatnonzero(np.asarray(m)).tolist() == [10, 11, 12, 13]
    m = ENV.progress_mask(jnp.asarray(True), jnp.array([14, 13]), jnp.int32(11), jnp.int32(12))
    assert np.flatnonzero(np.asarray(m)).tolist() == [11, 12, 13]
    # Across the seam: the two end runs 0 .. lo and hi - 1 .. N - 1.
    m = ENV.progress_mask(jnp.asarray(True), jnp.array([N - 2, N - 1]), jnp.int32(0), jnp.int32(1))
    assert np.flatnonzero(np.asarray(m)).tolist() == [0, N - 2, N - 1]
    m = ENV.progress_mask(jnp.asarray(True), jnp.array([1, 2]), jnp.int32(N), jnp.int32(N - 1))
    assert np.flatnonzero(np.asarray(m)).tolist() == [0, 1, N - 1]


def test_seam_crossing_by_flight():
    s = pose(N - 2, along=0.5, progressed=True, last_pair=(N - 2, N - 1))
    out = run(s, [FORWARD] * 6)
    assert not any(term for _, term, _, _ in out)
    visited = np.flatnonzero(np.asarray(out[-1][3].visited)).tolist()
    assert {0, 1, N - 2, N - 1} <= set(visited) and len(visited) <= 5
    assert sum(r for r, *_ in out) == pytest.approx(10 * len(visited) / N, abs=1e-5)
    # And backwards across it.
    # (The seam's own pairs are not adjacent: the crossing is credited on the first adjacent
    # pair past it.)
    s = pose(2, along=0.5, yaw_off=180, progressed=True, last_pair=(2, 3))
    out = run(s, [FORWARD] * 8)
    visited = np.flatnonzero(np.asarray(out[-1][3].visited)).tolist()
    assert not any(term for _, term, _, _ in out)
    assert {0, 1, 2, N - 1} <= set(visited) and len(visited) <= 5


def test_non_adjacent_pair_passes_without_progress():
    # A hand-made rectangular loop (2 m spacing, 6 m wide): inside a corner, the corner point is
    # farther than its two neighbours, so the nearest pair is not adjacent.
    ring = (
        [(x, 0) for x in range(0, 40, 2)]
        + [(40, z) for z in range(0, 20, 2)]
        + [(x, 20) for x in range(40, 0, -2)]
        + [(0, z) for z in range(20, 0, -2)]
    )
    env = river_env.RiverEnv(geometry.river_from_polyline(ring, 6.0, name="rect"))
    params = river_env.EnvParams(obs_mode="state")
    s = env.make_state(38.6, 1.6, 4.0, 0.0)  # yaw 0 faces +z, across the river's line here
    step = jax.jit(env.step_env)  # one compile for both steps: op by op costs more
    _, s2, r, term, info = step(KEY, s, jnp.array(UP), params)
    i1, i2 = env.nearest_pair(s2.pos)
    assert sorted([int(i1), int(i2)]) == [19, 21]
    assert not bool(term) and float(r) == 0.0 and not bool(s2.progressed)
    assert int(s2.idle) == 1
    # Off the corner, the same heading across the line fails the heading test.
    _, s3, r, term, info = step(KEY, env.make_state(30.5, 0.5, 4.0, 0.0), jnp.array(UP), params)
    assert bool(term) and int(info["event"]) == river_env.EVENT_HEADING


@pytest.mark.parametrize("which", ["default", "heldout", "reference"])
def test_follower_completes_a_lap(which, request):
    if which == "reference":
        path = request.getfixturevalue("reference_path")
        env, params = synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    else:
        env, params = synjax.make("River-v0", river=which, obs_mode="state")
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    ret, steps, event, visited = follower_episodes(env, params, keys, 900)
    assert (np.asarray(event) == river_env.EVENT_LAP).all()
    assert (np.asarray(visited) == env.n_segments).all()
    np.testing.assert_allclose(np.asarray(ret), 10.0, atol=1e-4)
    assert (np.asarray(steps) < params.max_steps_in_episode).all()


@pytest.mark.parametrize("river", ["default", "heldout"])
def test_reset_poses_in_volume_and_heading_band(river):
    env, params = synjax.make("River-v0", river=river, obs_mode="state")

    @jax.jit
    def check(keys):
        s = jax.vmap(env.reset_state)(keys)

        def one(s):
            i1, i2 = env.nearest_pair(s.pos)
            return (
                env.adjacent(i1, i2),
                env.angle_to_line(s.yaw, i1, i2),
                env.bridge_hit(s.pos, s.alt, s.yaw),
            )

        return s, jax.vmap(one)(s)

    s, (adj, ang, hit) = check(jax.random.split(jax.random.PRNGKey(3), 512))
    alt = np.asarray(s.alt)
    assert ((alt > 1) & (alt < 15)).all() and alt.min() < 2 and alt.max() > 14
    assert geometry.points_in_polygon(np.asarray(s.pos), env.river.polygon).all()
    adj, ang = np.asarray(adj), np.asarray(ang)
    assert adj.mean() > 0.9 and (ang[adj] <= 30.0 + 1e-4).all()
    assert not np.asarray(hit).any()
    assert (np.asarray(s.idle) == 0).all() and not np.asarray(s.visited).any()
    # Both directions along the river occur.
    t_yaw = env._t_yaw[np.asarray(jax.vmap(lambda p: env.nearest_pair(p)[0])(s.pos))]
    cos = np.cos(np.radians(np.asarray(s.yaw) - t_yaw))
    assert (cos > 0.5).mean() > 0.3 and (cos < -0.5).mean() > 0.3


def test_gymnax_step_autoresets():
    obs, s = ENV.reset(KEY, PARAMS)
    s = pose(30, alt=2.0)
    obs, s2, r, term, trunc, info = ENV.step(KEY, s, jnp.array(DOWN), PARAMS)
    assert bool(term) and not bool(trunc) and float(r) == -1.0
    assert int(s2.time) == 0 and 1 < float(s2.alt) < 15
    s = pose(30, time=PARAMS.max_steps_in_episode - 1)
    _, s2, r, term, trunc, _ = ENV.step(KEY, s, jnp.array(FORWARD), PARAMS)
    assert bool(trunc) and not bool(term) and int(s2.time) == 0


@pytest.mark.parametrize("which", ["default", "heldout", "reference"])
def test_reset_proposal_covers_the_polygon(which, request):
    if which == "reference":
        path = request.getfixturevalue("reference_path")
        env, _ = synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    else:
        env, _ = synjax.make("River-v0", river=which, obs_mode="state")
    r = env.river
    rng = np.random.default_rng(1)
    pts = rng.uniform(r.polygon.min(0), r.polygon.max(0), (100_000, 2))
    pts = pts[geometry.points_in_polygon(pts, r.polygon)]
    cells = {tuple(c) for c in np.round(env._cells / river_env.CELL_M).astype(int)}
    keys = np.floor(pts / river_env.CELL_M).astype(int)
    assert all(tuple(k) in cells for k in keys)
    x, z = r.polygon.T
    area = 0.5 * abs(np.dot(x, np.roll(z, 1)) - np.dot(z, np.roll(x, 1)))
    accept = area / (len(env._cells) * river_env.CELL_M**2)
    assert (1 - accept) ** river_env.RESET_POS_CANDIDATES < 1e-15
