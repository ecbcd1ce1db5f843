"""The BC expert beside PPO: its targets, its dataset D_E, its retraining and w3.

`ExpertSetup` holds the static parts and the pure steps the trainer calls (`init`, `guide`,
`after_evaluation`, `retrain_lanes`); the algorithm is ../shared/spec/synergy.md, its place in
an update docs/architecture.md, the variants docs/next_steps.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from synjax.agents import bc
from synjax.agents.config import ACTION_TARGETS, W3_SWITCHES, AlgorithmConfig, Hyperparams
from synjax.agents.evaluation import EvalResult
from synjax.agents.lanes import LaneValues, lane_and, lane_not, lane_select, lane_where
from synjax.agents.networks import ActionSpec, PolicyNet, apply_rows
from synjax.data import buffer
from synjax.data.demos import (
    REQUIRED_KEYS,
    DemoFormatError,
    Demonstrations,
    load_demonstrations,
    render_observations,
    validate_arrays,
)
from synjax.data.history import stack_history
from synjax.registry import env_row, resolve

EXPERT_METRICS = (
    "expert_eval_return",
    "expert_eval_length",
    "dataset_size",
    "rows_added",
    "expert_retrained",
    "expert_accuracy",
)


@struct.dataclass
class SynergyState:
    """The evolving synergy state of one seed (fields are None where a method has no expert)."""

    w3: jax.Array
    switched: jax.Array  # bool, w3 is at w3_final
    expert_params: Any
    expert_opt_state: Any
    dataset: buffer.ExpertDataset | None
    expert_accuracy: jax.Array  # on its latest training rows
    best_expert_params: Any
    best_expert_return: jax.Array
    # int32 rows the rollouts added since the last evaluation; None without advantage selection
    rows_pending: jax.Array | None = None


def default_demonstrations(env_id: str, env: Any, env_params: Any, key: jax.Array, n_episodes: int):
    """The scripted demonstrator's episodes for `env_id`; ValueError when it has none."""
    demonstrator = env_row(env_id).demonstrator
    if demonstrator is None:
        raise ValueError(
            f"no scripted demonstrator for env {env_id!r}: pass demonstrations with --demos PATH "
            "(see synjax.data.demos for the .npz format), or register the env with one"
        )
    return resolve(demonstrator)(key, env, env_params, n_episodes)


def load_demos_for(config: AlgorithmConfig, env: Any, env_params: Any):
    """`(demos, obs, act)` for a run: `config.demos_path()` or the scripted demonstrator's,
    in the run's observation mode and history (docs/demonstrations.md)."""
    history = env if config.obs_history > 1 or config.action_history > 0 else None
    env = env.inner if history is not None else env
    spec = ActionSpec.of(env.action_space(env_params))
    dims = spec.dims
    space = env.observation_space(env_params)
    obs_shape = tuple(space.shape)
    path = config.demos_path()
    if path is not None:
        obs_dim = int(np.prod(obs_shape)) if len(obs_shape) == 1 else None
        demos = load_demonstrations(path, action_dims=dims)
        if demos.records_states():
            obs = np.asarray(
                render_observations(demos, env, env_params, source=str(path)), np.float32
            )
        else:
            validate_arrays(
                {k: getattr(demos, k) for k in REQUIRED_KEYS}, str(path), obs_dim=obs_dim
            )
            obs = np.asarray(demos.obs, np.float32)
    else:
        key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 0xDE05)
        demos = default_demonstrations(config.env_id, env, env_params, key, config.n_demo_episodes)
        obs = np.asarray(demos.obs, np.float32)
    if obs.shape[1:] != obs_shape:
        try:
            obs = obs.reshape((len(obs),) + obs_shape)
        except ValueError as e:
            raise ValueError(
                f"demonstration observations have shape {obs.shape[1:]}, env {config.env_id} "
                f"observes {obs_shape}"
            ) from e
    if path is not None and not demos.records_states():  # rendered ones are the env's own
        check_in_space(obs, space, str(path))
    act = bc.demo_act(demos.act, spec)
    if history is not None:  # each row as the wrapped env shows it (synjax.envs.history)
        obs = stack_history(
            obs,
            act,
            demos.episode,
            obs_k=history.obs_k,
            action_k=history.action_k,
            action_dims=dims,
            plane_on=history.plane_on,
        )
    return demos, obs, act


