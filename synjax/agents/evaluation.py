"""Policy evaluation on its own env states: `n` episodes in parallel, trajectories recorded.

Also the trainer's evaluation of its agent: `EvalProtocol` (the config's episodes, step limit,
greedy flag and slots, on the run's env), the per-seed record `EvalState` (evaluations so far,
the agent's best weights) and `evaluate_agent`, the step the trainer runs at every
`eval_interval` boundary before the synergy's expert step (`synjax.agents.synergy`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from synjax.agents.config import AlgorithmConfig
from synjax.agents.lanes import lane_and, lane_select, lane_where
from synjax.agents.networks import ActionSpec
from synjax.batching import where_any

AGENT_EVAL_METRICS = ("eval_return", "eval_length")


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
    action_spec: ActionSpec,
    greedy: bool | jax.Array,
    record: bool = False,
    episodes_per_slot: int = 1,
) -> EvalResult:
    """Run `n_episodes` fresh episodes of the policy `logits_fn(obs_batch) -> logits`
    (`(n_episodes, action_spec.n_logits)`; actions `action_spec.shape(n_episodes)`).

    With `episodes_per_slot = q > 1` the episodes run in `n_episodes / q` env slots, each
    playing its `q` episodes one after another (`evaluate_in_slots`), so that few steps are
    spent on episodes that already ended; the results are the same episodes' (below).

    Each episode stops at its first termination or truncation, or after `max_steps` steps. The
    loop stops as soon as every episode has ended (a `while_loop`, so short episodes cost
    little; under `vmap` it runs until the last episode of the batch ends). Envs with a
    `step_lazy` observe once per step (`synjax.envs.state_obs`). Step `t` uses the `t`-th key
    of `split(k_run, max_steps)` whatever the loop length, so results do not depend on it.
    `greedy` may be traced (a bool array, scalar or one per episode): then both actions are
    formed and it picks one.
    """
    if episodes_per_slot != 1:
        return evaluate_in_slots(
            key, logits_fn, env, env_params, n_episodes=n_episodes, max_steps=max_steps,
            action_spec=action_spec, greedy=greedy, record=record,
            episodes_per_slot=episodes_per_slot,
        )  # fmt: skip
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n_episodes), env_params
    )
    # Imported here: synjax.envs loads gymnax, which starts the JAX backend, and importing the
    # trainer must not, so that the CLI can still split the CPU into devices.
    from synjax.envs.state_obs import auto_reset_step

    step = jax.vmap(auto_reset_step(env), in_axes=(0, 0, 0, None))
    keys = jax.random.split(k_run, max_steps)
    act_shape = action_spec.shape(n_episodes)

    def one_step(carry):
        t, obs, state, alive, ret, length, rec = carry
        k_act, k_env = jax.random.split(keys[t])
        action = _choose(action_spec.distribution(logits_fn(obs)), greedy, k_act)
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


def _choose(dist: Any, greedy: bool | jax.Array, key: jax.Array) -> jax.Array:
    """The batch's actions: the mode where `greedy` (a Python bool, or a traced flag, scalar
    or one per row), else a sample drawn with `key`."""
    if isinstance(greedy, bool):
        return dist.mode() if greedy else dist.sample(seed=key)
    mode, sample = dist.mode(), dist.sample(seed=key)
    g = jnp.reshape(greedy, jnp.shape(greedy) + (1,) * (mode.ndim - jnp.ndim(greedy)))
    return jnp.where(g, mode, sample)


def evaluate_in_slots(
    key: jax.Array,
    logits_fn: Callable[[jax.Array], jax.Array],
    env: Any,
    env_params: Any,
    *,
    n_episodes: int,
    max_steps: int,
    action_spec: ActionSpec,
    greedy: bool | jax.Array,
    record: bool = False,
    episodes_per_slot: int,
) -> EvalResult:
    """`evaluate`'s episodes in `S = n_episodes / q` slots of `q = episodes_per_slot` episodes.

    Slot `i` plays episodes `i * q .. i * q + q - 1` one after another: when its episode ends
    (termination, the env's time limit or `max_steps` steps) it records it and starts the next
    from a fresh reset, and after its `q`-th it idles. The loop runs until every slot has
    played its `q` episodes, so it computes `S` env steps per iteration for about the longest
    slot's total length, instead of `n_episodes` steps per iteration for the longest episode.

    Why the distribution stays the same: every slot plays a fixed number of episodes (not as
    many as fit in some budget, which would favour short ones), each from its own fresh reset,
    so the `n_episodes` episodes are independent draws of the same policy's episodes, as in
    `evaluate`. Episode `e` starts from the reset `evaluate` gives it (the same reset key), so
    with greedy actions and deterministic dynamics each episode is the one `evaluate` plays;
    sampled actions draw other keys. `greedy` may be a per-episode array, as in `evaluate`.
    The result has `evaluate`'s layout (episode `e` in row `e`).
    """
    q = int(episodes_per_slot)
    if q < 1 or n_episodes % q:
        raise ValueError(f"episodes_per_slot = {episodes_per_slot!r}: expected a positive "
                         f"divisor of n_episodes = {n_episodes}")  # fmt: skip
    n_slots = n_episodes // q
    slot_ids = jnp.arange(n_slots)
    k_reset, k_run = jax.random.split(key)
    reset_keys = jax.random.split(k_reset, n_episodes)  # episode e's reset, as in evaluate
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(reset_keys[slot_ids * q], env_params)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    truncated_at = jax.vmap(env.is_truncated, in_axes=(0, None))
    per_episode = not isinstance(greedy, bool) and jnp.ndim(greedy) > 0
    greedy_of = (lambda e: greedy[e]) if per_episode else (lambda e: greedy)
    act_shape = action_spec.shape(n_episodes)

    def one_step(carry):
        t, obs, state, played, length, ret, out, rec = carry
        active = played < q  # the slot is playing episode slot * q + played
        episode = jnp.where(active, slot_ids * q + played, n_episodes)  # n_episodes: dropped
        k_act, k_env = jax.random.split(jax.random.fold_in(k_run, t))
        dist = action_spec.distribution(logits_fn(obs))
        action = _choose(dist, greedy_of(jnp.minimum(episode, n_episodes - 1)), k_act)
        o_buf, a_buf, v_buf = rec
        if record:
            o_buf = o_buf.at[episode, length].set(obs, mode="drop")
            a_buf = a_buf.at[episode, length].set(action.astype(a_buf.dtype), mode="drop")
        v_buf = v_buf.at[episode, length].set(True, mode="drop")
        obs2, state2, reward, terminated, _ = step(
            jax.random.split(k_env, n_slots), state, action, env_params
        )
        ret = ret + jnp.where(active, reward, 0.0)
        length = length + active.astype(jnp.int32)
        ended = active & (terminated | truncated_at(state2, env_params) | (length >= max_steps))
        ends_at = jnp.where(ended, episode, n_episodes)
        out_ret, out_len = out
        out = (out_ret.at[ends_at].set(ret, mode="drop"), out_len.at[ends_at].set(length, mode="drop"))
        played = played + ended.astype(jnp.int32)
        restart = ended & (played < q)

        # The next episode's reset where a slot restarts: computed only when some slot (of
        # any lane, under the trainer's vmaps) restarts (`where_any`).
        nxt = jnp.minimum(slot_ids * q + played, n_episodes - 1)
        obs2, state2 = jax.vmap(lambda r, old, k: where_any(env.reset, r, old, k, env_params))(
            restart, (obs2, state2), reset_keys[nxt])
        length = jnp.where(ended, 0, length)
        ret = jnp.where(ended, 0.0, ret)
        return t + 1, obs2, state2, played, length, ret, out, (o_buf, a_buf, v_buf)

    rec = (
        jnp.zeros((n_episodes, max_steps, *obs.shape[1:]), obs.dtype) if record else None,
        jnp.zeros((n_episodes, max_steps, *act_shape[1:]), jnp.int32) if record else None,
        jnp.zeros((n_episodes, max_steps), bool),
    )
    init = (
        jnp.int32(0), obs, state, jnp.zeros(n_slots, jnp.int32), jnp.zeros(n_slots, jnp.int32),
        jnp.zeros(n_slots), (jnp.zeros(n_episodes), jnp.zeros(n_episodes, jnp.int32)), rec,
    )  # fmt: skip
    carry = jax.lax.while_loop(lambda c: jnp.any(c[3] < q), one_step, init)
    (ret, length), (o, a, v) = carry[6], carry[7]
    return EvalResult(returns=ret, lengths=length, obs=o, actions=a, valid=v)


def evaluate_policies(
    key: jax.Array,
    groups: Sequence[tuple[Callable[[Any, jax.Array], jax.Array], Any]],
    env: Any,
    env_params: Any,
    *,
    n_episodes: int,
    max_steps: int,
    action_spec: ActionSpec,
    episodes_per_slot: int = 1,
) -> list[jax.Array]:
    """Many policies, each on `n_episodes` fresh episodes with sampled and with greedy actions,
    as one `evaluate` over all their episodes side by side (`episodes_per_slot`, a divisor of
    `n_episodes`: as in `evaluate`).

    `groups` holds `(apply, params)` pairs, one per network kind: `apply(p, obs_batch) ->
    logits` and `params` a stack of `P_g` parameter sets (a leading axis). The episodes are laid
    out group by group, policy by policy, sampled then greedy, and each policy's network sees
    only its own episodes' observations. Returns one `(P_g, 2, n_episodes)` array per group:
    `[:, 0]` sampled, `[:, 1]` greedy. Every episode draws its own reset and action keys from
    `key`, so the returns are independent episodes of each policy, as if evaluated alone. One
    loop (rather than a vmap over policies and modes, which compiles several times slower)."""
    if n_episodes % episodes_per_slot:
        raise ValueError(f"episodes_per_slot = {episodes_per_slot!r}: expected a divisor of "
                         f"n_episodes = {n_episodes}")  # fmt: skip
    sizes = [jax.tree.leaves(params)[0].shape[0] for _, params in groups]
    per_policy = 2 * n_episodes
    total = sum(sizes) * per_policy
    greedy = jnp.tile(jnp.repeat(jnp.array([False, True]), n_episodes), sum(sizes))
    rows = per_policy // episodes_per_slot  # a policy's rows of the batch (its slots)

    def logits_fn(obs: jax.Array) -> jax.Array:
        out, start = [], 0
        for (apply, params), n_p in zip(groups, sizes, strict=True):
            o = obs[start : start + n_p * rows].reshape(n_p, rows, *obs.shape[1:])
            logits = jax.vmap(apply)(params, o)
            out.append(logits.reshape(n_p * rows, *logits.shape[2:]))
            start += n_p * rows
        return jnp.concatenate(out)

    def run(k):
        return evaluate(k, logits_fn, env, env_params, n_episodes=total, max_steps=max_steps,
                        action_spec=action_spec, greedy=greedy,
                        episodes_per_slot=episodes_per_slot).returns  # fmt: skip

    returns = jax.jit(run)(key)
    bounds = np.cumsum([0, *sizes]) * per_policy
    return [
        returns[a:b].reshape(n_p, 2, n_episodes)
        for a, b, n_p in zip(bounds[:-1], bounds[1:], sizes, strict=True)
    ]


@dataclass(frozen=True)
class EvalProtocol:
    """How the trainer evaluates a policy during training: `n_episodes` fresh episodes of at
    most `max_steps` steps on the run's own env, greedy or sampled, in slots of
    `episodes_per_slot` episodes (`evaluate`). The agent and the expert use the same one."""

    env: Any
    env_params: Any
    n_episodes: int
    max_steps: int
    action_spec: ActionSpec
    greedy: bool
    episodes_per_slot: int

    @classmethod
    def of(
        cls, config: AlgorithmConfig, env: Any, env_params: Any, action_spec: ActionSpec
    ) -> EvalProtocol:  # fmt: skip
        """The protocol of `config` (`n_eval_episodes`, `eval_max_steps` or the env's own
        episode limit, `eval_greedy`, `eval_episodes_per_slot`)."""
        return cls(
            env=env, env_params=env_params, n_episodes=config.n_eval_episodes,
            max_steps=config.eval_max_steps or int(env_params.max_steps_in_episode),
            action_spec=action_spec, greedy=config.eval_greedy,
            episodes_per_slot=config.eval_episodes_per_slot,
        )  # fmt: skip

    def __call__(
        self, key: jax.Array, logits_fn: Callable[[jax.Array], jax.Array], *, record: bool = False
    ) -> EvalResult:  # fmt: skip
        """`evaluate` of the policy `logits_fn(obs_batch) -> logits` under this protocol."""
        return evaluate(
            key, logits_fn, self.env, self.env_params, n_episodes=self.n_episodes,
            max_steps=self.max_steps, action_spec=self.action_spec, greedy=self.greedy,
            record=record, episodes_per_slot=self.episodes_per_slot,
        )  # fmt: skip


@struct.dataclass
class EvalState:
    """The trainer's evaluations of one seed: how many so far, and the agent's best weights
    (its parameters at the evaluation with the highest mean return; -inf before the first)."""

    best_agent_params: Any
    best_agent_return: jax.Array  # float32
    n_evals: jax.Array  # int32

    @classmethod
    def initial(cls, agent_params: Any) -> EvalState:
        return cls(best_agent_params=agent_params, best_agent_return=jnp.float32(-jnp.inf),
                   n_evals=jnp.int32(0))  # fmt: skip


def evaluate_agent(
    protocol: EvalProtocol,
    state: EvalState,
    logits_fn: Callable[[jax.Array], jax.Array],
    agent_params: Any,
    *,
    key: jax.Array,
    on: bool | jax.Array,
    record: bool,
) -> tuple[EvalState, EvalResult, dict[str, jax.Array]]:
    """One evaluation of the agent `logits_fn` (its parameters `agent_params`) in lanes whose
    switch `on` is set (lanes that train PPO): its episodes (`record`: with the trajectories,
    which the synergy's dataset may grow from), the best weights kept, and the metrics
    `eval_return`, `eval_length` (means over the episodes; NaN in the other lanes)."""
    nan = jnp.float32(jnp.nan)
    res = protocol(key, logits_fn, record=record)
    mean = res.returns.mean()
    better = lane_and(on, mean > state.best_agent_return)
    state = state.replace(
        best_agent_return=jnp.where(better, mean, state.best_agent_return),
        best_agent_params=lane_select(better, agent_params, state.best_agent_params),
    )
    metrics = {"eval_return": lane_where(on, mean, nan),
               "eval_length": lane_where(on, res.lengths.mean(), nan)}  # fmt: skip
    return state, res, metrics
