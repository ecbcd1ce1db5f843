"""The lane axis: every seed of every configuration is one lane of one program.

Its layout, keys and hyperparameters, shared initial experts, sharding, padding and gathering;
the rules are in docs/configuration.md (sweeps of methods, devices).
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from synjax.agents.config import Hyperparams, TrainConfig
from synjax.agents.lanes import LaneValues
from synjax.agents.trainer import make_train

# The most bytes of demonstrations an init program may hold as constants (`init_lanes` without
# `demos`).
CONSTANT_DEMO_BYTES = 64 * 2**20


def seed_keys(config: TrainConfig) -> jax.Array:
    """(n_seeds, 2) uint32 keys: seed i is fold_in(PRNGKey(config.seed), config.seed_offset + i)."""
    base = jax.random.PRNGKey(config.seed)
    indices = config.seed_offset + jnp.arange(config.n_seeds)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(indices)


def lane_sharding(n_lanes: int) -> NamedSharding | None:
    """Shard the leading (lane) axis over all devices; None on a single device."""
    devices = jax.devices()
    if len(devices) == 1:
        return None
    if n_lanes % len(devices):
        raise ValueError(
            f"{n_lanes} lanes: expected a multiple of the {len(devices)} visible devices "
            "(the lane axis is split evenly over them; see padded_lanes)"
        )
    return NamedSharding(Mesh(np.array(devices), ("seeds",)), P("seeds"))


def lane_block_map(sharding: NamedSharding | None):
    """The trainer's `lane_map`: `f` runs on each device's block of lanes (`shard_map`), so work
    that mixes lanes (the evaluation's pool of env slots) stays on its device; its first
    `n_whole` arguments (the env params) reach every device whole. None on one device."""
    if sharding is None:
        return None
    spec = sharding.spec

    def lane_map(f, n_whole: int = 0):
        def on_blocks(*args):
            specs = (P(),) * n_whole + (spec,) * (len(args) - n_whole)
            return jax.shard_map(
                f, mesh=sharding.mesh, in_specs=specs, out_specs=spec, check_vma=False
            )(*args)

        return on_blocks

    return lane_map


def padded_lanes(n_lanes: int, devices: int | None = None) -> int:
    """The lane count rounded up to a multiple of the device count (default: visible ones)."""
    d = jax.device_count() if devices is None else devices
    return math.ceil(n_lanes / d) * d


def _put(tree: Any, sharding: NamedSharding | None) -> Any:
    return tree if sharding is None else jax.device_put(tree, sharding)


def _gather(tree: Any) -> Any:
    """Every leaf's global value as host numpy on every process (a collective: every process
    calls it, in the same order)."""
    if jax.process_count() == 1:
        return tree
    return multihost_utils.process_allgather(tree, tiled=True)


@dataclass
class _Lanes:
    """Where each configuration's seeds sit on the program's lane axis."""

    names: list[str]
    configs: list[TrainConfig]
    starts: list[int]
    n_real: int
    n_padded: int

    @classmethod
    def of(cls, configs: dict[str, TrainConfig], n_padded: int | None = None) -> _Lanes:
        counts = [c.n_seeds for c in configs.values()]
        starts = list(np.cumsum([0] + counts[:-1]))
        n_real = sum(counts)
        return cls(
            list(configs),
            list(configs.values()),
            [int(x) for x in starts],
            n_real,
            padded_lanes(n_real) if n_padded is None else n_padded,
        )

    def part(self, i: int) -> slice:
        return slice(self.starts[i], self.starts[i] + self.configs[i].n_seeds)

    def pad(self, tree: Any) -> Any:
        """Lanes `n_real ..` as copies of lane 0 (their results are dropped)."""
        extra = self.n_padded - self.n_real
        if extra == 0:
            return tree
        return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, 0)]), tree)


def program_inputs(
    configs: dict[str, TrainConfig],
    hparams: Hyperparams | None = None,
    n_padded: int | None = None,
):
    """The trainer serving every configuration, the padded lane keys `(lanes, 2)` and
    hyperparameters (leading lane axis), and the layout; `hparams` replaces a single config's."""
    lanes = _Lanes.of(configs, n_padded)
    base = lanes.configs[0]
    trainer = make_train(base, *base.make_env(), LaneValues.of(lanes.configs, lanes.n_padded))
    keys = jnp.concatenate([seed_keys(c) for c in lanes.configs])
    if hparams is not None:
        hp = hparams.broadcast(base.n_seeds)
    else:
        hp = jax.tree.map(
            lambda *x: jnp.concatenate(x),
            *[c.hyperparams().broadcast(c.n_seeds) for c in lanes.configs],
        )
    return trainer, lanes.pad(keys), lanes.pad(hp), lanes


def expert_sources(keys: Any, hp: Hyperparams) -> tuple[int, ...]:
    """For each lane, the first lane with the same key and BC hyperparameters, hence the same
    initial expert (`Trainer.initial_expert` depends on nothing else)."""
    keys = np.asarray(jax.device_get(keys))
    lr, ent = (np.asarray(jax.device_get(x)) for x in (hp.bc_lr, hp.bc_ent_coef))
    first: dict[bytes, int] = {}
    return tuple(
        first.setdefault(keys[i].tobytes() + lr[i].tobytes() + ent[i].tobytes(), i)
        for i in range(len(keys))
    )