def demo_rivers(demos: Demonstrations) -> np.ndarray:
    """`(T,)` int32: each demonstration row's river, from its recorded `states["river"]` (a
    bank's), else 0."""
    river = None if demos.states is None else demos.states.get("river")
    if river is None:
        return np.zeros(demos.n_steps, np.int32)
    return np.asarray(river).reshape(demos.n_steps).astype(np.int32)


def check_in_space(obs: np.ndarray, space: Any, source: str) -> None:
    """DemoFormatError at the first value of `obs` `(T, ...)` outside `space`'s low/high
    (a space without bounds checks nothing)."""
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None:
        return
    shape = obs.shape[1:]
    low = np.broadcast_to(np.asarray(low, np.float64), shape)
    high = np.broadcast_to(np.asarray(high, np.float64), shape)
    outside = (obs < low) | (obs > high)
    if outside.any():
        row, *col = (int(i) for i in np.argwhere(outside)[0])
        at = tuple(col) if len(col) > 1 else col[0]
        raise DemoFormatError(
            f"{source}: 'obs' has value {float(obs[(row, *col)]):.6g} at row {row}, column {at}, "
            f"outside the env's observation space [{float(low[tuple(col)]):.6g}, "
            f"{float(high[tuple(col)]):.6g}] there: the env never observes it (recorded on "
            "another env or observation mode, or scaled otherwise?)"
        )


