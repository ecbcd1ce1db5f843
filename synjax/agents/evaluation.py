"""Policy evaluation on its own env states: `n` episodes in parallel, trajectories recorded."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from synjax.agents.networks import ActionDims, action_distribution


@struct.dataclass
class EvalResult:
    """`n` evaluation episodes of at most `T` steps.

    Attributes:
        returns, lengths: (n,) episodic return and length (steps).
        obs: (n, T, *obs_shape) the observation before each step (only if recorded).
        actions: (n, T) or (n, T, k).
        valid: (n, T) bool, steps that belong to the episode.
    """

    returns: jax.Array
    lengths: jax.Array
    obs: jax.Array | None
    actions: jax.Array | None
    valid: jax.Array


def evaluate(
    key: jax.Array,
    logits_fn: Callable[[jax.Array], jax.Array],
    env: Any,
    env_params: Any,
    n_episodes: int,
    max_steps: int,
    action_dims: ActionDims,
    multi: bool,
    greedy: bool,
    record: bool,
) -> EvalResult:
    """Run `n_episodes` fresh episodes of the policy `logits_fn(obs_batch) -> logits`.

    Each episode stops at its first termination or truncation, or after `max_steps` steps.
    """
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n_episodes), env_params
    )
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def one_step(carry, k):
        obs, state, alive, ret, length = carry
        k_act, k_env = jax.random.split(k)
        dist = action_distribution(logits_fn(obs), action_dims, multi)
        action = dist.mode() if greedy else dist.sample(seed=k_act)
        obs2, state2, reward, terminated, truncated, _ = step(
            jax.random.split(k_env, n_episodes), state, action, env_params
        )
        ret = ret + jnp.where(alive, reward, 0.0)
        length = length + alive.astype(jnp.int32)
        out = (obs if record else None, action if record else None, alive)
        alive = alive & ~(terminated | truncated)
        return (obs2, state2, alive, ret, length), out

    init = (
        obs,
        state,
        jnp.ones(n_episodes, bool),
        jnp.zeros(n_episodes),
        jnp.zeros(n_episodes, jnp.int32),
    )
    (_, _, _, ret, length), (o, a, v) = jax.lax.scan(
        one_step, init, jax.random.split(k_run, max_steps)
    )
    swap = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
    return EvalResult(returns=ret, lengths=length, obs=swap(o), actions=swap(a), valid=swap(v))
