"""Observation history: a gymnax env whose observation also holds the last k observations and
the last m actions.

A 5 x 5 CliffCircular window or one camera frame does not tell a memoryless policy where it
came from; the history makes the task closer to Markovian. `with_history(env, params,
obs_k=k, action_k=m)` wraps any synjax env (every observation mode: `state`, `rgb`, `latent`):

* vector observations `(D,)` become `(k * D + m * A,)`: `[o_{t-k+1}, ..., o_t,
  onehot(a_{t-m}), ..., onehot(a_{t-1})]`, with `A = sum(action_dims)` (one one-hot block per
  action branch);
* image observations `(H, W, C)` become `(H, W, k * C + m * A)`: the frames on the channel
  axis, oldest first, then one constant plane per one-hot entry of the past actions (the
  image's maximum, 255 for uint8, where the entry is 1, else 0).

At a reset the observation history is the first observation repeated and the action history
all zeros ("no action yet"); `synjax.data.history.stack_history` builds exactly these
observations from recorded episodes (demonstrations), so an expert trained on them sees what
the wrapped env shows.

The wrapper's params are the inner env's. It auto-resets through gymnax's `step`; around an
inner `StateObsEnv` it also has `step_lazy` (one inner observation per step, see
`synjax.envs.state_obs`): its state caches the current inner observation, and `get_obs`
re-observes the inner state, so a final state kept by `step_lazy` observes correctly.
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
    past_obs: jax.Array  # (k - 1, *obs_shape) the observations before the current one, oldest first
    current_obs: (
        jax.Array
    )  # (*obs_shape,) the inner observation of `inner` (a cache, see module doc)
    past_actions: jax.Array  # (m, A) float32 one-hot of the last m actions, oldest first

    @property
    def time(self) -> jax.Array:
        """The inner state's step count (gymnax's `EnvState.time`)."""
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
    """`env` with `obs_k` observations and `action_k` actions of history (module docstring).

    Args:
        env: the inner gymnax env (a synjax env).
        params: its params (they fix the observation space).
        obs_k: observations in the history, the current one included (>= 1).
        action_k: past actions in the history (>= 0).
    """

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

    # -- gymnax interface ---------------------------------------------------------------------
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
        """The stacked observation of `state` (observes the inner state afresh)."""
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

    # -- pieces ---------------------------------------------------------------------------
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
            frames = jnp.moveaxis(frames, 0, 2).reshape(h, w, -1)  # oldest frame's channels first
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
        """gymnax's auto-resetting `step` with one inner observation per step
        (`StateObsEnv.step_lazy`); `info["final_state"]` is the wrapper's pre-reset state."""
        params = self.default_params if params is None else params
        obs, inner, reward, terminated, truncated, info = self.inner.step_lazy(
            key, state.inner, action, params
        )
        done = jnp.logical_or(terminated, truncated)
        # `obs` observes the next inner state: the reset one where the episode ended.
        stepped = self._advance(state, inner, obs, action)
        fresh = self._fresh(inner, obs)
        new = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), fresh, stepped)
        # The final state: its history advanced, its own inner state (observed by get_obs).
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
    """`env` itself when there is no history (`obs_k == 1`, `action_k == 0`), else its
    `HistoryWrapper` (`LazyHistoryWrapper` around a `StateObsEnv`)."""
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