def init_lanes(
    trainer: Any,
    keys: jax.Array,
    hp: Hyperparams,
    sources: tuple[int, ...],
    demos: tuple[jax.Array, ...] | None = None,
    env_params: Any = None,
) -> Any:
    """`vmap(trainer.init)(keys, hp)` with each distinct initial expert (`sources`) trained
    once, to float rounding; XLA places that training (pinning it to the lanes changes the
    rounding). `demos`: the demonstrations as program arguments; None: the trainer's own, as
    constants, refused above `CONSTANT_DEMO_BYTES`. `env_params`: the env's params as program
    arguments (`Trainer.with_env_params`); None: the trainer's own."""
    if env_params is not None:
        trainer = trainer.with_env_params(env_params)
    if demos is not None:
        trainer = copy.copy(trainer)
        trainer.expert = trainer.expert.with_demonstrations(*demos)
    elif (own := trainer.expert.demonstrations()) is not None:
        size = sum(x.nbytes for x in own)
        if size > CONSTANT_DEMO_BYTES:
            raise ValueError(
                f"{len(own[0])} demonstration rows ({size / 2**20:.0f} MiB) would be constants "
                f"of the compiled init program, above {CONSTANT_DEMO_BYTES >> 20} MiB (XLA "
                "copies constants into the program and compiles them slowly: 2 GB was still "
                "compiling after 240 s): build it with synjax.runner.lanes.init_program, which "
                "takes them as arguments, or use fewer rows"
            )
    distinct = sorted(set(sources))
    if not trainer.lanes.any("has_expert") or len(distinct) == len(sources):
        return jax.vmap(trainer.init)(keys, hp)
    rows = jnp.asarray(distinct)
    experts = jax.vmap(trainer.initial_expert)(keys[rows], jax.tree.map(lambda x: x[rows], hp))
    of_lane = jnp.asarray([distinct.index(s) for s in sources])
    experts = jax.tree.map(lambda x: x[of_lane], experts)
    return jax.vmap(trainer.init)(keys, hp, experts)


@dataclass(frozen=True)
class InitProgram:
    """`init_lanes` jitted with the env params and demonstrations as arguments: `(keys, hp) ->
    carry`. The demonstrations stay on the host between calls, so training keeps no device copy
    beside the carry's."""

    jitted: Any
    env_params: Any  # placed as the program's arguments (`program_env_params`)
    demos: tuple[np.ndarray, ...] | None  # obs, act, river
    replicated: NamedSharding | None

    def _demos(self) -> Any:
        if self.demos is None or self.replicated is None:
            return self.demos
        return jax.device_put(self.demos, self.replicated)

    def __call__(self, keys: jax.Array, hp: Hyperparams) -> Any:
        return self.jitted(keys, hp, self._demos(), self.env_params)

    def lower(self, keys: jax.Array, hp: Hyperparams) -> Any:
        return self.jitted.lower(keys, hp, self._demos(), self.env_params)


def program_env_params(trainer: Any, sharding: NamedSharding | None) -> Any:
    """The trainer's env params, replicated over the lane sharding's devices, to pass to its
    programs as arguments: embedded as constants, a river bank's arrays (1.9 GB at 1,000
    rivers) make XLA's compile slow and its memory many times theirs."""
    if sharding is None:
        return trainer.env_params
    return jax.device_put(trainer.env_params, NamedSharding(sharding.mesh, P()))


def init_program(
    trainer: Any, sources: tuple[int, ...], sharding: NamedSharding | None, env_params: Any = None
) -> InitProgram:
    """`init_lanes` jitted, output placed by `sharding`, the demonstrations and env params
    (`program_env_params`; None: placed here) arguments rather than constants, which XLA
    compiles slowly; bit for bit the same."""
    replicated = None if sharding is None else NamedSharding(sharding.mesh, P())
    env_params = program_env_params(trainer, sharding) if env_params is None else env_params
    jitted = jax.jit(
        lambda k, h, d, e: init_lanes(trainer, k, h, sources, d, e), out_shardings=sharding
    )
    return InitProgram(jitted, env_params, trainer.expert.demonstrations(), replicated)


def balanced_order(
    configs: dict[str, TrainConfig], devices: int | None = None
) -> dict[str, TrainConfig]:
    """`configs` in the lane order that puts the fewest dataset-growing lanes on any one
    device (each device retrains as many experts as the most on one); else the given order."""
    devices = jax.device_count() if devices is None else devices
    n_lanes = padded_lanes(sum(c.n_seeds for c in configs.values()), devices)
    if devices == 1 or len(configs) > 6:  # 720 orders at most
        return dict(configs)

    def most(order):
        lanes = LaneValues.of([configs[n] for n in order], n_lanes)
        return (
            lanes.retrain_bound(n_lanes, n_lanes // devices) if lanes.retrains_some_lanes() else 0
        )

    best = min(itertools.permutations(configs), key=most)  # the first of the fewest
    return {n: configs[n] for n in best}


def trainer_inputs(config: TrainConfig, hparams: Hyperparams | None = None):
    """The trainer of `config`, its keys (n_seeds, 2) and hyperparameters (leading seed axis);
    no padding."""
    trainer, keys, hp, _ = program_inputs({"": config}, hparams, n_padded=config.n_seeds)
    return trainer, keys, hp
