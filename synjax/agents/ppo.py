"""PPO (and PPO + BC action loss) as one pure, jittable, vmappable program.

`make_train(config, env, env_params)` returns a `Trainer`; `trainer(key, hparams)` runs the
whole training as one `lax.scan` over updates and returns `(carry, metrics)`, with `metrics`
a dict of per-update arrays. The same update body also runs in chunks
(`trainer.init` then `trainer.run(carry, hparams, n)` repeatedly), which gives identical results;
that is how the CLI shows progress and checkpoints between chunks.

One update: `n_envs` vmapped envs for `n_steps` steps (gymnax auto-reset; envs with a
`step_lazy` observe once per step), GAE (only termination zeroes the bootstrap; a truncated
episode bootstraps from the value of its final observation), `update_epochs` epochs over shuffled minibatches of the clipped PPO loss
(SB3's form: policy loss + vf_coef * MSE - ent_coef * entropy, plus w3 * the BC action loss
when an expert guides the agent), gradient-norm clip, Adam (`synjax.agents.losses`). Every `eval_interval` env steps the
agent is evaluated (`synjax.agents.evaluation`, which keeps its best weights), then the expert
and, for ppo_dynamic_bc, the expert dataset grows and the expert is retrained
(`synjax.agents.synergy`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from synjax.agents import synergy
from synjax.agents.config import AlgorithmConfig, Hyperparams, LaneValues
from synjax.agents.evaluation import (
    AGENT_EVAL_METRICS,
    EvalProtocol,
    EvalResult,
    EvalState,
    record_agent_evaluation,
)
from synjax.agents.lanes import lane_select, lane_where
from synjax.agents.losses import Metrics, Transition, compute_gae, make_optimizer, ppo_loss
from synjax.agents.networks import ActionSpec, ActorCritic

RECENT_EPISODES = 100  # the paper's curve: mean over the last 100 finished episodes
# Runs a function of arrays with a leading seed axis on blocks of seeds (e.g. one per device).
SeedMap = Callable[[Callable[..., Any]], Callable[..., Any]]
# What an evaluation reports (NaN at updates without one): the agent's, then the synergy's.
EVAL_METRICS = AGENT_EVAL_METRICS + synergy.EXPERT_METRICS


@struct.dataclass
class EpisodeStats:
    """Running episode bookkeeping of the training envs (one seed)."""

    ret: jax.Array  # (n_envs,) return of the running episode
    length: jax.Array  # (n_envs,) int32
    recent_ret: jax.Array  # (RECENT_EPISODES,) ring of finished-episode returns
    recent_len: jax.Array  # (RECENT_EPISODES,)
    count: jax.Array  # int32, finished episodes so far

    @classmethod
    def zeros(cls, n_envs: int) -> EpisodeStats:
        return cls(
            ret=jnp.zeros(n_envs),
            length=jnp.zeros(n_envs, jnp.int32),
            recent_ret=jnp.zeros(RECENT_EPISODES),
            recent_len=jnp.zeros(RECENT_EPISODES),
            count=jnp.int32(0),
        )

    def step(self, reward: jax.Array, done: jax.Array) -> EpisodeStats:
        """Account one vectorised step; finished episodes enter the ring (oldest first out)."""
        ret, length = self.ret + reward, self.length + 1
        n_done = done.sum()
        rank = jnp.cumsum(done) - 1  # 0.. among this step's finished episodes
        keep = done & (rank >= n_done - RECENT_EPISODES)  # only the last 100 can fit
        slot = jnp.where(keep, (self.count + rank) % RECENT_EPISODES, RECENT_EPISODES)
        return EpisodeStats(
            ret=jnp.where(done, 0.0, ret),
            length=jnp.where(done, 0, length),
            recent_ret=self.recent_ret.at[slot].set(ret, mode="drop"),
            recent_len=self.recent_len.at[slot].set(length.astype(jnp.float32), mode="drop"),
            count=self.count + n_done.astype(jnp.int32),
        )

    def means(self) -> tuple[jax.Array, jax.Array]:
        """Mean return and length over the last (up to) 100 finished episodes; NaN if none."""
        n = jnp.minimum(self.count, RECENT_EPISODES)
        valid = jnp.arange(RECENT_EPISODES) < n
        denom = jnp.where(n > 0, n, 1)
        nan = jnp.float32(jnp.nan)
        mean_ret = jnp.where(n > 0, jnp.sum(self.recent_ret * valid) / denom, nan)
        mean_len = jnp.where(n > 0, jnp.sum(self.recent_len * valid) / denom, nan)
        return mean_ret, mean_len


@struct.dataclass
class TrainCarry:
    """Everything training needs to continue: checkpoint this and resume exactly."""

    params: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    key: jax.Array
    update: jax.Array  # int32, updates done
    stats: EpisodeStats
    evaluation: EvalState
    synergy: synergy.SynergyState


def all_finite(tree: Any) -> jax.Array:
    """bool: every floating-point value in `tree` is finite (True for a tree without any)."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack([jnp.isfinite(x).all() for x in leaves])) if leaves else jnp.bool_(True)


