"""Observation history: a gymnax env whose observation also holds the last k observations and
the last m actions (one-hot), for vector `(k * D + m * A,)` and image `(H, W, k * C + m * A)`
observations.

The layout is docs/next_steps.md's ("History layout"); `synjax.data.history.stack_history`
builds the same rows from recorded episodes. The wrapper's params are the inner env's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from synjax.envs.spaces import MultiDiscrete
from synjax.envs.state_obs import StateObsEnv


@struct.dataclass
class HistoryState:
    """The inner env's state and the history that goes with it."""

    inner: Any
    past_obs: jax.Array  # (k - 1, *obs_shape), oldest first
    current_obs: jax.Array  # (*obs_shape,) cache; `get_obs` re-observes `inner`
    past_actions: jax.Array  # (m, A) float32 one-hot, oldest first

    @property
    def time(self) -> jax.Array:
        """The inner state's step count."""
        return self.inner.time


def action_dims_of_space(space: Any) -> tuple[int, ...]:
    """Branch sizes of a Discrete or MultiDiscrete action space."""
    if isinstance(space, MultiDiscrete):
        return tuple(space.nvec)
    if isinstance(space, spaces.Discrete):
        return (int(space.n),)
    raise TypeError(
        f"observation history needs a Discrete or MultiDiscrete action space, got {space}"
    )


def one_hot_actions(action: jax.Array, action_dims: Sequence[int]) -> jax.Array:
    """`(..., A)` float32: one one-hot block per branch of `action` `(..., n_branches)`."""
    action = jnp.asarray(action)
    blocks = [
        jax.nn.one_hot(action[..., i], n, dtype=jnp.float32) for i, n in enumerate(action_dims)
    ]
    return jnp.concatenate(blocks, axis=-1)


