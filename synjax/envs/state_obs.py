"""Envs whose observation is a costly pure function of the state: one render per step.

gymnax's auto-resetting `Environment.step` computes two observations every step: the stepped
state's (kept as `info["final_observation"]`) and the reset state's (used when the episode
ended), and selects between them. For a rendered camera image that doubles the cost of every
step, although the final observation is needed only on the rare steps that hit the time limit.

`StateObsEnv` is a gymnax `Environment` built from three pure pieces a subclass implements:

* `transition(key, state, action, params) -> (state, reward, terminated, info)`: the rules,
  without an observation;
* `reset_state(key, params) -> state`: a start state;
* `get_obs(state, params) -> obs`: the observation of a state.

From them it derives gymnax's `step_env` and `reset_env` (so `step` behaves exactly as gymnax
defines it, `final_observation` included), and `step_lazy`, which returns the same observation,
state, reward and flags as `step` but computes one observation per step: it selects the next
state first, then observes it, and puts the pre-reset state in `info["final_state"]` instead of
its observation. A caller that needs the final observation (PPO's bootstrap on truncation)
observes `final_state` itself, only for the envs that were truncated (see
`synjax.agents.ppo.PPO.rollout`).

`step_lazy` also computes start states only when some episode ended
(`synjax.batching.where_any`): under `jax.vmap` (nested too: envs, seeds, lanes) the whole
batch is flattened and the reset is one `lax.cond` on "any env done", which XLA runs as a
branch, where a vmapped `cond` would compute both sides for every env. The states, keys and results are exactly those
of resetting every env and selecting; a step in which no episode ends skips the reset's work.

`auto_reset_step(env)` picks `step_lazy` where an env has it and gymnax's `step` otherwise.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment

from synjax.batching import where_any


class StateObsEnv(environment.Environment):
    """A gymnax env defined by `transition`, `reset_state` and `get_obs` (module docstring)."""

    def transition(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[Any, jax.Array, jax.Array, dict[str, Any]]:
        """One step of the rules: `(next_state, reward, terminated, info)`, no observation."""
        raise NotImplementedError

    def reset_state(self, key: jax.Array, params: Any = None) -> Any:
        """A start state."""
        raise NotImplementedError

    def step_env(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, Any]]:
        state, reward, terminated, info = self.transition(key, state, action, params)
        return jax.lax.stop_gradient(self.get_obs(state, params)), state, reward, terminated, info

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        state = self.reset_state(key, params)
        return self.get_obs(state, params), state

    def step_lazy(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any = None
    ) -> tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """gymnax's auto-resetting `step` with one observation per step.

        Same keys, states, observations, rewards and flags as `step`; `info` holds
        `final_state` (the state before the auto-reset) in place of `final_observation`.
        """
        if params is None:
            params = self.default_params
        key_step, key_reset = jax.random.split(key)  # as gymnax's `step` splits it
        state_st, reward, terminated, info = self.transition(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        next_state = where_any(self.reset_state, done, state_st, key_reset, params)
        obs = jax.lax.stop_gradient(self.get_obs(next_state, params))
        info = {**info, "terminated": terminated, "truncated": truncated, "final_state": state_st}
        return obs, next_state, reward, terminated, truncated, info


def auto_reset_step(env: Any):
    """`env.step_lazy` if the env has one (a `StateObsEnv`), else gymnax's `env.step`."""
    return getattr(env, "step_lazy", env.step)
