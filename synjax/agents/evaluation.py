"""Policy evaluation on its own env states: fresh episodes, trajectories recorded.

`evaluate` plays one policy's episodes side by side; `evaluate_pool` plays many policies'
episodes in a pool of env slots that take the next unplayed episode when theirs ends. The
trainer's side: `EvalProtocol`, `EvalState`, `record_agent_evaluation` (docs/configuration.md).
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
from synjax.data.buffer import env_state_river
from synjax.registry import evaluation_params

AGENT_EVAL_METRICS = ("eval_return", "eval_length")
# `(apply, params)` per network kind: `apply(p, obs_batch) -> logits`, params stacked per policy.
PolicyGroups = Sequence[tuple[Callable[[Any, jax.Array], jax.Array], Any]]


@struct.dataclass
class EvalResult:
    """`n` episodes of at most `T` steps: `returns`, `lengths` (n,); `obs` (n, T, ...) and
    `actions` (n, T[, k]) where recorded, and `river` (n,) int32 where the env state has one
    (a bank's: the river each episode flew); `valid` (n, T) bool; `iterations` int32 loop
    steps."""

    returns: jax.Array
    lengths: jax.Array
    obs: jax.Array | None
    actions: jax.Array | None
    valid: jax.Array
    iterations: jax.Array | None = None
    river: jax.Array | None = None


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
    """`n_episodes` fresh episodes of `logits_fn(obs_batch) -> (n_episodes, n_logits)`, each
    to its end or `max_steps`; `greedy` may be traced (scalar or per episode). Step `t` uses
    key `t` of `split(k_run, max_steps)`, whatever the loop's length."""
    if episodes_per_slot != 1:
        return evaluate_in_slots(
            key,
            logits_fn,
            env,
            env_params,
            n_episodes=n_episodes,
            max_steps=max_steps,
            action_spec=action_spec,
            greedy=greedy,
            record=record,
            episodes_per_slot=episodes_per_slot,
        )
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n_episodes), env_params
    )
    # Imported here: gymnax starts the JAX backend, which the CLI must still split into devices.
    from synjax.envs.state_obs import auto_reset_step

    step = jax.vmap(auto_reset_step(env), in_axes=(0, 0, 0, None))
    keys = jax.random.split(k_run, max_steps)
    act_shape = action_spec.shape(n_episodes)

    def one_step(carry):
        t, obs, state, alive, ret, length, rec = carry
        k_act, k_env = jax.random.split(keys[t])
        dist = action_spec.distribution(logits_fn(obs))
        action = _choose(dist, greedy, lambda: dist.sample(seed=k_act))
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
    t, *_, ret, length, (o, a, v) = jax.lax.while_loop(running, one_step, init)
    swap = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
    return EvalResult(
        returns=ret, lengths=length, obs=swap(o), actions=swap(a), valid=swap(v), iterations=t
    )


def _choose(dist: Any, greedy: bool | jax.Array, sample: Callable[[], jax.Array]) -> jax.Array:
    """The mode where `greedy` (bool, or traced scalar / per row), else `sample()`."""
    if isinstance(greedy, bool):
        return dist.mode() if greedy else sample()
    mode = dist.mode()
    g = jnp.reshape(greedy, jnp.shape(greedy) + (1,) * (mode.ndim - jnp.ndim(greedy)))
    return jnp.where(g, mode, sample())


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
    """`evaluate`'s episodes (same resets, same layout) in `n_episodes / episodes_per_slot`
    slots: `evaluate_pool` with one policy."""
    per_episode = not isinstance(greedy, bool) and jnp.ndim(greedy) > 0
    res = evaluate_pool(
        key[None],
        [(lambda _, obs: logits_fn(obs), jnp.zeros((1,)))],
        env,
        env_params,
        n_episodes=n_episodes,
        max_steps=max_steps,
        action_spec=action_spec,
        greedy=jnp.asarray(greedy)[None] if per_episode else greedy,
        n_slots=pool_slots(1, n_episodes, episodes_per_slot),
        record=1 if record else 0,
    )
    return jax.tree.map(lambda x: x[0], res.replace(iterations=None)).replace(
        iterations=res.iterations
    )


