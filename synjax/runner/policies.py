"""Trained policies read back from a run directory or an experiment's results folder.

`read_policy` restores one seed's agent or expert, best or final weights, from the newest
checkpoint (only those weights: the rest of the training carry is left on disk), or from a
policy folder `save_policy` wrote (one policy, kilobytes, to share); `load_policy` makes it
the jitted obs -> action function a Gymnasium user calls. The rules (which folder, which seed,
which env fits): docs/evaluation.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from synjax.agents.config import TrainConfig, config_from_json
from synjax.agents.networks import ActionSpec, ActorCritic, PolicyNet
from synjax.runner.run_dir import CONFIG_NAME, SWEEP_NAME, _write_atomic, sweep_configs

WEIGHTS = ("best", "final")
POLICIES = ("agent", "expert")
# A policy folder (`save_policy`): what the policy is, and its weights (flax msgpack)
POLICY_FILE = "policy.json"
PARAMS_FILE = "params.msgpack"
POLICY_FORMAT = "synjax-policy-1"
# Where each policy's weights sit in the checkpointed training carry (`TrainCarry`), and the
# best evaluation during training its best weights were kept at.
_PARAMS = {
    ("final", "agent"): ("ppo", "params"),
    ("best", "agent"): ("evaluation", "best_agent_params"),
    ("final", "expert"): ("synergy", "expert_params"),
    ("best", "expert"): ("synergy", "best_expert_params"),
}
_BEST_RETURN = {
    "agent": ("evaluation", "best_agent_return"),
    "expert": ("synergy", "best_expert_return"),
}


@dataclass(frozen=True)
class SavedPolicy:
    """One trained policy: seed `seed` of configuration `name` (\"\" in a run directory) of
    the run in `source`, its `weights` after `updates` updates. `best_return`: that seed's
    best evaluation return during training (NaN where none ran). `obs_shape`, `obs_dtype`,
    `action_spec`: the spaces of the env it was trained on (its observation history
    included), which an env it plays must have."""

    source: Path
    name: str
    config: TrainConfig
    policy: str
    weights: str
    seed: int
    updates: int
    best_return: float
    network: Any  # ActorCritic (agent) or PolicyNet (expert)
    params: Any
    action_spec: ActionSpec
    obs_shape: tuple[int, ...]
    obs_dtype: Any

    def apply(self, params: Any, obs: jax.Array) -> jax.Array:
        """Logits `(..., n_logits)` of `params` (this network's) for `obs`: a `PolicyGroups`
        apply (synjax.agents.evaluation)."""
        out = self.network.apply(params, obs)
        return out[0] if self.policy == "agent" else out

    def greedy_action(self, obs: jax.Array) -> jax.Array:
        """The most likely action for one observation or a batch of them."""
        single = tuple(obs.shape) == self.obs_shape
        batch = obs[None] if single else obs
        action = self.action_spec.distribution(self.apply(self.params, batch)).mode()
        return action[0] if single else action

    def label(self) -> str:
        """What it is, in one line: source, configuration, seed, weights."""
        where = f"{self.source}" + (f" [{self.name}]" if self.name else "")
        best = "" if math.isnan(self.best_return) else f", best evaluation {self.best_return:.2f}"
        return (
            f"{where}: {self.config.method} {self.policy}, seed {self.seed}, {self.weights} "
            f"weights (checkpoint after {self.updates} updates{best})"
        )

    def check_env(self, env: Any, env_params: Any, what: str) -> None:
        """A ValueError naming `what` when the env's spaces are not this policy's."""
        space = env.observation_space(env_params)
        shape, dtype = tuple(space.shape), jnp.dtype(space.dtype)
        spec = ActionSpec.of(env.action_space(env_params))
        if (shape, dtype, spec) != (self.obs_shape, jnp.dtype(self.obs_dtype), self.action_spec):
            raise ValueError(
                f"{what}: observations {shape} {dtype} and actions {spec.dims}, but the policy "
                f"was trained on {self.config.env_id} with observations {self.obs_shape} "
                f"{jnp.dtype(self.obs_dtype)} and actions {self.action_spec.dims}: give the "
                "env options it was trained with (e.g. --env-kwargs obs_mode=...)"
            )


def locate_run(path: str | os.PathLike, config: str | None = None):
    """`(root, name, configs)`: the folder holding the checkpoints, the configuration's name
    (\"\" for a run directory) and every configuration there by name, in lane order. `path`
    is a run directory, a sweep's (an experiment's results folder) with `config` naming one
    of its configurations (needed where it has several), or one configuration's folder in it."""
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"{path}: no such run directory")
    if (path / SWEEP_NAME).is_file():
        configs = sweep_configs(path)
        if config is None and len(configs) > 1:
            raise ValueError(
                f"{path} holds {len(configs)} configurations: choose one with --config "
                f"({', '.join(configs)})"
            )
        name = next(iter(configs)) if config is None else config
        if name not in configs:
            raise ValueError(
                f"--config {name}: not a configuration of {path} (it has {', '.join(configs)})"
            )
        return path, name, configs
    if (path / CONFIG_NAME).is_file():
        parent = path.parent
        if (parent / SWEEP_NAME).is_file() and not (path / "checkpoints").exists():
            if config not in (None, path.name):
                raise ValueError(f"--config {config}: {path} is configuration {path.name!r}")
            return locate_run(parent, path.name)
        if config is not None:
            raise ValueError(f"--config {config}: {path} is a run directory of one configuration")
        text = (path / CONFIG_NAME).read_text()
        return path, "", {"": config_from_json(text, str(path / CONFIG_NAME))}
    if (path / "results.json").is_file():
        raise ValueError(
            f"{path}: an experiment's results folder without its sweep.json (a --merge of "
            "pieces keeps no weights): evaluate one of its pieces"
        )
    raise ValueError(
        f"{path}: not a run directory or an experiment's results folder (no {CONFIG_NAME} "
        f"or {SWEEP_NAME})"
    )


@contextlib.contextmanager
def _quiet_orbax():
    """Orbax warns through absl logging that a read-only manager saves nothing: true, unsaid."""
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _restore_parts(root: Path, updates: int | None, parts: list[tuple[str, str]]):
    """`(updates, {part: arrays})`: the subtrees `parts` of the checkpoint after `updates`
    updates (default: the newest), every lane, as host numpy; nothing else is read."""
    import orbax.checkpoint as ocp

    directory = root / "checkpoints"
    if not directory.is_dir():
        raise ValueError(
            f"{root}: no checkpoints/ directory, so no saved weights (was it run with "
            "checkpoint=False?)"
        )
    with _quiet_orbax():
        manager = ocp.CheckpointManager(
            directory.resolve(),
            options=ocp.CheckpointManagerOptions(read_only=True, create=False),
            item_handlers=ocp.PyTreeCheckpointHandler(),
        )
        try:
            steps = sorted(manager.all_steps())
            step = (steps[-1] if steps else None) if updates is None else updates
            if step is None or step not in steps:
                raise ValueError(
                    f"{root}: no checkpoint after {step} updates (have: {steps or 'none'})"
                )
            try:
                meta = manager.item_metadata(step)
            except Exception as e:  # noqa: BLE001 (orbax, tensorstore and the OS raise their own)
                raise ValueError(f"{root}: the checkpoint after {step} updates {_unread(e)}") from e
            tree = getattr(meta, "tree", meta)
            wanted = {}
            for a, b in parts:
                sub = tree.get(a, {}).get(b) if isinstance(tree.get(a), dict) else None
                if sub is None:
                    raise ValueError(f"{root}: the checkpoint after {step} updates has no {a}.{b}")
                wanted.setdefault(a, {})[b] = sub
            leaf = lambda x: hasattr(x, "shape")  # noqa: E731
            item = jax.tree.map(lambda m: np.zeros(m.shape, m.dtype), wanted, is_leaf=leaf)
            args = jax.tree.map(
                lambda m: ocp.RestoreArgs(restore_type=np.ndarray), wanted, is_leaf=leaf
            )
            try:
                out = manager.restore(
                    step,
                    args=ocp.args.PyTreeRestore(item=item, restore_args=args, partial_restore=True),
                )
            except Exception as e:  # noqa: BLE001 (as above)
                raise ValueError(f"{root}: the checkpoint after {step} updates {_unread(e)}") from e
        finally:
            manager.close()
    return int(step), out


def _unread(e: BaseException) -> str:
    first = str(e).strip().splitlines()
    return f"does not restore ({type(e).__name__}{': ' + first[0][:200] if first else ''})"


def read_policy(
    path: str | os.PathLike,
    *,
    weights: str | None = None,
    policy: str | None = None,
    seed: int | str | None = None,
    config: str | None = None,
    updates: int | None = None,
) -> SavedPolicy:
    """The `policy` ("agent", "expert"; default agent) of seed `seed` (an index, or "best",
    the default: the seed whose best evaluation during training was highest, as an experiment
    reports it; seed 0 where none ran) with its `weights` ("best", the default, or "final") at
    the checkpoint after `updates` updates (default: the newest) of the run in `path`
    (`locate_run`; `config` as there). A policy folder (`save_policy`) holds one policy: any
    of these given must be its own."""
    if (Path(path) / POLICY_FILE).is_file():
        asked = dict(weights=weights, policy=policy, seed=seed, config=config, updates=updates)
        return _read_policy_folder(Path(path), asked)
    weights = "best" if weights is None else weights
    policy = "agent" if policy is None else policy
    seed = "best" if seed is None else seed
    if weights not in WEIGHTS:
        raise ValueError(f"--weights {weights!r}: expected one of {', '.join(WEIGHTS)}")
    if policy not in POLICIES:
        raise ValueError(f"--policy {policy!r}: expected one of {', '.join(POLICIES)}")
    root, name, configs = locate_run(path, config)
    cfg = configs[name]
    if policy == "agent" and not cfg.uses_ppo:
        raise ValueError(f"--policy agent: {cfg.method} trains no agent (use --policy expert)")
    if policy == "expert" and not cfg.uses_expert:
        raise ValueError(f"--policy expert: {cfg.method} trains no expert (use --policy agent)")
    start = 0
    for n, c in configs.items():
        if n == name:
            break
        start += c.n_seeds
    at = _PARAMS[(weights, policy)]
    done, parts = _restore_parts(root, updates, [at, _BEST_RETURN[policy]])
    lanes = slice(start, start + cfg.n_seeds)
    best = np.asarray(parts[_BEST_RETURN[policy][0]][_BEST_RETURN[policy][1]])[lanes]
    evaluated = np.isfinite(best)
    if seed == "best":
        index = int(np.nanargmax(np.where(evaluated, best, np.nan))) if evaluated.any() else 0
    elif (
        isinstance(seed, int | np.integer)
        and not isinstance(seed, bool)
        and 0 <= seed < cfg.n_seeds
    ):
        index = int(seed)
    else:
        raise ValueError(
            f"--seed-index {seed!r}: expected 'best' or a seed of the run, 0 to {cfg.n_seeds - 1}"
        )
    if weights == "best" and not evaluated[index]:
        raise ValueError(
            f"--weights best: seed {index}'s {policy} was never evaluated by the checkpoint "
            f"after {done} updates, so it has no best weights (use --weights final)"
        )
    params = jax.tree.map(lambda x: np.asarray(x)[start + index], parts[at[0]][at[1]])
    return _saved_policy(
        cfg,
        source=root,
        name=name,
        policy=policy,
        weights=weights,
        seed=index,
        updates=done,
        best_return=float(best[index]) if evaluated[index] else math.nan,
        params=params,
    )


def _saved_policy(cfg: TrainConfig, *, policy: str, params: Any, **fields: Any) -> SavedPolicy:
    """The `SavedPolicy` of `params`, its network and spaces those of `cfg`'s env."""
    env, env_params = cfg.make_env()
    space = env.observation_space(env_params)
    spec = ActionSpec.of(env.action_space(env_params))
    if policy == "agent":
        network = ActorCritic(spec, tuple(cfg.hidden), cfg.torso)
    else:
        network = PolicyNet(spec, tuple(cfg.bc_hidden), cfg.torso)
    return SavedPolicy(
        config=cfg,
        policy=policy,
        network=network,
        params=params,
        action_spec=spec,
        obs_shape=tuple(space.shape),
        obs_dtype=space.dtype,
        **fields,
    )


def save_policy(saved: SavedPolicy, path: str | os.PathLike) -> Path:
    """Write `saved` to the folder `path` (made if absent): its weights (`PARAMS_FILE`) and
    what it is (`POLICY_FILE`: the run's configuration, seed, weights, updates, where it came
    from), each written atomically, the description last. `read_policy(path)` reads it back
    bit for bit; nothing else in the folder is touched."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = serialization.to_state_dict(jax.tree.map(np.asarray, saved.params))
    _write_atomic(path / PARAMS_FILE, serialization.msgpack_serialize(state))
    about = {
        "format": POLICY_FORMAT,
        "source": str(saved.source),
        "name": saved.name,
        "policy": saved.policy,
        "weights": saved.weights,
        "seed": saved.seed,
        "updates": saved.updates,
        "best_return": None if math.isnan(saved.best_return) else saved.best_return,
        "config": json.loads(saved.config.to_json()),
    }
    _write_atomic(path / POLICY_FILE, json.dumps(about, indent=1) + "\n")
    return path


def _read_policy_folder(path: Path, asked: dict[str, Any]) -> SavedPolicy:
    """`read_policy` of a `save_policy` folder; `asked`: the arguments given (None: not)."""
    try:
        about = json.loads((path / POLICY_FILE).read_text())
        fmt = about.get("format")
    except (OSError, ValueError, AttributeError) as e:
        raise ValueError(f"{path / POLICY_FILE}: not a policy description ({e})") from e
    if fmt != POLICY_FORMAT:
        raise ValueError(f"{path / POLICY_FILE}: format {fmt!r}, expected {POLICY_FORMAT!r}")
    own = {
        "weights": about["weights"],
        "policy": about["policy"],
        "seed": about["seed"],
        "config": about["name"] or None,
        "updates": about["updates"],
    }
    for key, value in asked.items():
        if value is None or value == own[key] or (key == "seed" and value == "best"):
            continue
        raise ValueError(f"{key} {value!r}: {path} holds one policy, with {key} {own[key]!r}")
    cfg = config_from_json(json.dumps(about["config"]), str(path / POLICY_FILE))
    params = serialization.msgpack_restore((path / PARAMS_FILE).read_bytes())
    best = about.get("best_return")
    return _saved_policy(
        cfg,
        source=path,
        name=about["name"],
        policy=about["policy"],
        weights=about["weights"],
        seed=int(about["seed"]),
        updates=int(about["updates"]),
        best_return=math.nan if best is None else float(best),
        params=params,
    )


def load_policy(
    path: str | os.PathLike,
    *,
    weights: str | None = None,
    policy: str | None = None,
    seed: int | str | None = None,
    config: str | None = None,
) -> Callable[[Any], jax.Array]:
    """The jitted greedy `obs -> action` of a trained policy (`read_policy`'s arguments):
    one observation gives one action, a batch `(n, ...)` `n` actions. The observation is the
    one the policy was trained on (with its history where the run used `obs_history`)."""
    saved = read_policy(path, weights=weights, policy=policy, seed=seed, config=config)

    def act(params, obs):
        return dataclasses.replace(saved, params=params).greedy_action(jnp.asarray(obs))

    return functools.partial(jax.jit(act), saved.params)
