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
    greedy: bool | jax.Array,
    record: bool,
) -> EvalResult:
    """Run `n_episodes` fresh episodes of the policy `logits_fn(obs_batch) -> logits`.

    Each episode stops at its first termination or truncation, or after `max_steps` steps. The
    loop stops as soon as every episode has ended (a `while_loop`, so short episodes cost
    little; under `vmap` it runs until the last episode of the batch ends). Envs with a
    `step_lazy` observe once per step (`synjax.envs.state_obs`). Step `t` uses the `t`-th key
    of `split(k_run, max_steps)` whatever the loop length, so results do not depend on it.
    `greedy` may be traced (a bool array): then both actions are formed and it picks one.
    """
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n_episodes), env_params
    )
    # Imported here: synjax.envs loads gymnax, which starts the JAX backend, and importing the
    # trainer must not, so that the CLI can still split the CPU into devices.
    from synjax.envs.state_obs import auto_reset_step

    step = jax.vmap(auto_reset_step(env), in_axes=(0, 0, 0, None))
    keys = jax.random.split(k_run, max_steps)
    act_shape = (n_episodes,) if not multi else (n_episodes, len(action_dims))

    def one_step(carry):
        t, obs, state, alive, ret, length, rec = carry
        k_act, k_env = jax.random.split(keys[t])
        dist = action_distribution(logits_fn(obs), action_dims, multi)
        if isinstance(greedy, bool):
            action = dist.mode() if greedy else dist.sample(seed=k_act)
        else:
            action = jnp.where(greedy, dist.mode(), dist.sample(seed=k_act))
        obs2, state2, reward, terminated, truncated, _ = step(
            jax.random.split(k_env, n_episodes), state, action, env_params
        )
        ret = ret + jnp.where(alive, reward, 0.0)
        length = length + alive.astype(jnp.int32)
        o_buf, a_buf, v_buf = rec
        if record:
            o_buf = o_buf.at[t].set(obs)
            a_buf = a_buf.at[t].set(action.astype(a_buf.dtype))
        v_buf = v_buf.at[t].set(alive)
        alive = alive & ~(terminated | truncated)
        return t + 1, obs2, state2, alive, ret, length, (o_buf, a_buf, v_buf)

    def running(carry):
        t, alive = carry[0], carry[3]
        return (t < max_steps) & jnp.any(alive)

    rec = (
        jnp.zeros((max_steps, *obs.shape), obs.dtype) if record else None,
        jnp.zeros((max_steps, *act_shape), jnp.int32) if record else None,
        jnp.zeros((max_steps, n_episodes), bool),
    )
    init = (
        jnp.int32(0),
        obs,
        state,
        jnp.ones(n_episodes, bool),
        jnp.zeros(n_episodes),
        jnp.zeros(n_episodes, jnp.int32),
        rec,
    )
    *_, ret, length, (o, a, v) = jax.lax.while_loop(running, one_step, init)
    swap = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
    return EvalResult(returns=ret, lengths=length, obs=swap(o), actions=swap(a), valid=swap(v))


def evaluate_policies(
    key: jax.Array,
    apply: Callable[[Any, jax.Array], jax.Array],
    params: Any,
    env: Any,
    env_params: Any,
    n_episodes: int,
    max_steps: int,
    action_dims: ActionDims,
    multi: bool,
) -> jax.Array:
    """Returns `(P, 2, n_episodes)` of `P` policies of one network, stacked in `params` (a
    leading axis), each evaluated on `n_episodes` fresh episodes with sampled (`[:, 0]`) and
    greedy (`[:, 1]`) actions: one vmapped program. Policy p, mode m uses the key
    `fold_in(fold_in(key, p), m)`."""
    n_policies = jax.tree.leaves(params)[0].shape[0]

    def one(p, k, greedy):
        res = evaluate(k, lambda o: apply(p, o), env, env_params, n_episodes, max_steps,
                       action_dims, multi, greedy, False)  # fmt: skip
        return res.returns

    keys = jax.vmap(lambda i: jax.vmap(lambda m: jax.random.fold_in(jax.random.fold_in(key, i), m))(
        jnp.arange(2)))(jnp.arange(n_policies))  # fmt: skip
    modes = jnp.array([False, True])
    return jax.jit(jax.vmap(lambda p, ks: jax.vmap(lambda k, g: one(p, k, g))(ks, modes)))(
        params, keys
    )