def pool_slots(n_policies: int, n_episodes: int, episodes_per_slot: int) -> int:
    """Slots for `n_policies x n_episodes` episodes at `episodes_per_slot` per slot."""
    q = int(episodes_per_slot)
    if q < 1 or n_episodes % q:
        raise ValueError(
            f"episodes_per_slot = {episodes_per_slot!r}: expected a positive "
            f"divisor of n_episodes = {n_episodes}"
        )
    return n_policies * n_episodes // q


def _observes_states(env: Any) -> bool:
    """Whether an env slot holds the env state alone (an env with `transition` and
    `reset_state`, observed once per step), not `(state, obs)`."""
    return hasattr(env, "transition") and hasattr(env, "reset_state")


def _slot_env(env: Any, env_params: Any):
    """`(start, advance, observe, truncated)` of one env slot; envs with `transition` and
    `reset_state` observe once per step, others carry `(state, obs)` (`_observes_states`)."""
    if _observes_states(env):

        def advance(k, s, a):
            s2, reward, terminated, _ = env.transition(k, s, a, env_params)
            return s2, reward, terminated

        return (
            lambda k: env.reset_state(k, env_params),
            advance,
            lambda s: env.get_obs(s, env_params),
            lambda s: env.is_truncated(s, env_params),
        )

    def start(k):
        obs, state = env.reset_env(k, env_params)
        return state, obs

    def advance(k, s, a):
        obs, state, reward, terminated, _ = env.step_env(k, s[0], a, env_params)
        return (state, obs), reward, terminated

    return start, advance, lambda s: s[1], lambda s: env.is_truncated(s[0], env_params)