class HistoryWrapper(environment.Environment):
    """`env` with `obs_k` observations (the current one included) and `action_k` past actions
    of history; `params` fix the observation space."""

    def __init__(self, env: Any, params: Any, obs_k: int = 1, action_k: int = 0):
        super().__init__()
        if not isinstance(obs_k, int) or isinstance(obs_k, bool) or obs_k < 1:
            raise ValueError(f"obs_k = {obs_k!r}: expected an int >= 1")
        if not isinstance(action_k, int) or isinstance(action_k, bool) or action_k < 0:
            raise ValueError(f"action_k = {action_k!r}: expected an int >= 0")
        self.inner, self.obs_k, self.action_k = env, obs_k, action_k
        self.action_dims = action_dims_of_space(env.action_space(params))
        space = env.observation_space(params)
        self.inner_shape = tuple(space.shape)
        self.image = len(self.inner_shape) == 3
        if len(self.inner_shape) not in (1, 3):
            raise ValueError(
                f"observation history needs vector (D,) or image (H, W, C) "
                f"observations, got shape {self.inner_shape}"
            )
        self.obs_dtype = jnp.dtype(space.dtype)
        self.plane_on = 255 if self.obs_dtype == jnp.uint8 else 1
        self._space = space

    @property
    def default_params(self) -> Any:
        return self.inner.default_params

    @property
    def name(self) -> str:
        return f"History[{self.inner.name}, obs {self.obs_k}, actions {self.action_k}]"

    @property
    def num_actions(self) -> int:
        return self.inner.num_actions

    def action_space(self, params: Any = None) -> Any:
        return self.inner.action_space(params)

    def observation_space(self, params: Any = None) -> spaces.Box:
        a = sum(self.action_dims) * self.action_k
        low, high = (
            np.broadcast_to(np.asarray(self._space.low), self.inner_shape),
            np.broadcast_to(np.asarray(self._space.high), self.inner_shape),
        )
        axis = -1
        zeros = np.zeros(self.inner_shape[:-1] + (a,)) if self.image else np.zeros((a,))
        ones = np.full_like(zeros, self.plane_on)
        low = np.concatenate([low] * self.obs_k + [zeros], axis=axis)
        high = np.concatenate([high] * self.obs_k + [ones], axis=axis)
        return spaces.Box(
            jnp.asarray(low, self.obs_dtype),
            jnp.asarray(high, self.obs_dtype),
            low.shape,
            self.obs_dtype,
        )

    def is_truncated(self, state: HistoryState, params: Any) -> jax.Array:
        return self.inner.is_truncated(state.inner, params)

    def is_terminated(self, state: HistoryState, params: Any) -> jax.Array:
        return self.inner.is_terminated(state.inner, params)

    def get_obs(self, state: HistoryState, params: Any = None, key: Any = None) -> jax.Array:
        """The stacked observation of `state`, observing the inner state afresh."""
        params = self.default_params if params is None else params
        return self._stack(
            state.past_obs, self.inner.get_obs(state.inner, params), state.past_actions
        )

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, HistoryState]:
        obs, inner = self.inner.reset_env(key, params)
        state = self._fresh(inner, obs)
        return self._stack(state.past_obs, obs, state.past_actions), state

    def step_env(
        self, key: jax.Array, state: HistoryState, action: jax.Array, params: Any
    ) -> tuple[jax.Array, HistoryState, jax.Array, jax.Array, dict[str, Any]]:
        obs, inner, reward, terminated, info = self.inner.step_env(key, state.inner, action, params)
        new = self._advance(state, inner, obs, action)
        return self._stack(new.past_obs, obs, new.past_actions), new, reward, terminated, info

    def _fresh(self, inner: Any, obs: jax.Array) -> HistoryState:
        a = sum(self.action_dims)
        return HistoryState(
            inner=inner,
            past_obs=jnp.broadcast_to(obs, (self.obs_k - 1,) + obs.shape).astype(obs.dtype),
            current_obs=obs,
            past_actions=jnp.zeros((self.action_k, a), jnp.float32),
        )

    def _advance(
        self, state: HistoryState, inner: Any, obs: jax.Array, action: jax.Array
    ) -> HistoryState:
        """The state after `action` led to `inner` (observed as `obs`)."""
        past_obs = jnp.concatenate([state.past_obs, state.current_obs[None]])[1:]
        hot = one_hot_actions(jnp.reshape(action, (len(self.action_dims),)), self.action_dims)[None]
        past_actions = jnp.concatenate([state.past_actions, hot])[1:]
        return HistoryState(
            inner=inner, past_obs=past_obs, current_obs=obs, past_actions=past_actions
        )

    def _stack(self, past_obs: jax.Array, obs: jax.Array, past_actions: jax.Array) -> jax.Array:
        frames = jnp.concatenate([past_obs, obs[None]]).astype(self.obs_dtype)  # (k, *shape)
        if self.image:
            h, w, _ = self.inner_shape
            frames = jnp.moveaxis(frames, 0, 2).reshape(h, w, -1)  # oldest first
            planes = jnp.broadcast_to(
                past_actions.reshape(-1) * self.plane_on, (h, w, past_actions.size)
            )
            return jnp.concatenate([frames, planes.astype(self.obs_dtype)], axis=-1)
        acts = (past_actions.reshape(-1) * self.plane_on).astype(self.obs_dtype)
        return jnp.concatenate([frames.reshape(-1), acts])


class LazyHistoryWrapper(HistoryWrapper):
    """A `HistoryWrapper` around a `StateObsEnv`, with its one-observation-per-step `step_lazy`."""

    def step_lazy(
        self, key: jax.Array, state: HistoryState, action: jax.Array, params: Any = None
    ) -> tuple[jax.Array, HistoryState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """`StateObsEnv.step_lazy` through the wrapper; `info["final_state"]` is the wrapper's
        pre-reset state."""
        params = self.default_params if params is None else params
        obs, inner, reward, terminated, truncated, info = self.inner.step_lazy(
            key, state.inner, action, params
        )
        done = jnp.logical_or(terminated, truncated)
        stepped = self._advance(state, inner, obs, action)
        fresh = self._fresh(inner, obs)
        new = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), fresh, stepped)
        final = stepped.replace(inner=info["final_state"])
        info = {**info, "final_state": final}
        return (
            self._stack(new.past_obs, obs, new.past_actions),
            new,
            reward,
            terminated,
            truncated,
            info,
        )


def with_history(env: Any, params: Any, obs_k: int = 1, action_k: int = 0) -> Any:
    """`env` itself without history, else its (`Lazy`)`HistoryWrapper`."""
    if obs_k == 1 and action_k == 0:
        return env
    cls = LazyHistoryWrapper if isinstance(env, StateObsEnv) else HistoryWrapper
    return cls(env, params, obs_k=obs_k, action_k=action_k)


__all__ = [
    "HistoryState",
    "HistoryWrapper",
    "LazyHistoryWrapper",
    "one_hot_actions",
    "with_history",
]
