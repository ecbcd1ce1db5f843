"""`StateObsEnv.step_lazy` (one observation per step) against gymnax's two-observation `step`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import synjax
from synjax.envs.state_obs import StateObsEnv, auto_reset_step

N_ENVS, N_STEPS, LIMIT = 6, 40, 12  # a short time limit: several truncations per env


def _walk(env, params, steps=N_STEPS):
    """Both steps from the same states and keys, jitted; yields their outputs per step."""
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    lazy = jax.jit(jax.vmap(env.step_lazy, in_axes=(0, 0, 0, None)))
    observe = jax.jit(jax.vmap(env.get_obs, in_axes=(0, None)))
    _, s = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), N_ENVS), params
    )
    # Mostly forward with a little turning: long enough episodes to reach the time limit.
    forward = jnp.array([1, 1, 0, 1])
    s_eager = s_lazy = s
    for t in range(steps):
        keys = jax.random.split(jax.random.key(t + 1), N_ENVS)
        turn = jax.random.randint(jax.random.key(100 + t), (N_ENVS,), 0, 3)
        action = jnp.broadcast_to(forward, (N_ENVS, 4)).at[:, 1].set(turn)
        out_e = step(keys, s_eager, action, params)
        out_l = lazy(keys, s_lazy, action, params)
        s_eager, s_lazy = out_e[1], out_l[1]
        yield out_e, out_l, observe(out_l[5]["final_state"], params)


# rgb renders the camera over the episode (about 40 s): slow; state runs the same mechanism.
@pytest.mark.parametrize("mode", ["state", pytest.param("rgb", marks=pytest.mark.slow)])
def test_step_lazy_equals_step(mode):
    kw = dict(img_size=16) if mode == "rgb" else {}
    env, params = synjax.make("River-v0", obs_mode=mode, max_steps_in_episode=LIMIT, **kw)
    assert isinstance(env, StateObsEnv) and auto_reset_step(env) == env.step_lazy
    truncations = 0
    for (o1, s1, r1, te1, tr1, i1), (o2, s2, r2, te2, tr2, i2), final_obs in _walk(env, params):
        np.testing.assert_array_equal(np.asarray(o1), np.asarray(o2))
        for a, b in zip(jax.tree.leaves(s1), jax.tree.leaves(s2), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(r1), np.asarray(r2))
        np.testing.assert_array_equal(np.asarray(te1), np.asarray(te2))
        np.testing.assert_array_equal(np.asarray(tr1), np.asarray(tr2))
        assert "final_observation" not in i2 and set(i1) - {"final_observation"} <= set(i2)
        # Observing the kept final state gives gymnax's final observation.
        np.testing.assert_array_equal(final_obs, np.asarray(i1["final_observation"]))
        truncations += int(np.sum(tr1))
    assert truncations >= N_ENVS  # the time limit was really exercised


def test_gymnax_envs_keep_their_step():
    env, _ = synjax.make("CartPole-v1")
    assert not hasattr(env, "step_lazy") and auto_reset_step(env) == env.step


def test_resets_under_nested_vmaps_and_alone_are_reset_and_select():
    """`step_lazy` resets by one `lax.cond` over the flattened batch: under two nested vmaps
    and unbatched, its states equal resetting every env and selecting."""
    env, params = synjax.make("River-v0", obs_mode="state", max_steps_in_episode=LIMIT)

    def reference(key, state, action):
        key_step, key_reset = jax.random.split(key)
        state_st, _, terminated, _ = env.transition(key_step, state, action, params)
        done = terminated | env.is_truncated(state_st, params)
        reset = env.reset_state(key_reset, params)
        return jax.tree.map(lambda r, s: jax.lax.select(done, r, s), reset, state_st), done

    def lazy(key, state, action):
        out = env.step_lazy(key, state, action, params)
        return out[1], out[3] | out[4]

    n = 8
    _, start = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), n), params
    )

    def walk(step, nest):
        def body(state, k):
            keys = jax.random.split(k, n)
            actions = jax.vmap(env.action_space(params).sample)(
                jax.random.split(jax.random.fold_in(k, 1), n)
            )
            if nest:  # a (2, 4) batch: seeds x envs
                split = jax.tree.map(
                    lambda x: x.reshape((2, n // 2) + x.shape[1:]), (keys, state, actions)
                )
                out = jax.vmap(jax.vmap(step))(*split)
                return jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), out)
            return jax.vmap(step)(keys, state, actions)

        return jax.jit(
            lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), 3 * LIMIT))
        )(start)

    want_state, want_done = walk(reference, False)
    assert 0 < int(np.sum(want_done)) < want_done.size  # steps with and without resets
    state, done = walk(lazy, True)  # one vmap: test_step_lazy_equals_step
    np.testing.assert_array_equal(np.asarray(done), np.asarray(want_done))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(want_state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    one = jax.tree.map(lambda x: x[0], start)
    key, action = jax.random.key(7), jnp.array([1, 1, 0, 1])
    for a, b in zip(
        jax.tree.leaves(jax.jit(lazy)(key, one, action)),
        jax.tree.leaves(jax.jit(reference)(key, one, action)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