def evaluate_pool(
    keys: jax.Array,
    groups: PolicyGroups,
    env: Any,
    env_params: Any,
    *,
    n_episodes: int,
    max_steps: int,
    action_spec: ActionSpec,
    greedy: bool | jax.Array,
    n_slots: int,
    play: jax.Array | None = None,
    record: int = 0,
) -> EvalResult:
    """`n_episodes` fresh episodes of each of `P` policies in `n_slots` env slots sharing one
    queue: a slot whose episode ends starts the next unplayed one, of any policy.

    `keys` `(P, 2)`; `groups` laid out group by group (`P = sum P_g`); `greedy` a bool, `(P,)`
    or `(P, n_episodes)`; `play` `(P,)` the policies played (others report 0); the first
    `record` policies' trajectories are recorded (with their rivers, where the env state has
    one: `synjax.data.buffer.env_state_river`). Returns an `EvalResult` with leading axes
    `(P, n_episodes)`. Episode `i` of policy `p` draws only from `split(keys[p])` by `i` and
    its step, so which slot plays it changes nothing.
    """
    sizes = [jax.tree.leaves(params)[0].shape[0] for _, params in groups]
    n_pol = sum(sizes)
    if jnp.shape(keys)[0] != n_pol:
        raise ValueError(f"keys of shape {jnp.shape(keys)}: expected one per policy ({n_pol})")
    if n_slots < 1:
        raise ValueError(f"n_slots = {n_slots!r}: expected a positive count")
    n_ep = n_pol * n_episodes  # episode e = policy e // n_episodes, its episode e % n_episodes
    k_reset, k_run = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
    per_episode_keys = (
        lambda k: jax.vmap(lambda ki: jax.random.split(ki, n_episodes))(k).reshape(  # noqa: E731
            (n_ep,) + k.shape[1:]
        )
    )
    reset_keys, run_keys = per_episode_keys(k_reset), per_episode_keys(k_run)
    policy_of = np.repeat(np.arange(n_pol), n_episodes)
    group_of = np.repeat(np.arange(len(groups)), sizes)[policy_of]
    offsets = np.cumsum([0, *sizes])[:-1]
    if isinstance(greedy, bool):
        greedy_of = lambda e: greedy  # noqa: E731
    else:
        g = jnp.asarray(greedy, bool)
        g = g[:, None] if g.ndim == 1 else g  # per policy: every episode of it
        g = jnp.broadcast_to(g, (n_pol, n_episodes)).reshape(-1)
        greedy_of = lambda e: g[e]  # noqa: E731
    played = (
        jnp.ones(n_ep, bool) if play is None else jnp.repeat(jnp.asarray(play, bool), n_episodes)
    )
    # A slot per episode: slot e plays episode e, each network on its own block of slots.
    fixed = n_slots >= n_ep
    order = jnp.arange(n_ep) if fixed else jnp.argsort(~played, stable=True)
    queued = jnp.concatenate([played[order], jnp.zeros(max(n_slots - n_ep, 0) + 1, bool)])
    n_rec = int(record) * n_episodes
    start1, advance, observe, truncated_at = _slot_env(env, env_params)
    lazy = _observes_states(env)
    river_of = lambda s: env_state_river(s if lazy else s[0])  # noqa: E731
    start, advance = jax.vmap(start1), jax.vmap(advance)
    observe, truncated_at = jax.vmap(observe), jax.vmap(truncated_at)
    spec = action_spec
    slots = jnp.arange(n_slots, dtype=jnp.int32)

    def episode_at(pos):  # clipped when idle
        return order[jnp.minimum(pos, n_ep - 1)]

    def group_logits(apply, params, n_p, off, e, obs):
        if n_p == 1:
            return apply(jax.tree.map(lambda x: x[0], params), obs)
        local = jnp.clip(jnp.asarray(policy_of)[e] - off, 0, n_p - 1)  # each slot's own
        mine = jax.tree.map(lambda x: x[local], params)
        return jax.vmap(lambda p, o: apply(p, o[None])[0])(mine, obs)

    def logits_of(e, obs):
        if fixed:  # no per-slot parameters
            blocks, start = [], 0
            for (apply, params), n_p in zip(groups, sizes, strict=True):
                o = obs[start : start + n_p * n_episodes].reshape(n_p, n_episodes, *obs.shape[1:])
                lg = jax.vmap(apply)(params, o)
                blocks.append(lg.reshape(n_p * n_episodes, *lg.shape[2:]))
                start += n_p * n_episodes
            return jnp.concatenate(
                blocks
                + (
                    [jnp.zeros((n_slots - n_ep, *blocks[0].shape[1:]), blocks[0].dtype)]
                    if n_slots > n_ep
                    else []
                )
            )
        out = None
        for gi, ((apply, params), n_p, off) in enumerate(zip(groups, sizes, offsets, strict=True)):
            logits = group_logits(apply, params, n_p, off, e, obs)
            mine = (jnp.asarray(group_of)[e] == gi)[:, None]
            out = logits if out is None else jnp.where(mine, logits, out)
        return out

    def one_step(carry):
        pos, nxt, state, obs, length, ret, out, rec, it = carry
        active = queued[jnp.minimum(pos, n_ep)]
        e = episode_at(pos)
        k_act, k_env = jnp.moveaxis(
            jax.vmap(lambda k, t: jax.random.split(jax.random.fold_in(k, t)))(run_keys[e], length),
            1,
            0,
        )
        logits = logits_of(e, obs)
        action = _choose(
            spec.distribution(logits),
            greedy_of(e),
            lambda: jax.vmap(  # each slot's key
                lambda lg, k: spec.distribution(lg).sample(seed=k)
            )(logits, k_act),
        )
        row = jnp.where(active, e, n_ep)  # n_ep: dropped
        if n_rec:
            o_buf, a_buf, r_buf = rec
            rrow = jnp.where(row < n_rec, row, n_rec)
            rec = (
                o_buf.at[rrow, length].set(obs, mode="drop"),
                a_buf.at[rrow, length].set(action.astype(a_buf.dtype), mode="drop"),
                None if r_buf is None else r_buf.at[rrow].set(river_of(state), mode="drop"),
            )
        state2, reward, terminated = advance(k_env, state, action)
        ret = ret + jnp.where(active, reward, 0.0)
        length = length + active.astype(jnp.int32)
        ended = active & (terminated | truncated_at(state2) | (length >= max_steps))
        if not fixed:  # (fixed: the slots' own totals are the results)
            ends_at = jnp.where(ended, e, n_ep)
            out = (
                out[0].at[ends_at].set(ret, mode="drop"),
                out[1].at[ends_at].set(length, mode="drop"),
            )
        pos = jnp.where(ended, nxt + jnp.cumsum(ended) - 1, pos)
        nxt = nxt + ended.sum(dtype=jnp.int32)
        # `where_any`: start states computed only when some slot restarts, also under vmap.
        restart = ended & queued[jnp.minimum(pos, n_ep)]
        state2 = jax.vmap(lambda r, old, k: where_any(start1, r, old, k))(
            restart, state2, reset_keys[episode_at(pos)]
        )
        length = jnp.where(restart, 0, length)
        ret = jnp.where(restart, 0.0, ret)
        return pos, nxt, state2, observe(state2), length, ret, out, rec, it + 1

    state = start(reset_keys[episode_at(slots)])
    obs = observe(state)
    has_river = river_of(state) is not None
    rec = (
        (
            jnp.zeros((n_rec, max_steps, *obs.shape[1:]), obs.dtype),
            jnp.zeros((n_rec, max_steps, *spec.shape(1)[1:]), jnp.int32),
            jnp.zeros((n_rec,), jnp.int32) if has_river else None,
        )
        if n_rec
        else None
    )
    init = (
        slots,
        jnp.int32(n_slots),
        state,
        obs,
        jnp.zeros(n_slots, jnp.int32),
        jnp.zeros(n_slots),
        (jnp.zeros(n_ep), jnp.zeros(n_ep, jnp.int32)),
        rec,
        jnp.int32(0),
    )
    carry = jax.lax.while_loop(lambda c: jnp.any(queued[jnp.minimum(c[0], n_ep)]), one_step, init)
    ret, length = (carry[5][:n_ep], carry[4][:n_ep]) if fixed else carry[6]
    o, a, r = carry[7] if n_rec else (None, None, None)
    v = jnp.arange(max_steps)[None, :] < length[:, None]
    per_policy = lambda x: None if x is None else x.reshape(-1, n_episodes, *x.shape[1:])  # noqa: E731
    return EvalResult(
        returns=per_policy(ret),
        lengths=per_policy(length),
        obs=per_policy(o),
        actions=per_policy(a),
        valid=per_policy(v),
        iterations=carry[8],
        river=per_policy(r),
    )


