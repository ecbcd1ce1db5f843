"""The training program: PPO, its evaluations and the synergy as one `lax.scan` over lanes.

`make_train` returns a `Trainer` of pure functions (`init`, `run`, `train`); one update is
described in [docs/architecture.md](../../docs/architecture.md#one-update).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from synjax.agents import synergy
from synjax.agents.config import AlgorithmConfig, Hyperparams
from synjax.agents.evaluation import (
    AGENT_EVAL_METRICS,
    EvalProtocol,
    EvalResult,
    EvalState,
    record_agent_evaluation,
)
from synjax.agents.lanes import LaneValues, lane_select
from synjax.agents.losses import Metrics
from synjax.agents.ppo import PPO, PPO_METRICS, PPOState
from synjax.registry import evaluation_params

# `lane_map(f, n_whole)`: `f` run on blocks of lanes (e.g. one per device), its arguments after
# the first `n_whole` (which each block gets whole) with the lane axis.
LaneMap = Callable[..., Callable[..., Any]]
# NaN at updates without an evaluation
EVAL_METRICS = AGENT_EVAL_METRICS + synergy.EXPERT_METRICS


@struct.dataclass
class TrainCarry:
    """Everything one lane's training needs to continue: checkpointed, resumed exactly."""

    ppo: PPOState
    key: jax.Array
    update: jax.Array  # int32, updates done
    evaluation: EvalState
    synergy: synergy.SynergyState


def all_finite(tree: Any) -> jax.Array:
    """bool: every floating-point value in `tree` is finite."""
    leaves = [
        x for x in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
    ]
    if not leaves:
        return jnp.bool_(True)
    return jnp.all(jnp.stack([jnp.isfinite(x).all() for x in leaves]))


