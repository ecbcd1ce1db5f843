"""Property tests over random action sequences: reward values and the return's bound."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import synjax

ENV, PARAMS = synjax.make("River-v0", obs_mode="state")
N = ENV.n_segments
T = 80
# Every MultiDiscrete action as a row of its four branches (37 = forward, 40 = idle).
ACTIONS = jnp.asarray(np.stack(np.meshgrid(*[np.arange(3)] * 4, indexing="ij"), -1).reshape(-1, 4))


@jax.jit
def rollout(key, codes):
    _, s = ENV.reset(key, PARAMS)

    def body(c, code):
        s, done = c
        _, s2, r, term, _ = ENV.step_env(key, s, ACTIONS[code], PARAMS)
        return (s2, done | term), (jnp.where(done, 0.0, r), done)

    _, (r, done_before) = jax.lax.scan(body, (s, jnp.asarray(False)), codes)
    return r, done_before


forward_heavy = st.lists(
    st.one_of(st.sampled_from([37, 37, 37, 36, 38, 28, 46, 40]), st.integers(0, 80)),
    min_size=T,
    max_size=T,
)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), codes=forward_heavy)
def test_rewards_are_minus_one_zero_or_multiples(seed, codes):
    r, done_before = rollout(jax.random.PRNGKey(seed), jnp.asarray(codes, jnp.int32))
    r = np.asarray(r, np.float64)
    live = r[~np.asarray(done_before)]
    pos = live[live > 0]
    assert np.all((live == -1.0) | (live == 0.0) | (live > 0))
    k = pos * N / 10.0
    np.testing.assert_allclose(k, np.round(k), atol=1e-3)
    assert (np.round(k) >= 1).all()
    assert r.sum() <= 10.0 + 1e-4
    assert (live == -1.0).sum() <= 1  # a failure ends the episode