def episode_states(
    key: jax.Array,
    apply: Callable[[Any, jax.Array], jax.Array],
    params: Any,
    env: Any,
    env_params: Any,
    *,
    n_episodes: int,
    episode: int,
    max_steps: int,
    action_spec: ActionSpec,
    greedy: bool,
) -> tuple[Any, jax.Array, jax.Array]:
    """Episode `episode` of `evaluate_pool(key[None], [(apply, params[None])], ...)` played
    again on its own keys, its env states kept (to render it): `(states, length, return)`,
    `states` stacked over `max_steps + 1`, the first `length + 1` the episode's (its start,
    then one after each step; the rest repeat its last)."""
    start, advance, observe, truncated_at = _slot_env(env, env_params)
    lazy = _observes_states(env)
    k_reset, k_run = jax.random.split(key)
    k_start = jax.random.split(k_reset, n_episodes)[episode]
    k_episode = jax.random.split(k_run, n_episodes)[episode]

    def one_step(carry, t):
        state, alive, ret = carry
        k_act, k_env = jax.random.split(jax.random.fold_in(k_episode, t))
        dist = action_spec.distribution(apply(params, observe(state)[None])[0])
        action = _choose(dist, greedy, lambda: dist.sample(seed=k_act))
        state2, reward, terminated = advance(k_env, state, action)
        ended = terminated | truncated_at(state2) | (t + 1 >= max_steps)
        state2 = jax.tree.map(lambda new, old: jnp.where(alive, new, old), state2, state)
        ret = ret + jnp.where(alive, reward, 0.0)
        return (state2, alive & ~ended, ret), (state2, alive)

    first = start(k_start)
    init = (first, jnp.bool_(True), jnp.float32(0.0))
    (_, _, ret), (states, alive) = jax.lax.scan(one_step, init, jnp.arange(max_steps))
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, states)
    return (states if lazy else states[0]), alive.sum(dtype=jnp.int32), ret


