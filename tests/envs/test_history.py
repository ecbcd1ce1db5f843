"""The observation-history wrapper against a hand-rolled episode, and `stack_history` against
the wrapper (the demonstrations' history is the env's)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from gymnax.environments import spaces
from gymnax.environments.environment import EnvParams

import synjax
from synjax.data.history import stack_history
from synjax.envs.history import HistoryWrapper, LazyHistoryWrapper, with_history
from synjax.envs.state_obs import StateObsEnv


def _roll(env, params, actions, key):
    """Step `env` with `actions` (auto-reset), returning obs before each action, dones and the
    inner observations the step returned."""
    obs, state = env.reset(key, params)
    out, dones, inner_obs = [obs], [], []
    for i, a in enumerate(actions):
        obs, state, _, term, trunc, info = env.step(jax.random.fold_in(key, i), state, a, params)
        out.append(obs)
        dones.append(bool(term | trunc))
        inner_obs.append(env.inner.get_obs(state.inner, params) if hasattr(env, "inner") else obs)
    return np.stack(out), np.array(dones), np.stack(inner_obs)


def test_identity_without_history():
    env, params = synjax.make("CliffCircular-v0")
    assert with_history(env, params, obs_k=1, action_k=0) is env


def test_cliff_history_matches_hand_rolled_episode():
    env, params = synjax.make("CliffCircular-v0")
    wrapped = with_history(env, params, obs_k=3, action_k=2)
    assert type(wrapped) is HistoryWrapper
    assert wrapped.observation_space(params).shape == (3 * 25 + 2 * 5,)
    key = jax.random.PRNGKey(3)
    # The inner env, hand-rolled with the same keys: gymnax's step splits the key as the wrapper's.
    obs0, s = env.reset(key, params)
    actions = [4, 1, 1, 2, 0, 3]
    inner = [np.asarray(obs0)]
    for i, a in enumerate(actions):
        k_step, _ = jax.random.split(jax.random.fold_in(key, i))
        o, s, _, term, _ = env.step_env(k_step, s, a, params)
        assert not bool(term)
        inner.append(np.asarray(o))
    got, dones, _ = _roll(wrapped, params, actions, key)
    assert not dones.any()
    for t in range(len(actions) + 1):
        frames = [inner[max(t - lag, 0)] for lag in (2, 1, 0)]
        acts = [np.eye(5)[actions[t - lag]] if t - lag >= 0 else np.zeros(5) for lag in (2, 1)]
        np.testing.assert_array_equal(got[t], np.concatenate(frames + acts), err_msg=f"step {t}")


def test_cliff_reset_clears_history_and_final_observation():
    env, params = synjax.make("CliffCircular-v0", max_steps_in_episode=3)
    wrapped = with_history(env, params, obs_k=2, action_k=1)
    key = jax.random.PRNGKey(0)
    obs, state = wrapped.reset(key, params)
    for i in range(3):
        k = jax.random.fold_in(key, i)
        prev = state
        obs, state, _, term, trunc, info = wrapped.step(k, state, 4, params)
    assert bool(trunc) and not bool(term)
    # After the reset: the new first window twice, no past action.
    first = np.asarray(env.get_obs(state.inner, params))
    np.testing.assert_array_equal(obs, np.concatenate([first, first, np.zeros(5)]))
    # The final observation: the history of the episode that ended.
    last = np.asarray(wrapped.step_env(jax.random.split(k)[0], prev, 4, params)[0])
    np.testing.assert_array_equal(info["final_observation"], last)
    np.testing.assert_array_equal(last[50:], np.eye(5)[4])


def test_stack_history_equals_the_wrapper_on_recorded_episodes():
    env, params = synjax.make("CliffCircular-v0", max_steps_in_episode=4)
    wrapped = with_history(env, params, obs_k=3, action_k=2)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, 11)
    key = jax.random.PRNGKey(7)
    got, dones, _ = _roll(wrapped, params, actions, key)
    # Recorded like a demonstration file: inner obs before each action, episode ids.
    inner = np.concatenate([got[:, 50:75]], axis=0)  # the current window of each stacked obs
    episode = np.concatenate([[0], np.cumsum(dones[:-1])])
    stacked = stack_history(inner[:-1], actions, episode, obs_k=3, action_k=2, action_dims=(5,))
    np.testing.assert_array_equal(stacked, got[:-1])
    assert dones.any()  # the check crossed an episode boundary


@struct.dataclass
class _CounterState:
    pos: jax.Array
    time: jax.Array


class _Counter(StateObsEnv):
    """A tiny StateObsEnv: a random start in 0..9, each action adds 0 or 1, terminated at 12,
    truncated after 4 steps; the observation shows the position twice."""

    @property
    def default_params(self):
        return EnvParams(max_steps_in_episode=4)

    def action_space(self, params=None):
        return spaces.Discrete(2)

    def observation_space(self, params=None):
        return spaces.Box(0.0, 20.0, (2,), jnp.float32)

    def reset_state(self, key, params=None):
        return _CounterState(pos=jax.random.randint(key, (), 0, 10), time=jnp.int32(0))

    def transition(self, key, state, action, params):
        new = _CounterState(pos=state.pos + action, time=state.time + 1)
        return new, jnp.float32(action), new.pos >= 12, {}

    def get_obs(self, state, params=None, key=None):
        return jnp.stack([state.pos, state.pos]).astype(jnp.float32)


def test_lazy_step_equals_step_on_a_state_obs_env():
    env = _Counter()
    params = env.default_params
    wrapped = with_history(env, params, obs_k=3, action_k=2)
    assert type(wrapped) is LazyHistoryWrapper
    key = jax.random.PRNGKey(5)
    _, s_a = wrapped.reset(key, params)
    s_b = s_a
    step, lazy = jax.jit(wrapped.step), jax.jit(wrapped.step_lazy)
    get_obs = jax.jit(wrapped.get_obs)
    ends = 0
    for i in range(12):
        k = jax.random.fold_in(key, i)
        a = jnp.int32(i % 3 != 0)
        obs_a, s_a, r_a, t_a, tr_a, info_a = step(k, s_a, a, params)
        obs_b, s_b, r_b, t_b, tr_b, info_b = lazy(k, s_b, a, params)
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (float(r_a), bool(t_a), bool(tr_a)) == (float(r_b), bool(t_b), bool(tr_b))
        np.testing.assert_array_equal(
            get_obs(info_b["final_state"], params), info_a["final_observation"]
        )
        ends += bool(t_a | tr_a)
    assert ends >= 2  # the check crossed episode ends


# River's own StateObsEnv (the camera's rgb compiles three times: slow, the counter covers it).
@pytest.mark.parametrize(
    "obs_mode",
    [pytest.param("state", marks=pytest.mark.slow), pytest.param("rgb", marks=pytest.mark.slow)],
)
def test_river_lazy_step_equals_step(obs_mode):
    env, params = synjax.make(
        "River-v0", obs_mode=obs_mode, img_size=8, world_res=2.0, max_steps_in_episode=3
    )
    wrapped = with_history(env, params, obs_k=2, action_k=1)
    assert type(wrapped) is LazyHistoryWrapper
    space = wrapped.observation_space(params)
    key = jax.random.PRNGKey(1)
    obs_a, s_a = wrapped.reset(key, params)
    s_b = s_a
    assert space.shape == obs_a.shape and space.dtype == obs_a.dtype
    step, lazy = jax.jit(wrapped.step), jax.jit(wrapped.step_lazy)
    get_obs = jax.jit(wrapped.get_obs)
    for i in range(4):
        k = jax.random.fold_in(key, i)
        a = jnp.array([1, 1, 2, 1], jnp.int32)
        obs_a, s_a, r_a, t_a, tr_a, info_a = step(k, s_a, a, params)
        obs_b, s_b, r_b, t_b, tr_b, info_b = lazy(k, s_b, a, params)
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (float(r_a), bool(t_a), bool(tr_a)) == (float(r_b), bool(t_b), bool(tr_b))
        final = get_obs(info_b["final_state"], params)
        np.testing.assert_allclose(final, info_a["final_observation"], rtol=1e-6, atol=1e-6)
        assert bool(space.contains(obs_a))


def test_bad_history_lengths():
    env, params = synjax.make("CliffCircular-v0")
    with pytest.raises(ValueError, match="obs_k = 0"):
        HistoryWrapper(env, params, obs_k=0)
    with pytest.raises(ValueError, match="action_k = -1"):
        HistoryWrapper(env, params, action_k=-1)


def test_demonstrations_are_stacked_as_the_wrapped_env_observes():
    from synjax.agents.config import TrainConfig
    from synjax.agents.synergy import load_demos_for

    config = TrainConfig(demos="human", obs_history=3, action_history=2)
    env, params = config.make_env()
    demos, obs, act = load_demos_for(config, env, params)
    assert obs.shape == (demos.n_steps,) + env.observation_space(params).shape == (3017, 85)
    np.testing.assert_array_equal(obs[:, 50:75], demos.obs)  # the current window in the middle
    first = np.flatnonzero(np.concatenate([[True], demos.episode[1:] != demos.episode[:-1]]))
    np.testing.assert_array_equal(obs[first, :25], demos.obs[first])  # a reset repeats it
    assert (obs[first, 75:] == 0).all()  # and has no past action
    np.testing.assert_array_equal(obs[first + 1, 80:], np.eye(5)[demos.act[first]])
