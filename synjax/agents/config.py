"""The training configuration: frozen dataclasses, the single source of truth.

`TrainConfig` is the flat union of `AlgorithmConfig` (what `make_train` reads), `RunConfig` and
`ClusterConfig`. Its fields are static, traced (`traced(default)`: `Hyperparams`, vmapped like
seeds) or lane fields; the CLI is generated from it by tyro, each field's docstring below its
`--help` text. The kinds of fields, sweeps and presets: docs/configuration.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import jax
import jax.numpy as jnp
from flax import struct

from synjax.data.demos import human_demonstration_ids, human_demonstrations_path
from synjax.registry import known_ids, make, parse_env_options

Method = Literal["ppo", "static_bc", "ppo_static_bc", "ppo_dynamic_bc"]
ActionTarget = Literal["soft", "argmax", "sample"]
W3Switch = Literal["beat_expert", "threshold", "never", "follow"]
DatasetSelection = Literal["returns", "advantage", "both"]
ActionFilter = Literal["none", "advantage"]
DEMO_SOURCES: tuple[str, ...] = ("auto", "human", "scripted")  # besides a file's path
METHODS: tuple[str, ...] = get_args(Method)
ACTION_TARGETS: tuple[str, ...] = get_args(ActionTarget)
W3_SWITCHES: tuple[str, ...] = get_args(W3Switch)
DATASET_SELECTIONS: tuple[str, ...] = get_args(DatasetSelection)
ACTION_FILTERS: tuple[str, ...] = get_args(ActionFilter)
# What `log` may name besides metrics.csv (synjax.runner.loggers writes them).
LOGGERS: tuple[str, ...] = ("tensorboard", "wandb")
# What each method runs: PPO updates of the agent, a BC expert (guiding it and evaluated), the
# expert's dataset grown at evaluations and the expert retrained. The one place this is said.
METHOD_SWITCHES: dict[str, dict[str, bool]] = {
    "ppo": {"ppo_updates": True, "has_expert": False, "grows_dataset": False},
    "static_bc": {"ppo_updates": False, "has_expert": True, "grows_dataset": False},
    "ppo_static_bc": {"ppo_updates": True, "has_expert": True, "grows_dataset": False},
    "ppo_dynamic_bc": {"ppo_updates": True, "has_expert": True, "grows_dataset": True},
}


def traced(default: float) -> Any:
    """A traced field of `AlgorithmConfig`: a number that enters the compiled program as an array
    (a field of `Hyperparams`), so values of it over the lanes of a sweep share one program."""
    return dataclasses.field(default=default, metadata={"traced": True})


@dataclass(frozen=True)
class AlgorithmConfig:
    """What a trainer needs (`make_train` reads nothing else): the env, the method, the seeds,
    PPO, evaluation, the BC expert and the synergy."""

    # --- what to train -------------------------------------------------------------------
    env_id: str = "CliffCircular-v0"
    """Environment id: a synjax id (CliffCircular-v0, River-v0, ...) or any gymnax id."""
    env_kwargs: tuple[str, ...] = ()
    """Options for synjax.make as KEY=VALUE (VALUE read as JSON, else a string), e.g. obs_mode=state img_size=64."""
    method: Method = "ppo_dynamic_bc"
    """ppo | static_bc (BC expert only, no RL) | ppo_static_bc | ppo_dynamic_bc (the paper's)."""
    total_steps: int = 100_000
    """Environment steps per seed (rounded down to whole updates)."""
    n_seeds: int = 4
    """Seeds trained at once (vmapped; sharded over devices when several are visible)."""
    seed: int = 0
    """Base random seed; seed i of the sweep uses fold_in(PRNGKey(seed), seed_offset + i)."""
    seed_offset: int = 0
    """Index of this run's first seed in its family of seeds: the n_seeds seeds from seed_offset on, so one sweep can run in pieces (on several machines or in several sittings) whose lanes are those of the whole, e.g. n_seeds 2 at seed_offset 0 and n_seeds 3 at 2 for a sweep of 5 seeds."""

    obs_history: int = 1
    """Observations the agent and the expert see at once: the current one and the obs_history - 1 before it (synjax.envs.history; 1: the env's own observation)."""
    action_history: int = 0
    """Past actions, one-hot, added to the observation (synjax.envs.history)."""

    # --- PPO: static ---------------------------------------------------------------------
    n_envs: int = 16
    """Parallel environments per seed."""
    rollout_steps: int = 1024
    """Environment steps per PPO update, over all envs (n_steps per env = rollout_steps / n_envs)."""
    minibatch_size: int = 64
    """Transitions per minibatch; must divide rollout_steps."""
    update_epochs: int = 10
    """Passes over the rollout per update."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of the policy and of the value MLP (separate networks)."""
    torso: Literal["mlp", "cnn"] = "mlp"
    """Observation torso: mlp for vectors, cnn for images (H, W, C)."""
    anneal_lr: bool = False
    """Anneal the learning rate linearly to 0 over training."""
    clip_value: bool = False
    """Clip the value loss with clip_eps: max of the clipped and unclipped squared errors (OpenAI baselines / cleanrl form)."""
    normalize_advantage: bool = True
    """Normalise advantages per minibatch (SB3 default)."""

    # --- PPO: traced ---------------------------------------------------------------------
    lr: float = traced(3e-4)
    """Adam learning rate (traced)."""
    gamma: float = traced(0.99)
    """Discount (traced)."""
    gae_lambda: float = traced(0.95)
    """GAE lambda (traced)."""
    clip_eps: float = traced(0.2)
    """PPO clip range (traced)."""
    ent_coef: float = traced(0.0)
    """Entropy bonus coefficient (traced)."""
    vf_coef: float = traced(0.5)
    """Value-loss coefficient (traced)."""
    max_grad_norm: float = traced(0.5)
    """Global gradient-norm clip (traced)."""

    # --- evaluation (static) -------------------------------------------------------------
    eval_interval: int = 10_000
    """Evaluate agent (and expert) every this many env steps (0: never)."""
    n_eval_episodes: int = 20
    """Evaluation episodes, run in parallel on their own env states."""
    eval_greedy: bool = True
    """Evaluate with the argmax action (SB3 evaluate_policy's default, as the reference code did); --no-eval-greedy samples."""
    eval_max_steps: int = 0
    """Step limit of an evaluation episode (0: the env's max_steps_in_episode)."""
    eval_episodes_per_slot: int = 1
    """Evaluation episodes per env slot, on average (a divisor of n_eval_episodes): an evaluation plays every seed's agent and expert episodes in one pool of (their number / this) slots, each taking the next unplayed episode when its own ends (synjax.agents.evaluation.evaluate_pool); fewer slots step fewer envs past the last episodes' ends, more finish sooner; 1: one slot per episode."""

    # --- BC expert and the synergy (static) ----------------------------------------------
    demos: str | None = "auto"
    """Demonstrations: 'human' (the paper's human demonstrations, shipped for CliffCircular), 'scripted' (the scripted demonstrator), a path to an .npz file (synjax format), or 'auto': human where shipped, else scripted. (None, in older run directories, is scripted.)"""
    expert_init: str | None = None
    """Start the BC expert from these weights (.npz: hidden_i_kernel / hidden_i_bias per hidden layer, logits_kernel / logits_bias, x @ kernel + bias; e.g. the paper's shared/data/paper_bc_expert_cliff.npz) instead of training it on the demonstrations: the initial BC training is skipped (bc_init_epochs unused); the demonstrations still fill its dataset."""
    n_demo_episodes: int = 100
    """Episodes generated by the scripted demonstrator (demos 'scripted', or 'auto' without human ones)."""
    bc_hidden: tuple[int, ...] = (32, 32)
    """Hidden sizes of the BC expert's MLP."""
    bc_minibatch_size: int = 32
    """BC minibatch size."""
    bc_init_epochs: int = 50
    """Epochs of the initial BC training on the demonstrations."""
    bc_retrain_epochs: int = 20
    """Epochs of each expert retraining (ppo_dynamic_bc)."""
    bc_retrain_latest: int = 2000
    """Retrain the expert on the latest this many transitions of the dataset."""
    dataset_capacity: int = 20_000
    """Rows of the expert dataset (demonstrations + appended); oldest appended rows go first."""
    dedup: bool = True
    """Remove duplicate (observation, action) transitions from the dataset."""
    action_target: ActionTarget = "soft"
    """Action-loss target: the expert's full distribution (paper), its argmax or a sample (reference code)."""
    w3_switch: W3Switch = "beat_expert"
    """When w3 drops to w3_final: for good once the agent's mean evaluation return beats the expert's (paper) or w3_switch_return (threshold, the reference code); never; or follow: w3_final while the agent leads the expert by more than w3_hysteresis, back to w3_init when the expert leads by more than that, unchanged in between."""
    dataset_selection: DatasetSelection = "returns"
    """What grows the expert's dataset (ppo_dynamic_bc): returns (the paper: whole evaluation trajectories with return above t_reward); advantage (each training rollout's transitions with the highest GAE advantages: the top adv_top_fraction of them, if above adv_min); or both."""
    action_filter: ActionFilter = "none"
    """Where the action loss applies: none (every rollout state, the paper) or advantage (a Q-filter estimated from the rollout: where the agent's sampled action is the expert's choice and its GAE advantage is positive, or is another action and its advantage is not)."""
    bc_river_balance: bool = False
    """Retrain the expert (ppo_dynamic_bc) with each row weighted by the inverse of its river's number of rows among the rows it trains on (normalised to a mean weight of 1), so that every river present counts the same however many rows it has (a bank's rivers, River-procgen-v0; one river elsewhere: no change). A lane field: balanced and unbalanced lanes share one program."""

    # --- BC / synergy: traced ------------------------------------------------------------
    w3_init: float = traced(1.0)
    """Action-loss weight until the switch (traced)."""
    w3_final: float = traced(0.2)
    """Action-loss weight after the switch (traced)."""
    w3_switch_return: float = traced(18.0)
    """Mean evaluation return that triggers the switch when w3_switch=threshold (traced)."""
    t_reward: float = traced(18.0)
    """Evaluation trajectories with return above this join the expert dataset (traced)."""
    bc_lr: float = traced(1e-3)
    """BC Adam learning rate (traced)."""
    bc_ent_coef: float = traced(1e-3)
    """BC entropy bonus weight (traced)."""
    w3_hysteresis: float = traced(1.0)
    """Return margin by which one side must lead the other before w3_switch=follow moves w3 (traced)."""
    adv_top_fraction: float = traced(0.05)
    """dataset_selection advantage/both: the fraction of each rollout's transitions selected (those with the highest GAE advantages; traced)."""
    adv_min: float = traced(0.0)
    """dataset_selection advantage/both: a selected transition's GAE advantage must also exceed this (traced)."""
    bc_retrain_advantage_share: float = traced(0.0)
    """dataset_selection advantage/both: the share of the expert's retraining window (the latest bc_retrain_latest rows) kept for rows of the advantage selection: the newest round(share * bc_retrain_latest) of them (fewer where fewer exist), the rest the newest other rows (demonstrations, evaluation trajectories; more advantage rows where those run short), so that an evaluation that appends a window's worth of trajectories does not push the advantage rows out; 0: the latest rows whatever their source (traced)."""

    # ------------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Rollout length per env."""
        return self.rollout_steps // self.n_envs

    @property
    def n_minibatches(self) -> int:
        return self.rollout_steps // self.minibatch_size

    @property
    def n_updates(self) -> int:
        return self.total_steps // self.rollout_steps

    @property
    def uses_expert(self) -> bool:
        return METHOD_SWITCHES[self.method]["has_expert"]

    @property
    def uses_ppo(self) -> bool:
        return METHOD_SWITCHES[self.method]["ppo_updates"]

    @property
    def grows_dataset(self) -> bool:
        return METHOD_SWITCHES[self.method]["grows_dataset"]

    def env_options(self) -> dict:
        """`env_kwargs` as a dict for `synjax.make(env_id, **options)`."""
        return parse_env_options(self.env_kwargs, "config.env_kwargs item")

    def make_env(self, env_id: str | None = None):
        """`synjax.make(env_id, **env_options())` -> (env, env_params), with the observation
        history (`obs_history`, `action_history`) wrapped around it; `env_id` defaults to the
        config's (another id gives e.g. the held-out river under the same options)."""
        # Imported here: synjax.envs loads gymnax, which starts the JAX backend, and importing
        # the trainer must not, so that the CLI can still split the CPU into devices.
        from synjax.envs.history import with_history

        env, params = make(self.env_id if env_id is None else env_id, **self.env_options())
        env = with_history(env, params, obs_k=self.obs_history, action_k=self.action_history)
        return env, params

    def demos_path(self) -> Path | None:
        """The demonstration file this config trains its expert on, or None for the scripted
        demonstrator (`demos`: 'human', 'auto' where human ones are shipped, or a path)."""
        if self.demos in (None, "scripted"):
            return None
        if self.demos == "auto":
            known = self.env_id in human_demonstration_ids()
            return human_demonstrations_path(self.env_id) if known else None
        if self.demos == "human":
            return human_demonstrations_path(self.env_id)
        return Path(self.demos)

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        d = json.loads(text)
        for k in ("hidden", "bc_hidden", "env_kwargs", "log"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def hyperparams(self) -> Hyperparams:
        """The traced fields and the lane switches as an array pytree (scalars; stack them for
        a sweep)."""
        return Hyperparams(
            **{k: jnp.float32(getattr(self, k)) for k in TRACED_FIELDS},
            ppo_updates=jnp.bool_(self.uses_ppo),
            has_expert=jnp.bool_(self.uses_expert),
            grows_dataset=jnp.bool_(self.grows_dataset),
            action_target=jnp.int32(ACTION_TARGETS.index(self.action_target)),
            w3_rule=jnp.int32(W3_SWITCHES.index(self.w3_switch)),
            dataset_selection=jnp.int32(DATASET_SELECTIONS.index(self.dataset_selection)),
            action_filter=jnp.int32(ACTION_FILTERS.index(self.action_filter)),
            bc_river_balance=jnp.bool_(self.bc_river_balance),
        )


@dataclass(frozen=True)
class RunConfig:
    """How the runner runs a training (`synjax.runner`): chunks, the run directory and its
    checkpoints, progress, non-finite values, the CPU device split, the loggers. None of it
    changes what is trained (a run in 1 chunk and in 10 is identical)."""

    chunk_updates: int = 10
    """PPO updates per jitted call; between calls: progress, metrics.csv, checkpoint."""
    run_dir: str | None = None
    """Where to write config/metrics/summary/checkpoints/curves (None: runs/<env>-<method>-<time>)."""
    checkpoint: bool = True
    """Checkpoint the full training carry after every chunk (orbax, atomic)."""
    progress: bool = True
    """Show a progress bar."""
    on_weak_expert: Literal["stop", "warn"] = "stop"
    """When an initial BC expert fits its own demonstrations no better than always answering their majority action (a fit that collapsed): 'stop' the run before training, naming the seeds and the accuracies; 'warn' and go on."""
    on_nonfinite: Literal["stop", "warn"] = "stop"
    """When a seed's parameters stop being finite (metric params_finite = 0): 'stop' the run at that chunk, naming the seed, the update and the quantity, keeping the last finite checkpoint; 'warn' and go on."""
    devices: int = 0
    """CPU devices to split the seeds over (0: one per core, at most one per seed; only on CPU and when XLA_FLAGS is unset; a seed count they do not divide is padded)."""
    log: tuple[str, ...] = ()
    """Also log metrics.csv's scalars, once per chunk: tensorboard (tensorboardX, in RUN_DIR/tensorboard/) and/or wandb (Weights & Biases, offline unless WANDB_MODE says otherwise, in RUN_DIR/wandb/); --log tensorboard wandb or --log tensorboard,wandb. Needs pip install 'synjax[log]'. A resume may add or drop one (--log alone: none)."""

    @property
    def loggers(self) -> tuple[str, ...]:
        """The names `log` gives (its comma form split), each once, in order."""
        names = (n.strip() for item in self.log for n in item.split(","))
        return tuple(dict.fromkeys(n for n in names if n))


@dataclass(frozen=True)
class ClusterConfig:
    """Several processes, one run (`--distributed`, `jax.distributed.initialize`)."""

    distributed: bool = False
    """Call jax.distributed.initialize() (coordinator/process count/id from the flags below or the environment)."""
    coordinator_address: str | None = None
    """Multi-host: coordinator host:port (else from the environment)."""
    num_processes: int | None = None
    """Multi-host: number of processes (else from the environment)."""
    process_id: int | None = None
    """Multi-host: this process's id (else from the environment)."""


@dataclass(frozen=True)
class TrainConfig(ClusterConfig, RunConfig, AlgorithmConfig):
    """PPO / PPO+BC training (defaults: the paper's PPO+DynamicBC on CliffCircular, 4 seeds, 16 envs).

    The union of `AlgorithmConfig`, `RunConfig` and `ClusterConfig`, in that field order: the
    CLI's flags and `config.json` are its flat fields.
    """

    def algorithm(self) -> AlgorithmConfig:
        """The algorithm's part alone (what `make_train` needs)."""
        return AlgorithmConfig(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(AlgorithmConfig)}
        )


TRACED_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(TrainConfig) if f.metadata.get("traced")
)