@dataclass(frozen=True)
class ExpertSetup:
    """Static parts of the synergy (network, demonstrations); methods are pure."""

    config: AlgorithmConfig
    env: Any
    env_params: Any
    action_spec: ActionSpec
    network: PolicyNet | None
    demo_obs: np.ndarray | None
    demo_act: np.ndarray | None
    lanes: LaneValues
    initial_weights: Any = None  # config.expert_init's weights, or None
    demo_river: Any = None  # (n,) int32 each demonstration row's river (`demo_rivers`)

    @classmethod
    def build(
        cls,
        config: AlgorithmConfig,
        env: Any,
        env_params: Any,
        action_spec: ActionSpec,
        lanes: LaneValues,
    ) -> ExpertSetup:
        """The setup for `config`, serving the program's `lanes`."""
        common = dict(
            config=config, env=env, env_params=env_params, action_spec=action_spec, lanes=lanes
        )
        if not lanes.any("has_expert"):
            return cls(network=None, demo_obs=None, demo_act=None, **common)
        demos, obs, act = load_demos_for(config, env, env_params)
        if len(obs) >= config.dataset_capacity:
            raise ValueError(
                f"config.dataset_capacity = {config.dataset_capacity}: expected more than the "
                f"{len(obs)} demonstration rows"
            )
        obs = buffer.stored_observations(obs, env.observation_space(env_params).dtype)
        net = PolicyNet(action_spec, tuple(config.bc_hidden), config.torso)
        weights = None
        if config.expert_init is not None:
            if config.torso != "mlp" or obs.ndim != 2:
                raise ValueError(
                    f"config.expert_init = {config.expert_init!r}: expected an env "
                    "with vector observations and the MLP torso"
                )
            weights = bc.load_expert_weights(
                config.expert_init, tuple(config.bc_hidden), obs.shape[1], action_spec.n_logits
            )
        return cls(
            network=net,
            demo_obs=obs,
            demo_act=act,
            initial_weights=weights,
            demo_river=demo_rivers(demos),
            **common,
        )

    def demonstrations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """`(obs, act, river)` that seed D_E, to pass to a program as arguments; None without
        an expert."""
        if self.demo_obs is None:
            return None
        river = self.demo_river
        river = np.zeros(len(self.demo_obs), np.int32) if river is None else river
        return self.demo_obs, self.demo_act, river

    def with_demonstrations(
        self, obs: jax.Array, act: jax.Array, river: jax.Array | None = None
    ) -> ExpertSetup:
        """This setup with `obs`, `act` and `river` (traced program arguments; None: this
        setup's rivers), so `init` and `initial_expert` do not bake the demonstrations in as
        constants."""
        want = self.demonstrations()
        if want is None or tuple(obs.shape) != want[0].shape or tuple(act.shape) != want[1].shape:
            raise ValueError(
                f"demonstrations of shapes {tuple(obs.shape)}, {tuple(act.shape)}: expected "
                f"those of this setup, {None if want is None else (want[0].shape, want[1].shape)}"
            )
        if river is None:
            river = want[2]
        elif tuple(river.shape) != want[2].shape:
            raise ValueError(
                f"demonstration rivers of shape {tuple(river.shape)}: expected {want[2].shape}"
            )
        return dataclasses.replace(self, demo_obs=obs, demo_act=act, demo_river=river)

    def init(self, key: jax.Array, hp: Hyperparams, expert: tuple | None = None) -> SynergyState:
        """The state at update 0; `expert` is `initial_expert(key, hp)` if already computed."""
        nan = jnp.float32(jnp.nan)
        common = dict(switched=jnp.bool_(False))
        if self._selects_by_advantage():
            common["rows_pending"] = jnp.int32(0)
        if not self.lanes.any("has_expert"):
            return SynergyState(
                w3=jnp.float32(0.0),
                expert_params=None,
                expert_opt_state=None,
                dataset=None,
                expert_accuracy=nan,
                best_expert_params=None,
                best_expert_return=nan,
                **common,
            )
        params, opt_state, accuracy = self.initial_expert(key, hp) if expert is None else expert
        has_expert = self.lanes.switch("has_expert", hp)
        return SynergyState(
            w3=lane_where(has_expert, hp.w3_init, jnp.float32(0.0)),
            expert_params=params,
            expert_opt_state=opt_state,
            dataset=self._initial_dataset(),
            expert_accuracy=lane_where(has_expert, accuracy, nan),
            best_expert_params=params,
            best_expert_return=lane_where(has_expert, jnp.float32(-jnp.inf), nan),
            **common,
        )

    def _initial_dataset(self) -> buffer.ExpertDataset:
        obs_dtype = self.env.observation_space(self.env_params).dtype
        return buffer.from_demonstrations(
            self.demo_obs, self.demo_act, self.config.dataset_capacity, obs_dtype, self.demo_river
        )

    def initial_expert(self, key: jax.Array, hp: Hyperparams) -> tuple[Any, Any, jax.Array]:
        """`(params, opt_state, accuracy)` of the expert at update 0; depends on `key`,
        `hp.bc_lr`, `hp.bc_ent_coef` only."""
        c = self.config
        k_init, k_train = jax.random.split(key)
        n = self.demo_obs.shape[0]
        params = self.network.init(k_init, jnp.zeros((1,) + self.demo_obs.shape[1:], jnp.float32))
        opt_state = bc.bc_optimizer(hp.bc_lr).init(params)
        dataset = self._initial_dataset()
        if self.initial_weights is not None:
            params = self.initial_weights
            opt_state = bc.bc_optimizer(hp.bc_lr).init(params)
            m = {
                "bc_accuracy": bc.accuracy(
                    params, self.network, dataset.obs[:n], dataset.act[:n], jnp.ones(n, jnp.float32)
                )
            }
        else:
            params, opt_state, m = bc.bc_train(
                self.network,
                params,
                opt_state,
                dataset,
                rows=jnp.arange(n),
                row_valid=jnp.ones(n, bool),
                key=k_train,
                epochs=c.bc_init_epochs,
                minibatch_size=c.bc_minibatch_size,
                lr=hp.bc_lr,
                ent_coef=hp.bc_ent_coef,
            )
        return params, opt_state, m["bc_accuracy"]

    def guide(
        self, state: SynergyState, batch: dict[str, jax.Array], key: jax.Array, hp: Hyperparams
    ) -> dict[str, jax.Array]:
        """PPO's batch with `expert_logits` and, where a lane filters, `action_weight`."""
        batch = dict(batch, expert_logits=self.targets(state, batch["obs"], key, hp))
        weights = self.action_filter_weights(
            batch["expert_logits"], batch["action"], batch["advantage"], hp
        )
        if weights is not None:
            batch["action_weight"] = weights
        return batch

    def mask_metrics(self, metrics: dict[str, jax.Array], hp: Hyperparams) -> dict[str, jax.Array]:
        """PPO's metrics with the action loss 0 (and its share NaN) in lanes without an expert."""
        has_expert = self.lanes.switch("has_expert", hp)
        metrics = dict(
            metrics, action_loss=lane_where(has_expert, metrics["action_loss"], jnp.float32(0))
        )
        if "action_share" in metrics:
            nan = jnp.float32(jnp.nan)
            metrics["action_share"] = lane_where(has_expert, metrics["action_share"], nan)
        return metrics

    def targets(
        self, state: SynergyState, obs: jax.Array, key: jax.Array, hp: Hyperparams
    ) -> jax.Array:
        """Action-loss target logits `(B, action_spec.n_logits)` for the batch `obs`."""
        logits = apply_rows(self.network, state.expert_params, obs)
        spec = self.action_spec
        dist = spec.distribution(logits)
        make = {
            "soft": lambda: jax.lax.stop_gradient(logits),
            "argmax": lambda: spec.one_hot(dist.mode()),
            "sample": lambda: spec.one_hot(dist.sample(seed=key)),
        }
        used = [t for t in ACTION_TARGETS if t in self.lanes.action_targets]
        if len(used) == 1:
            return make[used[0]]()
        out = make[used[0]]()
        for t in used[1:]:
            out = jnp.where(hp.action_target == ACTION_TARGETS.index(t), make[t](), out)
        return out

    def after_evaluation(
        self,
        state: SynergyState,
        agent: EvalResult | None,
        expert: EvalResult | None,
        hp: Hyperparams,
        *,
        retrain_key: jax.Array,
        retrain: bool = True,
    ) -> tuple[SynergyState, dict[str, jax.Array]]:
        """The synergy's step at an evaluation, given the episodes played (None where no lane
        has that network); returns the state and the `EXPERT_METRICS`. `retrain=False` leaves
        the retraining to `retrain_lanes` over the lanes whose `expert_retrained` is 1."""
        lanes = self.lanes
        nan = jnp.float32(jnp.nan)
        has_expert = lanes.switch("has_expert", hp)
        m = {k: nan for k in EXPERT_METRICS}
        m.update(rows_added=jnp.float32(0), expert_retrained=jnp.float32(0))
        if lanes.any("has_expert"):
            expert_mean = expert.returns.mean()
            m.update(
                expert_eval_return=lane_where(has_expert, expert_mean, nan),
                expert_eval_length=lane_where(has_expert, expert.lengths.mean(), nan),
            )
            better = lane_and(has_expert, expert_mean > state.best_expert_return)
            state = state.replace(
                best_expert_return=jnp.where(better, expert_mean, state.best_expert_return),
                best_expert_params=lane_select(
                    better, state.expert_params, state.best_expert_params
                ),
            )
            if agent is not None and lanes.w3_switches != {"never"}:
                state = self._switch_w3(state, hp, agent.returns.mean(), expert_mean)
        if lanes.any("grows_dataset"):
            grows = lanes.switch("grows_dataset", hp)
            grown, dm = self._grow_and_retrain(state, agent, hp, retrain_key, grows, retrain)
            state = _select_but_dataset(grows, grown, state)
            m.update({k: lane_where(grows, v, jnp.float32(0)) for k, v in dm.items()})
        if lanes.any("has_expert"):
            m.update(
                dataset_size=lane_where(has_expert, state.dataset.size().astype(jnp.float32), nan),
                expert_accuracy=lane_where(has_expert, state.expert_accuracy, nan),
            )
        return state, m

    def _switch_w3(self, state: SynergyState, hp: Hyperparams, agent_mean, expert_mean):
        """w3 after an evaluation, by each lane's `w3_switch` rule."""
        lanes = self.lanes
        active = lane_and(lanes.switch("ppo_updates", hp), lanes.switch("has_expert", hp))
        never = lanes.chooses("w3_switch", "never", hp)
        if not isinstance(never, bool):
            active = lane_and(active, ~never)
        switched = state.switched
        for rule in sorted(lanes.w3_switches - {"never"}, key=W3_SWITCHES.index):
            new = w3_switched(rule, state.switched, agent_mean, expert_mean, hp)
            switched = lane_where(lanes.chooses("w3_switch", rule, hp), new, switched)
        switched = lane_where(active, switched, state.switched)
        w3 = lane_where(active, jnp.where(switched, hp.w3_final, hp.w3_init), state.w3)
        return state.replace(switched=switched, w3=w3)

    def selects_by_returns(self) -> bool:
        """Whether evaluations must record the agent's trajectories (selection by returns)."""
        return self.lanes.any("grows_dataset") and bool(
            self.lanes.dataset_selections - {"advantage"}
        )

    def _selects_by_advantage(self) -> bool:
        """Whether some lane grows its dataset from the rollouts' advantages."""
        return self.lanes.any("grows_dataset") and bool(self.lanes.dataset_selections - {"returns"})

    def add_top_advantage(
        self,
        state: SynergyState,
        obs: jax.Array,
        act: jax.Array,
        adv: jax.Array,
        hp: Hyperparams,
        river: jax.Array | None = None,
    ) -> SynergyState:
        """Append the rollout's top-advantage rows (`obs` `(N, ...)`, `adv` `(N,)`, their
        `river` `(N,)`, None: 0) to D_E in lanes selecting by advantage; the expert retrains
        at the next evaluation."""
        if not self._selects_by_advantage():
            return state
        keep = top_advantage_mask(adv, hp.adv_top_fraction, hp.adv_min)
        returns_only = self.lanes.chooses("dataset_selection", "returns", hp)
        on = lane_and(lane_not(returns_only), self.lanes.switch("grows_dataset", hp))
        dataset, added = buffer.append(
            state.dataset,
            obs,
            act,
            keep,
            self.config.dedup,
            on=on,
            river=river,
            by_advantage=True,
        )
        grown = state.replace(
            dataset=dataset, rows_pending=state.rows_pending + added.astype(jnp.int32)
        )
        return _select_but_dataset(on, grown, state)

    def _grow_and_retrain(
        self,
        state: SynergyState,
        res,
        hp: Hyperparams,
        key: jax.Array,
        grows: bool | jax.Array,
        retrain: bool,
    ):
        """D_E grown where `grows` and, with `retrain`, the expert retrained where rows were
        added; the caller selects the other fields by `grows`."""
        c = self.config
        added = jnp.int32(0)
        dataset = state.dataset
        if self.selects_by_returns():
            good = res.returns > hp.t_reward  # whole trajectories above T_reward
            keep = (res.valid & good[:, None]).reshape(-1)
            advantage_only = self.lanes.chooses("dataset_selection", "advantage", hp)
            keep = lane_and(lane_not(advantage_only), keep)
            flat = lambda x: x.reshape((-1,) + x.shape[2:])
            # each episode's river (one per episode) on each of its steps
            river = (
                None
                if res.river is None
                else flat(jnp.broadcast_to(res.river[:, None], res.valid.shape))
            )
            dataset, added = buffer.append(
                dataset, flat(res.obs), flat(res.actions), keep, c.dedup, on=grows, river=river
            )
        if state.rows_pending is not None:
            added = added + state.rows_pending
            state = state.replace(rows_pending=jnp.int32(0))
        state = state.replace(dataset=dataset)
        if retrain:
            rows, row_valid = self._retraining_window(dataset, hp)
            retrained = lambda s: self._retrained(s, dataset, rows, row_valid, hp, key)  # noqa: E731
            state = jax.lax.cond(added > 0, retrained, lambda s: s, state)
        return state, {
            "rows_added": added.astype(jnp.float32),
            "expert_retrained": (added > 0).astype(jnp.float32),
        }

    def _retraining_window(
        self, dataset: buffer.ExpertDataset, hp: Hyperparams
    ) -> tuple[jax.Array, jax.Array]:
        """`(rows, valid)` the expert retrains on: the latest `bc_retrain_latest` rows, shared
        between the sources by `bc_retrain_advantage_share` where some lane selects by
        advantage (`buffer.latest_rows_mixed`; share 0: the latest rows)."""
        k = self.config.bc_retrain_latest
        if not self._selects_by_advantage():
            return buffer.latest_rows(dataset, k)
        return buffer.latest_rows_mixed(dataset, k, hp.bc_retrain_advantage_share)

    def _retrained(
        self,
        state: SynergyState,
        dataset: buffer.ExpertDataset,
        rows: jax.Array,
        row_valid: jax.Array,
        hp: Hyperparams,
        key: jax.Array,
    ) -> SynergyState:
        """One lane's expert after `bc_retrain_epochs` on `dataset[rows]` (where `row_valid`)."""
        c = self.config
        p, o, bm = bc.bc_train(
            self.network,
            state.expert_params,
            state.expert_opt_state,
            dataset,
            rows=rows,
            row_valid=row_valid,
            key=key,
            epochs=c.bc_retrain_epochs,
            minibatch_size=c.bc_minibatch_size,
            lr=hp.bc_lr,
            ent_coef=hp.bc_ent_coef,
            river_balance=self.lanes.balances_rivers(hp),
        )
        return state.replace(expert_params=p, expert_opt_state=o, expert_accuracy=bm["bc_accuracy"])

    def retrain_lanes(
        self, state: SynergyState, hp: Hyperparams, keys: jax.Array, due: jax.Array, most: int
    ) -> tuple[Any, Any, jax.Array]:
        """`(expert_params, expert_opt_state, expert_accuracy)` retrained where `due` `(L,)`
        (at most `most` true), training only `most` lanes; inputs and outputs carry the lane
        axis."""
        rows, row_valid = jax.vmap(self._retraining_window)(state.dataset, hp)
        picked = jnp.nonzero(due, size=most, fill_value=0)[0]  # (most,) lanes; fill: unused
        take = lambda tree: jax.tree.map(lambda x: x[picked], tree)  # noqa: E731
        subsets = buffer.rows_of(state.dataset, rows, lanes=picked)
        lane_rows = jnp.broadcast_to(jnp.arange(rows.shape[1]), (most, rows.shape[1]))
        sub_state = take(state.replace(dataset=None))
        trained = jax.vmap(self._retrained)(
            sub_state, subsets, lane_rows, row_valid[picked], take(hp), keys[picked]
        )
        slot = jnp.clip(jnp.cumsum(due) - 1, 0, most - 1)  # each due lane's place in `picked`

        def put_back(new, old):
            new = new[slot]
            return jnp.where(due.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)

        out = (trained.expert_params, trained.expert_opt_state, trained.expert_accuracy)
        kept = (state.expert_params, state.expert_opt_state, state.expert_accuracy)
        return jax.tree.map(put_back, out, kept)

    def action_filter_weights(
        self, expert_logits: jax.Array, action: jax.Array, adv: jax.Array, hp: Hyperparams
    ) -> jax.Array | None:
        """`(B,)` float32 weights of the action loss, or None when no lane filters (`advantage`:
        a Q-filter for a value-only critic, docs/next_steps.md)."""
        if "advantage" not in self.lanes.action_filters:
            return None
        choice = self.action_spec.distribution(expert_logits).mode()
        agrees = self.action_spec.matches(choice, action)
        weights = jnp.where(agrees, adv > 0, adv <= 0).astype(jnp.float32)
        on = self.lanes.chooses("action_filter", "advantage", hp)
        return lane_where(on, weights, jnp.ones_like(weights))


