"""`evaluate` (a while_loop that stops when every episode has ended) against a plain loop."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.agents.evaluation import EvalResult, EvalState, evaluate, record_agent_evaluation
from synjax.agents.networks import ActionSpec


def _reference(key, logits_fn, env, params, n, max_steps, spec, greedy):
    """The definition, step by step in Python: every step of `max_steps`, then masked."""
    k_reset, k_run = jax.random.split(key)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))  # jitted: one compile, not one per op
    obs, state = reset(jax.random.split(k_reset, n), params)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))

    @jax.jit  # one compile, not one per op
    def act(obs, k):
        k_act, k_env = jax.random.split(k)
        dist = spec.distribution(logits_fn(obs))
        if isinstance(greedy, bool):
            return (dist.mode() if greedy else dist.sample(seed=k_act)), k_env
        # one flag per episode
        g = np.reshape(greedy, (n,) + (1,) * (len(dist.mode().shape) - 1))
        return jnp.where(g, dist.mode(), dist.sample(seed=k_act)), k_env

    alive, ret, length = np.ones(n, bool), np.zeros(n), np.zeros(n, int)
    obs_rec, act_rec, valid = [], [], []
    for k in jax.random.split(k_run, max_steps):
        action, k_env = act(obs, k)
        obs_rec.append(np.asarray(obs)), act_rec.append(np.asarray(action)), valid.append(alive)
        obs, state, r, term, trunc, _ = step(jax.random.split(k_env, n), state, action, params)
        ret += np.where(alive, np.asarray(r), 0.0)
        length += alive
        alive = alive & ~np.asarray(term | trunc)
    return ret, length, np.stack(obs_rec, 1), np.stack(act_rec, 1), np.stack(valid, 1)


@pytest.mark.parametrize(
    "env_id,kw,greedy",
    [
        ("CliffCircular-v0", {}, False),
        pytest.param("River-v0", {"obs_mode": "state"}, False, marks=pytest.mark.slow),
        ("River-v0", {"obs_mode": "state"}, True),
    ],
)
def test_evaluate_matches_the_plain_loop(env_id, kw, greedy):
    env, params = synjax.make(env_id, **kw)
    spec = ActionSpec.of(env.action_space(params))
    d = env.observation_space(params).shape[0]
    w = jax.random.normal(jax.random.key(7), (d, spec.n_logits))
    logits_fn = lambda o: jnp.tanh(o.astype(jnp.float32) @ w)  # a fixed, state-dependent policy
    n, max_steps, key = 5, 60, jax.random.key(3)
    res = jax.jit(
        lambda k: evaluate(
            k,
            logits_fn,
            env,
            params,
            n_episodes=n,
            max_steps=max_steps,
            action_spec=spec,
            greedy=greedy,
            record=True,
        )
    )(key)
    ret, length, obs, act, valid = _reference(
        key, logits_fn, env, params, n, max_steps, spec, greedy
    )
    np.testing.assert_allclose(np.asarray(res.returns), ret, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(res.lengths), length)
    np.testing.assert_array_equal(np.asarray(res.valid), valid)
    v = valid  # recorded steps agree where they belong to an episode (the rest is unused)
    np.testing.assert_array_equal(np.asarray(res.obs)[v], obs[v])
    np.testing.assert_array_equal(np.asarray(res.actions)[v], act[v])
    assert res.obs.shape[:2] == (n, max_steps)
    assert (length < max_steps).any()  # some episodes ended early, so the early exit mattered


def test_evaluate_without_recording_has_no_trajectories():
    env, params = synjax.make("CliffCircular-v0")
    spec = ActionSpec.of(env.action_space(params))
    logits_fn = lambda o: jnp.zeros((o.shape[0], spec.n_logits))
    res = evaluate(
        jax.random.key(0),
        logits_fn,
        env,
        params,
        n_episodes=3,
        max_steps=20,
        action_spec=spec,
        greedy=False,
    )
    assert res.obs is None and res.actions is None and res.valid.shape == (3, 20)
    assert np.all(np.asarray(res.lengths) == np.asarray(res.valid).sum(1))


def _alone_step(logits1, env, params, spec):
    """One sampled step of an episode played alone from `evaluate_pool`'s documented keys:
    step `t` draws its action and env keys from `fold_in(episode_key, t)`. Jitted."""

    def step(k_episode, t, obs, state):
        k_act, k_env = jax.random.split(jax.random.fold_in(k_episode, t))
        action = spec.distribution(logits1(obs)).sample(seed=k_act)
        obs, state, r, term, _ = env.step_env(k_env, state, action, params)
        return obs, state, r, term | env.is_truncated(state, params)

    return jax.jit(step)


def _alone(key, step, env, params, i, n, max_steps):
    """Episode `i` of the `n` a policy plays with `key` in `evaluate_pool`, played alone step
    by step in Python (`step`: `_alone_step`): `(return, length, observations)`."""
    k_reset, k_run = jax.random.split(key)
    obs, state = env.reset(jax.random.split(k_reset, n)[i], params)
    k_episode = jax.random.split(k_run, n)[i]
    ret, seen = 0.0, []
    for t in range(max_steps):
        seen.append(np.asarray(obs))
        obs, state, r, done = step(k_episode, t, obs, state)
        ret += float(r)
        if bool(done):
            break
    return np.float32(ret), t + 1, np.stack(seen)


@pytest.mark.parametrize(
    "env_id,kw",
    [
        ("CliffCircular-v0", {}),
        pytest.param("River-v0", {"obs_mode": "state"}, marks=pytest.mark.slow),
    ],
)
def test_pool_plays_each_episode_as_alone(env_id, kw):
    """Three policies of two network kinds, 5 episodes each, in 4 slots sharing the queue, the
    middle policy not played, the first recorded: every played episode is the one its policy
    plays alone from the pool's keys (return, length, recorded observations), with sampled
    actions; the unplayed rows are empty; and a policy in the pool gives what it gives alone."""
    from synjax.agents.evaluation import evaluate_pool

    env, params = synjax.make(env_id, **kw)
    spec = ActionSpec.of(env.action_space(params))
    d = env.observation_space(params).shape[0]
    lin = 2.0 * jax.random.normal(jax.random.key(3), (2, d, spec.n_logits))
    tanh = 2.0 * jax.random.normal(jax.random.key(4), (1, d, spec.n_logits))
    groups = [(lambda w, o: o @ w, lin), (lambda w, o: 3.0 * jnp.tanh(o @ w), tanh)]
    policies = [(f, w) for f, stack in groups for w in stack]
    n, max_steps = 5, 24
    keys = jax.random.split(jax.random.key(11), 3)
    play = jnp.array([True, False, True])
    # sampled actions (greedy ones: test_slots_play_the_same_greedy_episodes, against `evaluate`)
    res = jax.jit(
        functools.partial(
            evaluate_pool,
            groups=groups,
            env=env,
            env_params=params,
            n_episodes=n,
            max_steps=max_steps,
            action_spec=spec,
            greedy=False,
            n_slots=4,
            play=play,
            record=1,
        )
    )(keys)
    ret, length = np.asarray(res.returns), np.asarray(res.lengths)
    assert ret.shape == (3, n) and res.obs.shape[:3] == (1, n, max_steps)
    assert (ret[1] == 0).all() and (length[1] == 0).all() and not np.asarray(res.valid[1]).any()
    for p in (0, 2):
        f, w = policies[p]
        step = _alone_step(functools.partial(f, w), env, params, spec)
        for i in range(n):
            r, t, seen = _alone(keys[p], step, env, params, i, n, max_steps)
            assert length[p, i] == t and np.asarray(res.valid)[p, i].sum() == t, (p, i)
            np.testing.assert_allclose(ret[p, i], r, atol=1e-4, err_msg=f"{p} {i}")
            if p == 0:
                np.testing.assert_allclose(np.asarray(res.obs)[0, i, :t], seen, atol=1e-6)
    assert len(np.unique(ret[[0, 2]])) > 2  # the episodes differ: not one repeated
    alone = jax.jit(
        functools.partial(
            evaluate_pool,
            groups=groups[1:],
            env=env,
            env_params=params,
            n_episodes=n,
            max_steps=max_steps,
            action_spec=spec,
            greedy=False,
            n_slots=2,
        )
    )(keys[2:])
    np.testing.assert_array_equal(np.asarray(alone.returns)[0], ret[2])


def _linear_policy(env, params, seed, scale=2.0):
    spec = ActionSpec.of(env.action_space(params))
    d = env.observation_space(params).shape[0]
    w = jax.random.normal(jax.random.key(seed), (d, spec.n_logits))
    return (lambda o: scale * jnp.tanh(o.astype(jnp.float32) @ w)), spec


def test_slots_play_the_same_greedy_episodes():
    """Greedy actions and CliffCircular's deterministic rules: each episode in slots is the one
    `evaluate` plays (the same reset), its recorded steps included; episodes cut by max_steps
    too. (Past an episode's end `evaluate` records the next auto-reset episode, the slots
    nothing: only the valid steps are compared.)"""
    env, params = synjax.make("CliffCircular-v0")
    logits_fn, spec = _linear_policy(env, params, 3)
    run = lambda q: jax.jit(
        lambda k: evaluate(
            k,
            logits_fn,
            env,
            params,
            n_episodes=12,
            max_steps=40,
            action_spec=spec,
            greedy=True,
            record=True,
            episodes_per_slot=q,
        )
    )(jax.random.key(1))
    old, new = run(1), run(4)
    assert (np.asarray(old.lengths) == 40).any() and (np.asarray(old.lengths) < 40).any()
    for name in ("returns", "lengths", "valid"):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name), err_msg=name)
    # A traced scalar flag, as the trainer may pass, picks the same actions in slots.
    traced = jax.jit(
        lambda k, g: evaluate(
            k,
            logits_fn,
            env,
            params,
            n_episodes=12,
            max_steps=40,
            action_spec=spec,
            greedy=g,
            episodes_per_slot=4,
        )
    )(jax.random.key(1), jnp.bool_(True))
    np.testing.assert_array_equal(traced.returns, old.returns)
    valid = np.asarray(old.valid)
    np.testing.assert_array_equal(np.asarray(new.obs)[valid], np.asarray(old.obs)[valid])
    np.testing.assert_array_equal(np.asarray(new.actions)[valid], np.asarray(old.actions)[valid])


def test_slots_keep_the_distribution_of_sampled_episodes():
    """Sampled actions: the slots draw other action keys, so compare distributions over 3,000
    episodes each: mean return and length within 4 standard errors, the lengths' spread and
    quartiles alike; and the same checks tell another policy apart."""
    env, params = synjax.make("CliffCircular-v0")
    n = 3000

    def episodes(seed, q, key):
        logits_fn, spec = _linear_policy(env, params, seed, scale=0.5)
        res = jax.jit(
            lambda k: evaluate(
                k,
                logits_fn,
                env,
                params,
                n_episodes=n,
                max_steps=60,
                action_spec=spec,
                greedy=False,
                episodes_per_slot=q,
            )
        )(jax.random.key(key))
        return np.asarray(res.returns), np.asarray(res.lengths, np.float64)

    def alike(a, b) -> bool:
        (ra, la), (rb, lb) = a, b
        close = lambda x, y: abs(x.mean() - y.mean()) < 4 * np.sqrt((x.var() + y.var()) / n)
        quartiles = np.abs(np.percentile(la, [25, 50, 75]) - np.percentile(lb, [25, 50, 75]))
        return (
            close(ra, rb)
            and close(la, lb)
            and 0.9 < lb.std() / la.std() < 1.1
            and bool((quartiles <= 1).all())
        )

    old = episodes(5, 1, 11)
    assert alike(old, episodes(5, 10, 12))
    assert not alike(old, episodes(8, 1, 13))  # the comparison can fail


def test_slots_reject_a_count_that_does_not_divide():
    env, params = synjax.make("CliffCircular-v0")
    logits_fn, spec = _linear_policy(env, params, 3)
    with pytest.raises(ValueError, match="episodes_per_slot = 3: expected a positive divisor"):
        evaluate(
            jax.random.key(0),
            logits_fn,
            env,
            params,
            n_episodes=10,
            max_steps=5,
            action_spec=spec,
            greedy=True,
            episodes_per_slot=3,
        )


def test_evaluate_policies_is_each_policy_sampled_and_greedy_on_its_own_keys():
    """Two network kinds, 2 + 1 policies: `[:, 0]` / `[:, 1]` of each group are that policy's
    sampled / greedy episodes, those `evaluate_pool` plays for it alone from the documented
    keys (`split(key, 2 * policies)`, policy by policy, sampled then greedy), in slots too."""
    from synjax.agents.evaluation import evaluate_policies, evaluate_pool

    env, params = synjax.make("CliffCircular-v0")
    spec = ActionSpec.of(env.action_space(params))
    lin = 3.0 * jax.random.normal(jax.random.key(3), (2, 25, 5))
    tanh = 3.0 * jax.random.normal(jax.random.key(4), (1, 25, 5))
    groups = [(lambda w, o: o @ w, lin), (lambda w, o: jnp.tanh(o @ w), tanh)]
    key, n = jax.random.key(2), 4
    got = [
        np.asarray(r)
        for r in evaluate_policies(
            key,
            groups,
            env,
            params,
            n_episodes=n,
            max_steps=30,
            action_spec=spec,
            episodes_per_slot=2,
        )
    ]
    assert [g.shape for g in got] == [(2, 2, n), (1, 2, n)]
    keys = jax.random.split(key, 6)
    # each policy alone, both modes at once: its weights twice, greedy in the second copy
    for (f, stack), out, first in zip(groups, got, (0, 2), strict=True):
        alone = jax.jit(
            lambda w, k, f=f: (
                evaluate_pool(
                    k,
                    [(f, jnp.stack([w, w]))],
                    env,
                    params,
                    n_episodes=n,
                    max_steps=30,
                    action_spec=spec,
                    greedy=jnp.array([False, True]),
                    n_slots=2 * n,
                ).returns
            )
        )
        for j in range(len(stack)):
            p = 2 * (first + j)
            np.testing.assert_allclose(
                out[j], np.asarray(alone(stack[j], keys[p : p + 2])), atol=1e-5
            )
    assert len(np.unique(np.concatenate([g.reshape(-1) for g in got]))) > 3  # episodes differ


def test_record_agent_evaluation_keeps_the_best_weights_in_lanes_that_train_ppo():
    """The best weights follow the highest mean return where the lane switch is on; an off
    lane keeps them and reports NaN."""

    def episodes(mean):
        return EvalResult(
            returns=jnp.full((4,), mean, jnp.float32),
            lengths=jnp.full((4,), 7, jnp.int32),
            obs=None,
            actions=None,
            valid=jnp.ones((4, 7), bool),
        )

    state = EvalState.initial({"w": jnp.zeros(2)})
    seen = []
    for i, mean in enumerate([-5.0, -9.0, 2.0]):
        params = {"w": jnp.full(2, float(i + 1))}
        state, m = record_agent_evaluation(state, episodes(mean), params, on=jnp.bool_(True))
        seen.append((float(state.best_agent_return), float(state.best_agent_params["w"][0])))
        assert float(m["eval_length"]) == 7 and float(m["eval_return"]) == mean
    assert seen == [(-5.0, 1.0), (-5.0, 1.0), (2.0, 3.0)]
    off, m = record_agent_evaluation(
        state, episodes(50.0), {"w": jnp.full(2, 9.0)}, on=jnp.bool_(False)
    )
    assert float(off.best_agent_return) == 2.0 and float(off.best_agent_params["w"][0]) == 3.0
    assert np.isnan(float(m["eval_return"])) and np.isnan(float(m["eval_length"]))