@struct.dataclass
class Hyperparams:
    """The traced hyperparameters of a run (`TRACED_FIELDS`, float32) and its lane switches
    (`synjax.agents.lanes.LANE_SWITCHES`), as arrays: scalars, or with a leading lane axis (a
    sweep). A pytree: it enters jit as arrays, so one program serves every value."""

    lr: jax.Array
    gamma: jax.Array
    gae_lambda: jax.Array
    clip_eps: jax.Array
    ent_coef: jax.Array
    vf_coef: jax.Array
    max_grad_norm: jax.Array
    w3_init: jax.Array
    w3_final: jax.Array
    w3_switch_return: jax.Array
    t_reward: jax.Array
    bc_lr: jax.Array
    bc_ent_coef: jax.Array
    w3_hysteresis: jax.Array
    adv_top_fraction: jax.Array
    adv_min: jax.Array
    bc_retrain_advantage_share: jax.Array
    # the lane switches
    ppo_updates: jax.Array  # bool: PPO trains the agent
    has_expert: jax.Array  # bool: a BC expert guides it, and is evaluated
    grows_dataset: jax.Array  # bool: evaluations grow the expert's dataset and retrain it
    action_target: jax.Array  # int32: index into ACTION_TARGETS
    w3_rule: jax.Array  # int32: index into W3_SWITCHES
    dataset_selection: jax.Array  # int32: index into DATASET_SELECTIONS
    action_filter: jax.Array  # int32: index into ACTION_FILTERS
    bc_river_balance: jax.Array  # bool: the expert's retraining weighs the rivers equally

    def broadcast(self, n: int) -> Hyperparams:
        """Every field with a leading (lane) axis of length n; fields that have one stay."""
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,)) if jnp.ndim(x) == 0 else x, self)


