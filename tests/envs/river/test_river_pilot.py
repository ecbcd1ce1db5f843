"""The scripted river pilot and the river demonstrations (state mode: no rendering)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.data.river_demonstrator import (
    generate_river_demonstrations,
    river_demo_stats,
    river_of,
)
from synjax.envs.river import env as river_env
from synjax.envs.river.pilot import PilotConfig, pilot_action

N_EPISODES = 16
PERFECT = PilotConfig(p_wrong_key=0.0, p_two_keys=0.0)


def _episode_runner(env, params):
    """Jitted: (keys, config) -> return, steps, final event, keys pressed per step (counts)."""

    def one(key, config):
        _, s = env.reset(key, params)

        def body(c, k):
            s, done, ret, steps, event, n_one = c
            ka, ke = jax.random.split(k)
            a = pilot_action(ka, s, env, params, config)
            _, s2, r, term, info = env.step_env(ke, s, a, params)
            alive = ~done
            ret = ret + jnp.where(alive, r, 0.0)
            event = jnp.where(alive, info["event"], event)
            n_one = n_one + (alive & (jnp.sum(a != 1) == 1))
            return (s2, done | term, ret, steps + alive, event, n_one), None

        init = (s, jnp.asarray(False), jnp.float32(0), jnp.int32(0), jnp.int32(0), jnp.int32(0))
        (_, _, ret, steps, event, n_one), _ = jax.lax.scan(
            body, init, jax.random.split(key, params.max_steps_in_episode)
        )
        return ret, steps, event, n_one

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


# The held-out river's twins are slow: the default river runs the same pilot (CI time).
@pytest.fixture(scope="module", params=["default", pytest.param("heldout", marks=pytest.mark.slow)])
def river(request):
    env, params = synjax.make("River-v0", river=request.param, obs_mode="state")
    return env, params, _episode_runner(env, params)


@pytest.mark.slow  # about 16 s per river; experiments/river_laps.py measures the same over more laps
def test_pilot_completes_more_laps_than_it_fails(river):
    env, params, run = river
    ret, steps, event, n_one = (
        np.asarray(x)
        for x in run(jax.random.split(jax.random.PRNGKey(0), N_EPISODES), PilotConfig())
    )
    laps = (event == river_env.EVENT_LAP) & np.isclose(ret, 10.0, atol=1e-3)
    failures = (event != river_env.EVENT_LAP) & (event != river_env.EVENT_NONE)
    assert laps.sum() > failures.sum()
    assert laps.mean() >= 0.75
    # One key at a time most of the time.
    assert n_one.sum() / steps.sum() > 0.9


def test_pilot_without_mistakes_completes_nearly_all_laps(river):
    env, params, run = river
    ret, steps, event, n_one = (
        np.asarray(x) for x in run(jax.random.split(jax.random.PRNGKey(1), N_EPISODES), PERFECT)
    )
    assert (event == river_env.EVENT_LAP).sum() >= N_EPISODES - 1
    assert (n_one == steps).all()  # no two-key steps, and never idle
    assert (steps < params.max_steps_in_episode).all()


def test_pilot_goes_under_or_over_a_bridge():
    """Approaching the deck inside its height range, it moves out of it before reaching it."""
    env, params = synjax.make("River-v0", obs_mode="state")
    br = env.river.bridges[0]
    i = br.index
    p, t = env._p_xz[i - 6], env._t_yaw[i - 6]
    bottom, top = br.deck_bottom, br.deck_top
    for alt, under in ((bottom - 1.5, True), (bottom + 0.3, False)):
        s = env.make_state(p[0], p[1], alt, t)

        def body(s, k):
            a = pilot_action(k, s, env, params, PERFECT)
            _, s2, r, term, info = env.step_env(k, s, a, params)
            return s2, (s2.alt, info["event"])

        _, (alts, events) = jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(3), 20))
        alts, events = np.asarray(alts), np.asarray(events)
        assert (events == river_env.EVENT_NONE).all()
        if under:
            assert alts.max() <= bottom - 0.5 and alts.min() <= bottom - 2.0
        else:
            assert alts.max() >= top + 0.5


def test_river_demonstrations_shape_and_keys():
    env, params = synjax.make("River-v0", obs_mode="state")
    demos = generate_river_demonstrations(jax.random.PRNGKey(4), env, params)
    assert demos.obs.shape[1] == river_env.STATE_DIM
    assert demos.n_episodes == 50 and demos.n_steps <= 50 * 50
    lengths = demos.episode_lengths()
    assert (lengths <= 50).all() and lengths.mean() > 45
    np.testing.assert_array_equal(np.unique(demos.episode), np.arange(50))
    assert demos.act.shape == (demos.n_steps, 4)
    assert demos.act.dtype == np.int32 and ((demos.act >= 0) & (demos.act <= 2)).all()
    assert (np.sum(demos.act != 1, axis=1) >= 1).all()  # never the idle action
    stats = river_demo_stats(demos)
    assert stats["one_key"] > 0.8
    assert stats["forward_only"] > 0.5
    assert stats["mean_return"] > 0.5
    # The recorded observation is the env's own, before the action.
    # (jitted: the river's reset op by op costs far more than compiling it)
    _, s0 = jax.jit(env.reset_env)(
        jax.random.split(jax.random.split(jax.random.PRNGKey(4), 50)[0])[0], params
    )
    obs0 = jax.jit(env.get_obs)(s0, params)
    np.testing.assert_allclose(demos.obs[0], np.asarray(obs0), atol=1e-6)
    # Deterministic per key; another key gives other demonstrations.
    again = generate_river_demonstrations(jax.random.PRNGKey(4), env, params)
    np.testing.assert_array_equal(demos.act, again.act)
    np.testing.assert_array_equal(demos.obs, again.obs)
    other = generate_river_demonstrations(jax.random.PRNGKey(5), env, params)
    assert not np.array_equal(other.obs[:10], demos.obs[:10])


@pytest.mark.slow  # compiles the renderer (~20 s)
def test_river_demonstrations_cut_and_flatten_images():
    env, params = synjax.make("River-v0", obs_mode="rgb", img_size=8)
    demos = generate_river_demonstrations(jax.random.PRNGKey(6), env, params, n_traj=3, traj_len=5)
    assert demos.obs.shape[1] == 8 * 8 * 3
    assert demos.n_episodes == 3
    assert 0.0 <= demos.obs.min() and demos.obs.max() <= 255.0
    assert river_of(env) is env


def test_default_demonstrations_river_branch():
    from synjax.agents.synergy import default_demonstrations

    env, params = synjax.make("River-v0", obs_mode="state")
    # 50 trajectories: the same compiled rollout as above.
    demos = default_demonstrations("River-v0", env, params, jax.random.PRNGKey(7), 50)
    assert demos.n_episodes == 50 and demos.obs.shape[1] == river_env.STATE_DIM


@pytest.mark.slow  # for experiments/river_bc_budget.py (itself slow)
def test_fit_bc_expert_trains_on_the_given_rows_only():
    """The expert's reported accuracy is over its training rows, and those rows are the ones
    asked for: fitted to the first 10 trajectories, it matches them better than the rest."""
    from synjax.agents.bc import action_match, demo_obs, fit_expert

    env, params = synjax.make("River-v0", obs_mode="state")
    demos = generate_river_demonstrations(jax.random.PRNGKey(0), env, params, n_traj=20)
    rows = np.nonzero(demos.episode < 10)[0]
    net, p, m = fit_expert(
        demos, env, params, jax.random.PRNGKey(1), hidden=(64, 64), epochs=60, train_rows=rows
    )
    ok = action_match(net, p, demo_obs(demos, env, params), demos.act).all(axis=1)
    assert m["bc_accuracy"] == pytest.approx(ok[rows].mean(), abs=1e-6)
    assert ok[rows].mean() > ok[demos.episode >= 10].mean()