def evaluate_policies(
    key: jax.Array,
    groups: PolicyGroups,
    env: Any,
    env_params: Any,
    *,
    n_episodes: int,
    max_steps: int,
    action_spec: ActionSpec,
    episodes_per_slot: int = 1,
) -> list[jax.Array]:
    """Returns of `n_episodes` sampled and greedy episodes of every policy in `groups`, as one
    `evaluate_pool` (a vmap over policies and modes compiles several times slower).

    Returns one `(P_g, 2, n_episodes)` array per group: `[:, 0]` sampled, `[:, 1]` greedy."""
    sizes = [jax.tree.leaves(params)[0].shape[0] for _, params in groups]
    # each policy twice in a row: sampled, greedy
    twice = [
        (apply, jax.tree.map(lambda x: jnp.repeat(x, 2, axis=0), params))
        for apply, params in groups
    ]
    n_pol = 2 * sum(sizes)
    greedy = jnp.tile(jnp.array([False, True]), sum(sizes))

    def run(k):
        return evaluate_pool(
            jax.random.split(k, n_pol),
            twice,
            env,
            env_params,
            n_episodes=n_episodes,
            max_steps=max_steps,
            action_spec=action_spec,
            greedy=greedy,
            n_slots=pool_slots(n_pol, n_episodes, episodes_per_slot),
        ).returns

    returns = jax.jit(run)(key)
    bounds = np.cumsum([0, *sizes]) * 2
    return [
        returns[a:b].reshape(n_p, 2, n_episodes)
        for a, b, n_p in zip(bounds[:-1], bounds[1:], sizes, strict=True)
    ]


@dataclass(frozen=True)
class EvalProtocol:
    """How the trainer evaluates: every seed's agent and expert episodes in one pool."""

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
    ) -> EvalProtocol:
        """The protocol of `config` (`eval_max_steps` 0: the env's episode limit)."""
        return cls(
            env=env,
            env_params=evaluation_params(env_params),
            n_episodes=config.n_eval_episodes,
            max_steps=config.eval_max_steps or int(env_params.max_steps_in_episode),
            action_spec=action_spec,
            greedy=config.eval_greedy,
            episodes_per_slot=config.eval_episodes_per_slot,
        )

    def play(
        self,
        keys: jax.Array,
        groups: PolicyGroups,
        *,
        play: jax.Array | None = None,
        record: int = 0,
    ) -> EvalResult:
        """`evaluate_pool` of `P` policies (`keys` `(P, 2)`) under this protocol."""
        return evaluate_pool(
            keys,
            groups,
            self.env,
            self.env_params,
            n_episodes=self.n_episodes,
            max_steps=self.max_steps,
            action_spec=self.action_spec,
            greedy=self.greedy,
            n_slots=pool_slots(jnp.shape(keys)[0], self.n_episodes, self.episodes_per_slot),
            play=play,
            record=record,
        )


@struct.dataclass
class EvalState:
    """One seed's evaluation count and the agent's best weights (highest mean return)."""

    best_agent_params: Any
    best_agent_return: jax.Array  # float32
    n_evals: jax.Array  # int32

    @classmethod
    def initial(cls, agent_params: Any) -> EvalState:
        return cls(
            best_agent_params=agent_params,
            best_agent_return=jnp.float32(-jnp.inf),
            n_evals=jnp.int32(0),
        )


def record_agent_evaluation(
    state: EvalState, res: EvalResult, agent_params: Any, *, on: bool | jax.Array
) -> tuple[EvalState, dict[str, jax.Array]]:
    """The agent's best weights kept and its `eval_return`, `eval_length` means, in lanes where
    `on` (NaN elsewhere)."""
    nan = jnp.float32(jnp.nan)
    mean = res.returns.mean()
    better = lane_and(on, mean > state.best_agent_return)
    state = state.replace(
        best_agent_return=jnp.where(better, mean, state.best_agent_return),
        best_agent_params=lane_select(better, agent_params, state.best_agent_params),
    )
    metrics = {
        "eval_return": lane_where(on, mean, nan),
        "eval_length": lane_where(on, res.lengths.mean(), nan),
    }
    return state, metrics