PRESETS: dict[str, TrainConfig] = {
    # The paper's / SB3's PPO exactly: one env, 1024 steps per update, minibatch 64, 10 epochs.
    "paper": TrainConfig(n_envs=1),
    # The default: the same PPO hyperparameters, rollouts collected by 16 envs.
    "default": TrainConfig(),
    # Faster wall-clock: more envs, bigger minibatches, fewer epochs (purejaxrl-like).
    "fast": TrainConfig(n_envs=64, rollout_steps=4096, minibatch_size=512, update_epochs=4),
}


def validate(config: TrainConfig) -> None:
    """Raise ValueError naming the field for any invalid value, before anything compiles.

    The checks read the configuration alone (and the files it names); no env is built. Whether
    `env_kwargs` build the env is checked where the env is built (`check_env`)."""

    def bad(name: str, expected: str) -> None:
        raise ValueError(f"config.{name} = {getattr(config, name)!r}: expected {expected}")

    positive = [
        "total_steps",
        "n_seeds",
        "n_envs",
        "rollout_steps",
        "minibatch_size",
        "update_epochs",
        "n_eval_episodes",
        "chunk_updates",
        "bc_minibatch_size",
        "bc_retrain_latest",
        "dataset_capacity",
        "n_demo_episodes",
        "obs_history",
        "eval_episodes_per_slot",
    ]
    for name in positive:
        v = getattr(config, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            bad(name, "a positive int")
    for name in (
        "eval_interval",
        "eval_max_steps",
        "bc_init_epochs",
        "bc_retrain_epochs",
        "devices",
        "action_history",
        "seed_offset",
    ):
        v = getattr(config, name)
        if not isinstance(v, int) or v < 0:
            bad(name, "a non-negative int")
    for name, values in (
        ("method", METHODS),
        ("w3_switch", W3_SWITCHES),
        ("dataset_selection", DATASET_SELECTIONS),
        ("action_filter", ACTION_FILTERS),
        ("action_target", ACTION_TARGETS),
    ):
        if getattr(config, name) not in values:
            bad(name, f"one of {values}")
    # The trainer counts env steps in int32 (update * rollout_steps) and folds the seed index
    # into the key as a uint32; jax takes a seed of 64 bits.
    if config.total_steps >= 2**31:
        bad("total_steps", "at most 2**31 - 1 = 2147483647 env steps per seed (counted in int32)")
    if not isinstance(config.seed, int) or not -(2**63) <= config.seed < 2**63:
        bad("seed", "an int of at most 64 bits (-2**63 to 2**63 - 1)")
    if config.seed_offset + config.n_seeds > 2**32:
        bad(
            "seed_offset",
            f"at most 2**32 - n_seeds = {2**32 - config.n_seeds} (seed indices are uint32)",
        )
    if config.rollout_steps % config.n_envs:
        bad("rollout_steps", f"a multiple of n_envs={config.n_envs}")
    if config.rollout_steps % config.minibatch_size:
        bad("minibatch_size", f"a divisor of rollout_steps={config.rollout_steps}")
    if config.total_steps < config.rollout_steps and config.uses_ppo:
        bad("total_steps", f">= rollout_steps={config.rollout_steps} (at least one update)")
    if not config.hidden or any(h < 1 for h in config.hidden):
        bad("hidden", "a non-empty tuple of positive ints")
    if not config.bc_hidden or any(h < 1 for h in config.bc_hidden):
        bad("bc_hidden", "a non-empty tuple of positive ints")
    for name in TRACED_FIELDS:
        v = getattr(config, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            bad(name, "a finite number")
    if not isinstance(config.bc_river_balance, bool):
        bad("bc_river_balance", "True or False")
    for name in ("on_nonfinite", "on_weak_expert"):
        if getattr(config, name) not in ("stop", "warn"):
            bad(name, "'stop' or 'warn'")
    if not isinstance(config.log, tuple) or not all(isinstance(n, str) for n in config.log):
        bad("log", f"a tuple of logger names among {LOGGERS}")
    unknown = [n for n in config.loggers if n not in LOGGERS]
    if unknown:
        bad("log", f"logger names among {LOGGERS} ({unknown[0]!r} is none of them)")
    for name in ("lr", "bc_lr"):
        if not getattr(config, name) > 0:
            bad(name, "> 0")
    for name in ("gamma", "gae_lambda"):
        if not 0 <= getattr(config, name) <= 1:
            bad(name, "in [0, 1]")
    for name in ("clip_eps", "max_grad_norm"):
        if not getattr(config, name) > 0:
            bad(name, "> 0")
    for name in ("ent_coef", "vf_coef", "w3_init", "w3_final", "bc_ent_coef", "w3_hysteresis"):
        if not getattr(config, name) >= 0:
            bad(name, ">= 0")
    if (
        isinstance(config.eval_episodes_per_slot, int)
        and config.eval_episodes_per_slot > 0
        and config.n_eval_episodes % config.eval_episodes_per_slot
    ):
        bad("eval_episodes_per_slot", f"a divisor of n_eval_episodes={config.n_eval_episodes}")
    if not 0 <= config.adv_top_fraction <= 1:
        bad("adv_top_fraction", "in [0, 1]")
    if not 0 <= config.bc_retrain_advantage_share <= 1:
        bad("bc_retrain_advantage_share", "in [0, 1]")
    if config.bc_retrain_advantage_share > 0 and config.dataset_selection == "returns":
        bad(
            "bc_retrain_advantage_share",
            "0 with dataset_selection 'returns' (no row comes from the advantage selection)",
        )
    if config.method == "static_bc" and config.eval_interval == 0:
        bad("eval_interval", "> 0 for static_bc (its results are its evaluations)")
    if config.method == "ppo_dynamic_bc" and config.eval_interval == 0:
        bad("eval_interval", "> 0 for ppo_dynamic_bc (the dataset grows at evaluations)")
    if config.expert_init is not None and not Path(config.expert_init).is_file():
        bad("expert_init", "the path of an existing .npz of expert weights")
    if (
        config.method in ("static_bc", "ppo_dynamic_bc")
        and config.eval_interval > config.total_steps
    ):
        bad(
            "eval_interval",
            f"at most total_steps={config.total_steps} for {config.method} "
            "(else no evaluation ever happens)",
        )
    ids = known_ids()
    if config.env_id not in ids:
        bad("env_id", f"one of {ids}")
    if config.demos == "human" and config.env_id not in human_demonstration_ids():
        bad(
            "demos",
            f"'scripted', 'auto' or a path: human demonstrations are shipped only for "
            f"{human_demonstration_ids()}",
        )
    if (
        config.demos not in DEMO_SOURCES
        and config.demos is not None
        and not Path(config.demos).is_file()
    ):
        bad("demos", f"one of {DEMO_SOURCES} or the path of an existing .npz file")


# Fields a run's config.json may lack because it was written before they existed, each with
# the reason its default is the behaviour that run had (anything else missing is an error).
ADDED_LATER: dict[str, str] = {
    "seed_offset": "0, the first seeds of the family",
    "obs_history": "1, the env's own observation",
    "action_history": "0, no past actions",
    "eval_episodes_per_slot": "1, one slot per evaluation episode",
    "expert_init": "None, the expert trained on its demonstrations",
    "dataset_selection": "'returns', the paper's dataset growth",
    "action_filter": "'none', the action loss on every rollout state",
    "adv_top_fraction": "unused with dataset_selection 'returns'",
    "adv_min": "unused with dataset_selection 'returns'",
    "w3_hysteresis": "unused unless w3_switch 'follow', which came with it",
    "on_nonfinite": "'stop', as before it could be chosen",
    "on_weak_expert": "'stop' (checked only when a run starts, not on resume)",
    "log": "(), no logger besides metrics.csv",
    "bc_river_balance": "False, the expert retrained on its rows unweighted",
    "bc_retrain_advantage_share": "0.0, the expert retrained on the latest rows whatever their source",
}


def config_from_json(text: str, source: str) -> TrainConfig:
    """A run's saved configuration (`config.json`, a `sweep.json` entry), checked as a resumed
    run needs it: not JSON, an unknown key, a missing key (but `ADDED_LATER`'s, each a warning
    that says what its default means) or an invalid value is a ValueError naming `source`."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not JSON ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object of config fields")
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {', '.join(unknown)}: expected {names}")
    missing = [n for n in names if n not in d]
    silent = [n for n in missing if n not in ADDED_LATER]
    if silent:
        raise ValueError(
            f"{source}: no {', '.join(silent)}: a resumed run keeps the settings it was trained "
            "with, and these are not recorded; put them back as they were"
        )
    for name in missing:
        print(
            f"warning: {source}: no {name} (written before synjax had it): taking its "
            f"default, {ADDED_LATER[name]}",
            file=sys.stderr,
        )
    try:
        config = TrainConfig.from_json(text)
        validate(config)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: {e}") from None
    return config


def check_env(config: TrainConfig) -> None:
    """Raise ValueError naming `env_kwargs` when the configured env does not build (an option
    the env does not take, or a value it refuses). Builds the env (`TrainConfig.make_env`,
    cached by the registry), which starts the JAX backend: the runner calls it after the CPU
    devices are chosen and before it claims a run directory."""
    try:
        config.make_env()
    except (ValueError, TypeError, NotImplementedError) as e:
        raise ValueError(f"config.env_kwargs = {config.env_kwargs!r}: {e}") from e


__all__ = [
    "TrainConfig",
    "Hyperparams",
    "TRACED_FIELDS",
    "PRESETS",
    "METHODS",
    "METHOD_SWITCHES",
    "LOGGERS",
    "validate",
    "check_env",
    "config_from_json",
    "ADDED_LATER",
]