class Trainer:
    """The program builder `make_train` returns (pure functions only); `lanes` are the
    lane-field values it serves (default: the config's own)."""

    def __init__(
        self, config: AlgorithmConfig, env: Any, env_params: Any, lanes: LaneValues | None = None
    ):
        self.config, self.env, self.env_params = config, env, env_params
        self.lanes = LaneValues.of([config]) if lanes is None else lanes
        self.ppo = PPO(config, env, env_params)
        self.network, self.action_spec = self.ppo.network, self.ppo.action_spec
        self.eval_protocol = EvalProtocol.of(config, env, env_params, self.action_spec)
        self.expert = synergy.ExpertSetup.build(
            config, env, env_params, self.action_spec, self.lanes
        )

    def with_env_params(self, env_params: Any) -> Trainer:
        """This trainer on `env_params` of the same structure and shapes, typically a program's
        traced argument, so that a compiled program takes a river bank's arrays as an input
        instead of embedding them as constants."""
        want, got = jax.tree.structure(self.env_params), jax.tree.structure(env_params)
        if want != got:
            raise ValueError(f"env params of structure {got}: expected this trainer's, {want}")
        trainer = copy.copy(self)
        trainer.env_params = env_params
        trainer.ppo = self.ppo.with_env_params(env_params)
        trainer.eval_protocol = dataclasses.replace(
            self.eval_protocol, env_params=evaluation_params(env_params)
        )
        trainer.expert = dataclasses.replace(self.expert, env_params=env_params)
        return trainer

    def ppo_metric_names(self) -> tuple[str, ...]:
        """PPO's per-update metric names."""
        return PPO_METRICS + (("action_share",) if "advantage" in self.lanes.action_filters else ())

    def init(
        self, key: jax.Array, hp: Hyperparams | None = None, expert: tuple | None = None
    ) -> TrainCarry:
        """One lane's carry at update 0; `expert` is `initial_expert(key, hp)` if computed."""
        hp = self.config.hyperparams() if hp is None else hp
        key, k_net, k_env, k_syn = jax.random.split(key, 4)
        ppo = self.ppo.init(k_net, k_env, hp)
        return TrainCarry(
            ppo=ppo,
            key=key,
            update=jnp.int32(0),
            evaluation=EvalState.initial(ppo.params),
            synergy=self.expert.init(k_syn, hp, expert),
        )

    def initial_expert(self, key: jax.Array, hp: Hyperparams) -> tuple[Any, Any, jax.Array]:
        """The expert `init(key, hp)` trains, to compute once for lanes that share it."""
        return self.expert.initial_expert(jax.random.split(key, 4)[3], hp)

    def _ppo_update(
        self, carry: TrainCarry, hp: Hyperparams, key: jax.Array
    ) -> tuple[TrainCarry, Metrics]:
        """A rollout and PPO's epochs, guided by the expert where a lane has one."""
        k_roll, k_target, k_epochs = jax.random.split(key, 3)
        ppo, traj = self.ppo.rollout(carry.ppo, k_roll)
        batch = self.ppo.batch(ppo, traj, hp)
        if self.lanes.any("has_expert"):
            batch = self.expert.guide(carry.synergy, batch, k_target, hp)
        ppo, metrics = self.ppo.learn(ppo, batch, hp, carry.synergy.w3, k_epochs)
        metrics = self.expert.mask_metrics(metrics, hp)
        river = None if traj.river is None else traj.river.reshape(-1)  # as the batch's rows
        syn = self.expert.add_top_advantage(
            carry.synergy, batch["obs"], batch["action"], batch["advantage"], hp, river=river
        )
        return carry.replace(ppo=ppo, synergy=syn), metrics

    def _update(self, carry: TrainCarry, hp: Hyperparams) -> tuple[TrainCarry, Metrics, jax.Array]:
        """One update of one lane; returns the key of its evaluation."""
        key, k_update, k_eval = jax.random.split(carry.key, 3)
        carry = carry.replace(key=key)
        nan_metrics = {k: jnp.float32(jnp.nan) for k in self.ppo_metric_names()}
        if self.lanes.any("ppo_updates"):
            updated, metrics = self._ppo_update(carry, hp, k_update)
            trains_ppo = self.lanes.switch("ppo_updates", hp)
            carry = lane_select(trains_ppo, updated, carry)
            metrics = lane_select(trains_ppo, metrics, nan_metrics)
        else:
            metrics = nan_metrics
        return carry.replace(update=carry.update + 1), metrics, k_eval

    def _policies(self, carry: TrainCarry, hp: Hyperparams, key: jax.Array):
        """`(policies, retrain_key)`: one `(params, key, plays)` per network the program
        evaluates (agent, then expert); `plays`: this lane's method reports it."""
        k_agent, k_expert, k_retrain = jax.random.split(key, 3)
        policies = []
        if self.lanes.any("ppo_updates"):
            on = jnp.asarray(self.lanes.switch("ppo_updates", hp), bool)
            policies.append((carry.ppo.params, k_agent, on))
        if self.lanes.any("has_expert"):
            on = jnp.asarray(self.lanes.switch("has_expert", hp), bool)
            policies.append((carry.synergy.expert_params, k_expert, on))
        return tuple(policies), k_retrain

    def _play(self, policies) -> tuple[EvalResult, ...]:
        """A block of lanes' `_policies` played as one pool; one `EvalResult` per network,
        with the lane axis."""
        applies = []
        if self.lanes.any("ppo_updates"):
            network = self.network
            applies.append(lambda p, o: network.apply(p, o)[0])
        if self.lanes.any("has_expert"):
            applies.append(self.expert.network.apply)
        if not policies:
            return ()
        n_lanes = jax.tree.leaves(policies)[0].shape[0]
        groups = [(apply, params) for apply, (params, _, _) in zip(applies, policies, strict=True)]
        keys = jnp.concatenate([k for _, k, _ in policies])
        plays = jnp.concatenate([on for _, _, on in policies])
        record = (
            n_lanes if self.lanes.any("ppo_updates") and self.expert.selects_by_returns() else 0
        )
        res = self.eval_protocol.play(keys, groups, play=plays, record=record)
        out = []
        for i in range(len(policies)):
            rows = lambda x, i=i: x[i * n_lanes : (i + 1) * n_lanes]  # noqa: E731
            recorded = record and i == 0
            out.append(
                res.replace(
                    returns=rows(res.returns),
                    lengths=rows(res.lengths),
                    valid=rows(res.valid),
                    obs=res.obs if recorded else None,
                    actions=res.actions if recorded else None,
                    river=res.river if recorded else None,
                    iterations=jnp.full((n_lanes,), res.iterations),
                )
            )
        return tuple(out)

    def _after_evaluation(
        self,
        carry: TrainCarry,
        hp: Hyperparams,
        results: tuple[EvalResult, ...],
        key: jax.Array,
        retrain: bool = True,
    ) -> tuple[TrainCarry, Metrics]:
        """One lane's step after its episodes: the agent's record, then the synergy's
        (`retrain=False`: see `_retrain_due`). Returns the `EVAL_METRICS`."""
        m = {k: jnp.float32(jnp.nan) for k in EVAL_METRICS}
        ev, agent, expert = carry.evaluation, None, None
        results = list(results)
        if self.lanes.any("ppo_updates"):
            agent = results.pop(0)
            on = self.lanes.switch("ppo_updates", hp)
            ev, agent_metrics = record_agent_evaluation(ev, agent, carry.ppo.params, on=on)
            m.update(agent_metrics)
        if self.lanes.any("has_expert"):
            expert = results.pop(0)
        syn, expert_metrics = self.expert.after_evaluation(
            carry.synergy, agent, expert, hp, retrain_key=key, retrain=retrain
        )
        m.update(expert_metrics)
        ev = ev.replace(n_evals=ev.n_evals + 1)
        return carry.replace(evaluation=ev, synergy=syn), m

    def _evaluate(
        self, carry: TrainCarry, hp: Hyperparams, keys: jax.Array, lane_map: LaneMap | None
    ) -> tuple[TrainCarry, Metrics]:
        """Every lane's evaluation: one pool per `lane_map` block; where the program knows
        which lanes grow their dataset, only those retrain (`_retrain_due`)."""
        policies, k_retrain = jax.vmap(self._policies)(carry, hp, keys)
        block_map = (lambda f, n_whole=0: f) if lane_map is None else lane_map
        play = lambda env_params, p: self.with_env_params(env_params)._play(p)  # noqa: E731
        results = block_map(play, 1)(self.env_params, policies)
        if not self.lanes.retrains_some_lanes():
            return jax.vmap(self._after_evaluation)(carry, hp, results, k_retrain)
        after = lambda c, h, r, k: self._after_evaluation(c, h, r, k, retrain=False)  # noqa: E731
        carry, m = jax.vmap(after)(carry, hp, results, k_retrain)
        return self._retrain_due(carry, hp, m, k_retrain, block_map)

    def _retrain_due(
        self, carry: TrainCarry, hp: Hyperparams, m: Metrics, keys: jax.Array, block_map
    ) -> tuple[TrainCarry, Metrics]:
        """The retraining `_after_evaluation(retrain=False)` left, in the lanes whose
        `expert_retrained` is 1 (`ExpertSetup.retrain_lanes` per block)."""
        n_lanes = keys.shape[0]

        def retrain(s, h, k, due):  # one block of lanes
            most = self.lanes.retrain_bound(n_lanes, due.shape[0])
            return self.expert.retrain_lanes(s, h, k, due, most)

        due = m["expert_retrained"] > 0
        params, opt_state, acc = block_map(retrain)(carry.synergy, hp, keys, due)
        syn = carry.synergy.replace(
            expert_params=params, expert_opt_state=opt_state, expert_accuracy=acc
        )
        accuracy = jnp.where(due, acc, m["expert_accuracy"])
        return carry.replace(synergy=syn), dict(m, expert_accuracy=accuracy)

    def _metrics(self, carry: TrainCarry, metrics: Metrics) -> Metrics:
        """One lane's row of metrics.csv after an update."""
        mean_ret, mean_len = carry.ppo.stats.means()
        # the runner stops (or warns) at the first update where a lane's are not
        finite = all_finite((carry.ppo.params, carry.synergy.expert_params))
        return dict(
            metrics,
            params_finite=finite.astype(jnp.float32),
            env_steps=(carry.update * self.config.rollout_steps).astype(jnp.float32),
            mean_return=mean_ret,
            mean_length=mean_len,
            episodes=carry.ppo.stats.count.astype(jnp.float32),
            w3=carry.synergy.w3,
        )

    def eval_due(self, update: jax.Array) -> jax.Array:
        """Whether an eval_interval boundary falls inside update `update` (0-based)."""
        c = self.config
        if c.eval_interval == 0:
            return jnp.bool_(False)
        before, after = update * c.rollout_steps, (update + 1) * c.rollout_steps
        return after // c.eval_interval > before // c.eval_interval

    def run(
        self,
        carry: TrainCarry,
        hp: Hyperparams,
        n_updates: int,
        start: jax.Array | int | None = None,
        lane_map: LaneMap | None = None,
    ) -> tuple[TrainCarry, Metrics]:
        """Updates `start ..` of every lane as one `lax.scan`: `carry`, `hp` with a lane axis,
        metrics `(n_updates, n_lanes)`.

        Updates past `config.n_updates` change nothing and report NaN, so every chunk is the
        same program. The evaluation's `cond` sits outside the lanes' `vmap` (inside, it would
        evaluate at every update).
        """
        total = self.config.n_updates

        def one_update(carry, u):
            carry, metrics, k_eval = jax.vmap(self._update)(carry, hp)
            evaluate = lambda c: self._evaluate(c, hp, k_eval, lane_map)  # noqa: E731
            carry, eval_metrics = _cond_else_nan(self.eval_due(u), evaluate, carry)
            return carry, jax.vmap(self._metrics)(carry, {**metrics, **eval_metrics})

        def body(carry, u):
            return _cond_else_nan(u < total, one_update, carry, u)

        start = carry.update[0] if start is None else start
        updates = jnp.asarray(start, jnp.int32) + jnp.arange(n_updates, dtype=jnp.int32)
        return jax.lax.scan(body, carry, updates)

    def train(self, keys: jax.Array, hp: Hyperparams | None = None) -> tuple[TrainCarry, Metrics]:
        """Init and every update of the lanes `keys` `(n, 2)`; metrics `(n_updates, n)`."""
        n = keys.shape[0]
        hp = (self.config.hyperparams() if hp is None else hp).broadcast(n)
        return self.run(jax.vmap(self.init)(keys, hp), hp, self.config.n_updates)

    def __call__(self, key: jax.Array, hp: Hyperparams | None = None) -> tuple[TrainCarry, Metrics]:
        """`train` of one lane, without the lane axis: metrics `(n_updates,)`."""
        hp = self.config.hyperparams() if hp is None else hp
        carry, metrics = self.train(key[None], jax.tree.map(lambda x: x[None], hp))
        return jax.tree.map(lambda x: x[0], carry), jax.tree.map(lambda x: x[:, 0], metrics)


def _cond_else_nan(pred: jax.Array, fn, carry: Any, *rest: Any) -> tuple[Any, Metrics]:
    """`lax.cond`: `fn(carry, *rest) -> (carry, metrics)` where `pred`, else the carry and NaN
    metrics. `fn` is traced once (nested, these would otherwise trace four times)."""
    closed, shapes = jax.make_jaxpr(fn, return_shape=True)(carry, *rest)
    out_tree = jax.tree.structure(shapes)

    def taken(*operands):
        flat = jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *jax.tree.leaves(operands))
        return jax.tree.unflatten(out_tree, flat)

    def skipped(carry, *_):
        return carry, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes[1])

    return jax.lax.cond(pred, taken, skipped, carry, *rest)


def make_train(
    config: AlgorithmConfig, env: Any, env_params: Any, lanes: LaneValues | None = None
) -> Trainer:
    """The trainer for `config` on `env`; `make_train(...)(key)` trains one lane. `lanes`
    (`LaneValues.of(configs)`) serves several methods as lanes of one program."""
    return Trainer(config, env, env_params, lanes)
