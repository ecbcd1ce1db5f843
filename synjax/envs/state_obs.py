"""Envs whose observation is a costly pure function of the state: one render per step.

A subclass implements `transition`, `reset_state` and `get_obs`; `StateObsEnv` derives gymnax's
`step_env` / `reset_env` and `step_lazy`, which selects the next state before observing it and
returns `info["final_state"]` instead of the final observation (docs/environments.md, River-v0
"Throughput").
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment

from synjax.batching import where_any


class StateObsEnv(environment.Environment):
    """A gymnax env defined by `transition`, `reset_state` and `get_obs`."""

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
        """gymnax's auto-resetting `step` with one observation per step, and start states
        computed only when some episode ended (`where_any`); same results as `step`."""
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
