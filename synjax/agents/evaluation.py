"""Policy evaluation on its own env states: `n` episodes in parallel, trajectories recorded."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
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
    *,
    n_episodes: int,
    max_steps: int,
    action_dims: ActionDims,
    multi: bool,
    greedy: bool | jax.Array,
    record: bool = False,
) -> EvalResult:
    """Run `n_episodes` fresh episodes of the policy `logits_fn(obs_batch) -> logits`.

    Each episode stops at its first termination or truncation, or after `max_steps` steps. The
    loop stops as soon as every episode has ended (a `while_loop`, so short episodes cost
    little; under `vmap` it runs until the last episode of the batch ends). Envs with a
    `step_lazy` observe once per step (`synjax.envs.state_obs`). Step `t` uses the `t`-th key
    of `split(k_run, max_steps)` whatever the loop length, so results do not depend on it.
    `greedy` may be traced (a bool array, scalar or one per episode): then both actions are
    formed and it picks one.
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
            mode, sample = dist.mode(), dist.sample(seed=k_act)
            g = greedy.reshape(greedy.shape + (1,) * (mode.ndim - greedy.ndim))
            action = jnp.where(g, mode, sample)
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
    groups: Sequence[tuple[Callable[[Any, jax.Array], jax.Array], Any]],
    env: Any,
    env_params: Any,
    n_episodes: int,
    max_steps: int,
    action_dims: ActionDims,
    multi: bool,
) -> list[jax.Array]:
    """Many policies, each on `n_episodes` fresh episodes with sampled and with greedy actions,
    as one `evaluate` over all their episodes side by side.

    `groups` holds `(apply, params)` pairs, one per network kind: `apply(p, obs_batch) ->
    logits` and `params` a stack of `P_g` parameter sets (a leading axis). The episodes are laid
    out group by group, policy by policy, sampled then greedy, and each policy's network sees
    only its own episodes' observations. Returns one `(P_g, 2, n_episodes)` array per group:
    `[:, 0]` sampled, `[:, 1]` greedy. Every episode draws its own reset and action keys from
    `key`, so the returns are independent episodes of each policy, as if evaluated alone. One
    loop (rather than a vmap over policies and modes, which compiles several times slower)."""
    sizes = [jax.tree.leaves(params)[0].shape[0] for _, params in groups]
    per_policy = 2 * n_episodes
    total = sum(sizes) * per_policy
    greedy = jnp.tile(jnp.repeat(jnp.array([False, True]), n_episodes), sum(sizes))

    def logits_fn(obs: jax.Array) -> jax.Array:
        out, start = [], 0
        for (apply, params), n_p in zip(groups, sizes, strict=True):
            o = obs[start : start + n_p * per_policy].reshape(n_p, per_policy, *obs.shape[1:])
            logits = jax.vmap(apply)(params, o)
            out.append(logits.reshape(n_p * per_policy, *logits.shape[2:]))
            start += n_p * per_policy
        return jnp.concatenate(out)

    def run(k):
        return evaluate(k, logits_fn, env, env_params, n_episodes=total, max_steps=max_steps,
                        action_dims=action_dims, multi=multi, greedy=greedy).returns  # fmt: skip

    returns = jax.jit(run)(key)
    bounds = np.cumsum([0, *sizes]) * per_policy
    return [
        returns[a:b].reshape(n_p, 2, n_episodes)
        for a, b, n_p in zip(bounds[:-1], bounds[1:], sizes, strict=True)
    ]