def _select_but_dataset(on: bool | jax.Array, new: SynergyState, old: SynergyState) -> SynergyState:
    """`lane_select(on, new, old)` on every field but the dataset, which is `new`'s (already
    unchanged where off), so two whole datasets are never kept to select from."""
    kept = lane_select(on, new.replace(dataset=None), old.replace(dataset=None))
    return kept.replace(dataset=new.dataset)


def w3_switched(
    rule: str, switched: jax.Array, agent_mean: jax.Array, expert_mean: jax.Array, hp: Hyperparams
) -> jax.Array:
    """Whether w3 is at w3_final after an evaluation, by `rule` (`AlgorithmConfig.w3_switch`);
    a NaN comparison changes nothing."""
    if rule == "beat_expert":
        return switched | (agent_mean > expert_mean)
    if rule == "threshold":
        return switched | (agent_mean > hp.w3_switch_return)
    if rule == "follow":
        agent_leads = agent_mean > expert_mean + hp.w3_hysteresis
        expert_leads = expert_mean > agent_mean + hp.w3_hysteresis
        return jnp.where(agent_leads, True, jnp.where(expert_leads, False, switched))
    raise ValueError(f"w3 rule {rule!r}: expected one of {W3_SWITCHES[:2] + W3_SWITCHES[3:]}")


def top_advantage_mask(adv: jax.Array, top_fraction: jax.Array, min_adv: jax.Array) -> jax.Array:
    """`(N,)` bool: the `floor(top_fraction * N)` largest of `adv` `(N,)` (ties: earlier
    first) that exceed `min_adv`."""
    n = adv.shape[0]
    k = jnp.floor(top_fraction * n).astype(jnp.int32)
    order = jnp.argsort(-adv, stable=True)
    rank = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    return (rank < k) & (adv > min_adv)