class Trainer:
    """The compiled-program builder returned by `make_train` (pure functions only).

    Attributes:
        config, env, env_params: as given.
        lanes: the lane-field values the program serves (default: the config's own).
        network: the `ActorCritic`.
        action_spec: the env's action space (`synjax.agents.networks.ActionSpec`).
    """

    def __init__(
        self, config: AlgorithmConfig, env: Any, env_params: Any, lanes: LaneValues | None = None
    ):
        self.config, self.env, self.env_params = config, env, env_params
        self.lanes = LaneValues.of([config]) if lanes is None else lanes
        self.action_spec = ActionSpec.of(env.action_space(env_params))
        self.network = ActorCritic(self.action_spec, tuple(config.hidden), config.torso)
        obs_space = env.observation_space(env_params)
        self.obs_shape = tuple(obs_space.shape)
        self.eval_protocol = EvalProtocol.of(config, env, env_params, self.action_spec)
        self.expert = synergy.ExpertSetup.build(config, env, env_params, self.action_spec, self.lanes)

    # -- pure pieces ---------------------------------------------------------------------
    def ppo_metric_names(self) -> tuple[str, ...]:
        """The per-update metrics of the PPO update (`action_share` where a lane filters the
        action loss)."""
        return PPO_METRICS + (("action_share",) if "advantage" in self.lanes.action_filters else ())

    def default_hyperparams(self) -> Hyperparams:
        return self.config.hyperparams()

    def init(
        self, key: jax.Array, hp: Hyperparams | None = None, expert: tuple | None = None
    ) -> TrainCarry:  # fmt: skip
        """The training carry at update 0 (includes the expert's initial BC training, unless
        `expert` is `initial_expert(key, hp)` computed already)."""
        hp = self.default_hyperparams() if hp is None else hp
        c = self.config
        key, k_net, k_env, k_syn = jax.random.split(key, 4)
        params = self.network.init(k_net, jnp.zeros((1, *self.obs_shape), jnp.float32))
        opt_state = make_optimizer(c, hp).init(params)
        obs, env_state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(k_env, c.n_envs), self.env_params
        )
        syn = self.expert.init(k_syn, hp, expert)
        return TrainCarry(
            params=params,
            opt_state=opt_state,
            env_state=env_state,
            obs=obs,
            key=key,
            update=jnp.int32(0),
            stats=EpisodeStats.zeros(c.n_envs),
            evaluation=EvalState.initial(params),
            synergy=syn,
        )

    def initial_expert(self, key: jax.Array, hp: Hyperparams) -> tuple[Any, Any, jax.Array]:
        """The expert `init(key, hp)` trains (`ExpertSetup.initial_expert`): lanes with the
        same key and BC hyperparameters train the same one, so it can be computed once."""
        return self.expert.initial_expert(jax.random.split(key, 4)[3], hp)

    def lazy_final_obs(self) -> bool:
        """Whether rollouts use the env's `step_lazy` (one observation per step, see
        `synjax.envs.state_obs`) and observe truncated envs' final states once per rollout.

        That needs each env to be truncated at most once per rollout: `n_steps` no more than
        the env's time limit.
        """
        if not hasattr(self.env, "step_lazy"):
            return False
        limit = getattr(self.env_params, "max_steps_in_episode", None)
        return limit is not None and self.config.n_steps <= int(limit)

    def _rollout(self, carry: TrainCarry, key: jax.Array) -> tuple[TrainCarry, Transition]:
        """`n_steps` steps of the `n_envs` envs: `(carry, traj)` with traj fields `(T, n_envs)`.

        With `lazy_final_obs`, the value of a truncated episode's final observation is computed
        after the scan, from the final state each env kept (one batch of `n_envs` observations
        per rollout instead of one per step).
        """
        c, env, env_params = self.config, self.env, self.env_params
        lazy = self.lazy_final_obs()
        step_envs = jax.vmap(env.step_lazy if lazy else env.step, in_axes=(0, 0, 0, None))
        zero_values = jnp.zeros((c.n_envs,), jnp.float32)  # GAE reads them only on truncation

        def one_step(state, x):
            env_state, obs, stats, final = state
            t, k = x
            k_act, k_env = jax.random.split(k)
            logits, value = self.network.apply(carry.params, obs)
            dist = self.action_spec.distribution(logits)
            action = dist.sample(seed=k_act)
            log_prob = dist.log_prob(action)
            obs2, env_state2, reward, terminated, truncated, info = step_envs(
                jax.random.split(k_env, c.n_envs), env_state, action, env_params
            )
            if lazy:  # keep each truncated env's final state and the step it happened at
                final_states, final_t = final
                keep = lambda new, old: jnp.where(
                    truncated.reshape((-1,) + (1,) * (new.ndim - 1)), new, old
                )
                final = (jax.tree.map(keep, info["final_state"], final_states),
                         jnp.where(truncated, t, final_t))  # fmt: skip
                final_value = zero_values  # filled in after the scan
            else:
                _, final_value = self.network.apply(carry.params, info["final_observation"])
            reward = reward.astype(jnp.float32)
            done = jnp.logical_or(terminated, truncated)
            tr = Transition(obs, action, log_prob, value, reward, terminated, truncated, final_value)
            return (env_state2, obs2, stats.step(reward, done), final), tr

        final = (carry.env_state, jnp.full((c.n_envs,), -1, jnp.int32))
        steps = (jnp.arange(c.n_steps, dtype=jnp.int32), jax.random.split(key, c.n_steps))
        (env_state, obs, stats, final), traj = jax.lax.scan(
            one_step, (carry.env_state, carry.obs, carry.stats, final), steps
        )
        if lazy:
            final_states, final_t = final
            final_obs = jax.vmap(env.get_obs, in_axes=(0, None))(final_states, env_params)
            _, values = self.network.apply(carry.params, final_obs)
            envs = jnp.arange(c.n_envs)
            at = jnp.maximum(final_t, 0)
            filled = traj.final_value.at[at, envs].set(
                jnp.where(final_t >= 0, values, traj.final_value[at, envs])
            )
            traj = traj.replace(final_value=filled)
        return carry.replace(env_state=env_state, obs=obs, stats=stats), traj

    def _ppo_update(
        self, carry: TrainCarry, hp: Hyperparams, key: jax.Array
    ) -> tuple[TrainCarry, Metrics]:
        c = self.config
        k_roll, k_target, k_epochs = jax.random.split(key, 3)
        carry, traj = self._rollout(carry, k_roll)
        _, last_value = self.network.apply(carry.params, carry.obs)
        adv, ret = compute_gae(traj, last_value, hp.gamma, hp.gae_lambda)
        batch = {
            "obs": traj.obs,
            "action": traj.action,
            "log_prob": traj.log_prob,
            "value": traj.value,
            "advantage": adv,
            "return": ret,
        }
        batch = jax.tree.map(lambda x: x.reshape((c.rollout_steps,) + x.shape[2:]), batch)
        if self.lanes.any("has_expert"):
            batch["expert_logits"] = self.expert.targets(carry.synergy, batch["obs"], k_target, hp)
            weights = self.expert.action_filter_weights(
                batch["expert_logits"], batch["action"], batch["advantage"], hp
            )
            if weights is not None:
                batch["action_weight"] = weights
        tx = make_optimizer(c, hp)
        w3 = carry.synergy.w3

        def minibatch_step(state, mb):
            params, opt_state = state
            grads, m = jax.grad(ppo_loss, has_aux=True)(params, self.network, mb, hp, w3, c)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), m

        def epoch(state, k):
            perm = jax.random.permutation(k, c.rollout_steps)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((c.n_minibatches, c.minibatch_size) + x.shape[1:]), batch
            )
            return jax.lax.scan(minibatch_step, state, mbs)

        (params, opt_state), m = jax.lax.scan(
            epoch, (carry.params, carry.opt_state), jax.random.split(k_epochs, c.update_epochs)
        )
        metrics = jax.tree.map(jnp.mean, m)
        has_expert = self.lanes.switch("has_expert", hp)
        metrics["action_loss"] = lane_where(has_expert, metrics["action_loss"], jnp.float32(0))
        if "action_share" in metrics:
            nan = jnp.float32(jnp.nan)
            metrics["action_share"] = lane_where(has_expert, metrics["action_share"], nan)
        syn = self.expert.add_top_advantage(
            carry.synergy, batch["obs"], batch["action"], batch["advantage"], hp
        )
        return carry.replace(params=params, opt_state=opt_state, synergy=syn), metrics

    def _train_part(
        self, carry: TrainCarry, hp: Hyperparams
    ) -> tuple[TrainCarry, Metrics, jax.Array]:
        """One PPO update of one seed (rollout + epochs); returns the key for its evaluation."""
        key, k_update, k_eval = jax.random.split(carry.key, 3)
        carry = carry.replace(key=key)
        nan_metrics = {k: jnp.float32(jnp.nan) for k in self.ppo_metric_names()}
        if self.lanes.any("ppo_updates"):
            updated, metrics = self._ppo_update(carry, hp, k_update)
            # static_bc lanes: no RL, the update only advances the step counter
            trains_ppo = self.lanes.switch("ppo_updates", hp)
            carry = lane_select(trains_ppo, updated, carry)
            metrics = lane_select(trains_ppo, metrics, nan_metrics)
        else:
            metrics = nan_metrics
        return carry.replace(update=carry.update + 1), metrics, k_eval

    def _eval_inputs(self, carry: TrainCarry, hp: Hyperparams, key: jax.Array):
        """One seed's evaluation inputs: `(policies, retrain_key)`, where `policies` holds one
        `(params, key, plays)` triple per network the program evaluates (the agent where some
        lane trains PPO, then the expert where some lane has one); `plays` is the lane's switch
        (a bool array), so a lane evaluates only the policies its method reports."""
        k_agent, k_expert, k_retrain = jax.random.split(key, 3)
        policies = []
        if self.lanes.any("ppo_updates"):
            on = jnp.asarray(self.lanes.switch("ppo_updates", hp), bool)
            policies.append((carry.params, k_agent, on))
        if self.lanes.any("has_expert"):
            on = jnp.asarray(self.lanes.switch("has_expert", hp), bool)
            policies.append((carry.synergy.expert_params, k_expert, on))
        return tuple(policies), k_retrain

    def _play_evaluations(self, policies) -> tuple[EvalResult, ...]:
        """The episodes of `_eval_inputs`' policies for a block of seeds (a leading seed axis on
        every leaf): one `EvalProtocol.play` over all of them, so that the env slots go to
        whichever seed's and network's episodes are still to play. One `EvalResult` per
        network, with the leading seed axis (`iterations`: the pool's loop steps, the same
        for every seed of the block); the agent's episodes are recorded where the synergy
        grows its dataset from them."""
        applies = []
        if self.lanes.any("ppo_updates"):
            network = self.network
            applies.append(lambda p, o: network.apply(p, o)[0])
        if self.lanes.any("has_expert"):
            applies.append(self.expert.network.apply)
        if not policies:
            return ()
        n_seeds = jax.tree.leaves(policies)[0].shape[0]
        groups = [(apply, params) for apply, (params, _, _) in zip(applies, policies, strict=True)]
        keys = jnp.concatenate([k for _, k, _ in policies])
        plays = jnp.concatenate([on for _, _, on in policies])
        record = n_seeds if self.lanes.any("ppo_updates") and self.expert.selects_by_returns() else 0
        res = self.eval_protocol.play(keys, groups, play=plays, record=record)
        out = []
        for i in range(len(policies)):
            rows = lambda x, i=i: x[i * n_seeds : (i + 1) * n_seeds]  # noqa: E731
            recorded = record and i == 0
            out.append(res.replace(
                returns=rows(res.returns), lengths=rows(res.lengths), valid=rows(res.valid),
                obs=res.obs if recorded else None, actions=res.actions if recorded else None,
                iterations=jnp.full((n_seeds,), res.iterations),
            ))  # fmt: skip
        return tuple(out)

    def _eval_after(
        self, carry: TrainCarry, hp: Hyperparams, results: tuple[EvalResult, ...], key: jax.Array,
        retrain: bool = True,
    ) -> tuple[TrainCarry, Metrics]:  # fmt: skip
        """One seed's evaluation step given its episodes (`_play_evaluations`): the agent's
        record (`record_agent_evaluation`, in lanes that train PPO), then the synergy's expert
        step with the agent's and the expert's episodes (`synjax.agents.synergy`). `key`
        retrains the expert (`retrain=False`: left to the caller, `_retrain_due`). Returns
        the carry and the `EVAL_METRICS`."""
        m = {k: jnp.float32(jnp.nan) for k in EVAL_METRICS}
        ev, agent, expert = carry.evaluation, None, None
        results = list(results)
        if self.lanes.any("ppo_updates"):
            agent = results.pop(0)
            ev, agent_metrics = record_agent_evaluation(
                ev, agent, carry.params, on=self.lanes.switch("ppo_updates", hp)
            )
            m.update(agent_metrics)
        if self.lanes.any("has_expert"):
            expert = results.pop(0)
        syn, expert_metrics = self.expert.after_evaluation(
            carry.synergy, agent, expert, hp, retrain_key=key, retrain=retrain
        )
        m.update(expert_metrics)
        ev = ev.replace(n_evals=ev.n_evals + 1)
        return carry.replace(evaluation=ev, synergy=syn), m

    def _eval_part(
        self, carry: TrainCarry, hp: Hyperparams, key: jax.Array
    ) -> tuple[TrainCarry, Metrics]:
        """The evaluation step of one seed (`_eval_inputs`, `_play_evaluations`,
        `_eval_after`). Returns the carry and the `EVAL_METRICS`."""
        policies, k_retrain = self._eval_inputs(carry, hp, key)
        one = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731
        results = jax.tree.map(lambda x: x[0], self._play_evaluations(one(policies)))
        return self._eval_after(carry, hp, results, k_retrain)

    def _eval_seeds(
        self, carry: TrainCarry, hp: Hyperparams, keys: jax.Array, seed_map: SeedMap | None
    ) -> tuple[TrainCarry, Metrics]:
        """The evaluation step of every seed (a leading seed axis): the seeds' episodes are
        one pool (`_play_evaluations`), per block of seeds that `seed_map` gives it (the
        runner's: one block per device), all seeds at once without one. Where only some lanes
        grow their dataset (and the program knows which, `LaneValues.grows_by_lane`), the
        expert is retrained per block in those lanes alone (`_retrain_due`)."""
        policies, k_retrain = jax.vmap(self._eval_inputs)(carry, hp, keys)
        block_map = (lambda f: f) if seed_map is None else seed_map
        results = block_map(self._play_evaluations)(policies)
        if not self.lanes.retrains_some_lanes():
            return jax.vmap(self._eval_after)(carry, hp, results, k_retrain)
        after = lambda c, h, r, k: self._eval_after(c, h, r, k, retrain=False)  # noqa: E731
        carry, m = jax.vmap(after)(carry, hp, results, k_retrain)
        return self._retrain_due(carry, hp, m, k_retrain, block_map)

    def _retrain_due(
        self, carry: TrainCarry, hp: Hyperparams, m: Metrics, keys: jax.Array, block_map
    ) -> tuple[TrainCarry, Metrics]:  # fmt: skip
        """The expert retraining that `_eval_after(retrain=False)` left, in the lanes whose
        `expert_retrained` is 1: per block of lanes, only as many lanes as grow in any block
        (`LaneValues.retrain_bound`, `ExpertSetup.retrain_lanes`); then their
        `expert_accuracy` metric."""
        n_lanes = keys.shape[0]

        def retrain(s, h, k, due):  # one block of lanes
            most = self.lanes.retrain_bound(n_lanes, due.shape[0])
            return self.expert.retrain_lanes(s, h, k, due, most)

        due = m["expert_retrained"] > 0
        params, opt_state, acc = block_map(retrain)(carry.synergy, hp, keys, due)
        syn = carry.synergy.replace(expert_params=params, expert_opt_state=opt_state,
                                    expert_accuracy=acc)  # fmt: skip
        return carry.replace(synergy=syn), dict(m, expert_accuracy=jnp.where(due, acc, m["expert_accuracy"]))

    def _record(self, carry: TrainCarry, metrics: Metrics) -> Metrics:
        mean_ret, mean_len = carry.stats.means()
        return dict(
            metrics,
            # 1 while the agent's and the expert's parameters are all finite, else 0: the
            # runner stops (or warns) at the first update where a seed's are not.
            params_finite=all_finite((carry.params, carry.synergy.expert_params)).astype(jnp.float32),
            env_steps=(carry.update * self.config.rollout_steps).astype(jnp.float32),
            mean_return=mean_ret,
            mean_length=mean_len,
            episodes=carry.stats.count.astype(jnp.float32),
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
        hp: Hyperparams | None,
        n_updates: int,
        start: jax.Array | int | None = None,
        seeds: bool = False,
        seed_map: SeedMap | None = None,
    ) -> tuple[TrainCarry, Metrics]:
        """Updates `start .. start + n_updates - 1` as one `lax.scan`.

        `start` defaults to the carry's own update count (the first seed's, with `seeds=True`:
        all seeds advance together); the runner passes it from the host to save that lookup.

        Updates at or past `config.n_updates` leave the carry unchanged and report NaN metrics
        (so every chunk can be the same program). With `seeds=True`, `carry` and `hp` carry a
        leading seed axis: the per-seed pieces are vmapped, and the evaluation `cond` is taken
        once for all seeds, since it depends only on the update index (a `cond` inside `vmap`
        would run the evaluation at every update). Metrics: `(n_updates,)` arrays, or
        `(n_updates, n_seeds)` with `seeds=True`. The seeds' evaluations share one pool of
        env slots (`_eval_seeds`); `seed_map(f)` runs `f` (a function of arrays with a leading
        seed axis) on blocks of seeds, as the runner does per device (default: all at once).
        """
        hp = self.default_hyperparams() if hp is None else hp
        vm = jax.vmap if seeds else (lambda f: f)
        total = self.config.n_updates

        def one_update(carry, u):
            carry, metrics, k_eval = vm(self._train_part)(carry, hp)
            if seeds:
                evaluate = lambda c: self._eval_seeds(c, hp, k_eval, seed_map)
            else:
                evaluate = lambda c: self._eval_part(c, hp, k_eval)
            carry, eval_metrics = _cond_else_nan(self.eval_due(u), evaluate, carry)
            return carry, vm(self._record)(carry, {**metrics, **eval_metrics})

        def body(carry, u):
            return _cond_else_nan(u < total, one_update, carry, u)

        if start is None:
            start = carry.update[0] if seeds else carry.update
        updates = jnp.asarray(start, jnp.int32) + jnp.arange(n_updates, dtype=jnp.int32)
        return jax.lax.scan(body, carry, updates)

    def train_seeds(
        self, keys: jax.Array, hp: Hyperparams | None = None
    ) -> tuple[TrainCarry, Metrics]:
        """Whole training of several seeds (`keys (n, 2)`; `hp` with a leading axis or scalars).

        Faster than `jax.vmap(trainer)`: evaluations run only when due (see `run`).
        """
        n = keys.shape[0]
        hp = self.default_hyperparams() if hp is None else hp
        hp = hp.broadcast(n)
        carry = jax.vmap(self.init)(keys, hp)
        return self.run(carry, hp, self.config.n_updates, seeds=True)

    def __call__(
        self, key: jax.Array, hp: Hyperparams | None = None
    ) -> tuple[TrainCarry, Metrics]:
        """The whole training of one seed: init and every update, one program.

        Jit it and vmap it freely; for many seeds `train_seeds` is faster.
        """
        hp = self.default_hyperparams() if hp is None else hp
        return self.run(self.init(key, hp), hp, self.config.n_updates)


def _cond_else_nan(pred: jax.Array, fn, carry: Any, *rest: Any) -> tuple[Any, Metrics]:
    """`fn(carry, *rest)` (which returns `(carry, metrics)`) where `pred`, else the carry
    unchanged and NaN metrics of the same shapes: a `lax.cond`.

    `fn` is traced once (to a jaxpr, which both gives the metrics' shapes and is the taken
    branch), not once for each branch plus once more for the shapes: the update and the
    evaluation nest two of these conds, so Python tracing would otherwise run four times.
    """
    closed, shapes = jax.make_jaxpr(fn, return_shape=True)(carry, *rest)
    out_tree = jax.tree.structure(shapes)

    def taken(*operands):
        flat = jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *jax.tree.leaves(operands))
        return jax.tree.unflatten(out_tree, flat)

    def skipped(carry, *_):
        return carry, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes[1])

    return jax.lax.cond(pred, taken, skipped, carry, *rest)


PPO_METRICS = ("policy_loss", "value_loss", "entropy", "action_loss", "approx_kl", "clip_frac")


def make_train(
    config: AlgorithmConfig, env: Any, env_params: Any, lanes: LaneValues | None = None
) -> Trainer:
    """Build the trainer for `config` on `env`. `make_train(...)(key)` trains one seed.

    `lanes`: the lane-field values the program must serve (`LaneValues.of(configs)`), for
    several methods as lanes of one program; each lane's `Hyperparams` then say which it runs.
    """
    return Trainer(config, env, env_params, lanes)
