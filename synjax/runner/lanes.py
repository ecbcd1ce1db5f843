"""The lane axis: every seed of every configuration is one lane of one program.

Where each configuration's seeds sit on the axis (`_Lanes`), their keys and traced
hyperparameters (`program_inputs`), the lanes that share an initial expert (`expert_sources`,
`init_lanes`), the init program that takes the demonstrations as arguments (`init_program`), an
order of the configurations that spreads the expert retraining over the
devices (`balanced_order`), and the axis' placement: sharded evenly over the visible devices
(`lane_sharding`), padded with copies of lane 0 to a multiple of the device count
(`padded_lanes`; a lane's results do not depend on the lanes beside it, so the copies' are
dropped), and gathered back to host numpy on every process (`_gather`).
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
# `demos`); `init_program` takes any size as arguments.
CONSTANT_DEMO_BYTES = 64 * 2**20


def seed_keys(config: TrainConfig) -> jax.Array:
    """(n_seeds, 2) uint32 keys: seed i is fold_in(PRNGKey(config.seed), config.seed_offset + i)."""
    base = jax.random.PRNGKey(config.seed)
    indices = config.seed_offset + jnp.arange(config.n_seeds)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(indices)


def lane_sharding(n_lanes: int) -> NamedSharding | None:
    """Shard the leading (lane) axis over all devices; None on a single device. `n_lanes` must
    be a multiple of the device count (`padded_lanes`)."""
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
    """The trainer's `lane_map` for lanes placed by `sharding`: `f` (a function of arrays with
    a leading lane axis) runs on each device's block of lanes (`jax.shard_map`), so work that
    mixes lanes (the evaluation's shared pool of env slots) stays on the device that holds
    them; None (all lanes at once) on a single device."""
    if sharding is None:
        return None
    spec = sharding.spec
    return lambda f: jax.shard_map(
        f, mesh=sharding.mesh, in_specs=spec, out_specs=spec, check_vma=False
    )


def padded_lanes(n_lanes: int, devices: int | None = None) -> int:
    """The lane count rounded up to a multiple of the device count (default: the visible
    devices')."""
    d = jax.device_count() if devices is None else devices
    return math.ceil(n_lanes / d) * d


def _put(tree: Any, sharding: NamedSharding | None) -> Any:
    return tree if sharding is None else jax.device_put(tree, sharding)


def _gather(tree: Any) -> Any:
    """Every leaf's global value as host numpy, on every process (a collective: with several
    processes each must call it, in the same order); on one process, `tree` itself."""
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
    """The trainer serving every configuration, the lane keys `(lanes, 2)` and hyperparameters
    (leading lane axis; padded to a multiple of the device count), and the lane layout.

    Seed i of a configuration has the key `fold_in(PRNGKey(config.seed), config.seed_offset + i)`, whatever lanes
    sit beside it; `hparams` (with a leading seed axis) replaces a single configuration's.
    """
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
    """For each lane, the first lane whose initial expert is the same: the same key and the
    same BC hyperparameters (`Trainer.initial_expert` depends on nothing else). A sweep's
    methods share their seeds' keys, so e.g. every expert method's seed i trains one expert."""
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
    demos: tuple[jax.Array, jax.Array] | None = None,
) -> Any:
    """`vmap(trainer.init)(keys, hp)` with each distinct initial expert trained once: the
    lanes `sources` names (`expert_sources`) train theirs, and every lane takes its source's.
    The same carry to float rounding (the BC training's dots see another lane count). XLA
    places the distinct experts' training itself: pinning it to the lane sharding changes
    the rounding.

    `demos`: the demonstrations (`trainer.expert.demonstrations()`) as arguments of the
    program that calls this, which then holds no copy of them (`init_program`); None: the
    trainer's own, constants of the program, refused above `CONSTANT_DEMO_BYTES`."""
    if demos is not None:
        trainer = copy.copy(trainer)  # the same trainer, its expert reading `demos`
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
    """The runner's init program: `init_lanes` jitted with the demonstrations as an argument
    (`init_program`); called as `(keys, hp) -> carry`, lowered as `.lower(keys, hp)`. The
    demonstrations stay on the host between calls (`replicated`: the placement each call gives
    them), so that training does not keep a device copy beside the carry's dataset."""

    jitted: Any
    demos: tuple[np.ndarray, np.ndarray] | None
    replicated: NamedSharding | None

    def _demos(self) -> Any:
        if self.demos is None or self.replicated is None:
            return self.demos
        return jax.device_put(self.demos, self.replicated)

    def __call__(self, keys: jax.Array, hp: Hyperparams) -> Any:
        return self.jitted(keys, hp, self._demos())

    def lower(self, keys: jax.Array, hp: Hyperparams) -> Any:
        return self.jitted.lower(keys, hp, self._demos())


def init_program(
    trainer: Any, sources: tuple[int, ...], sharding: NamedSharding | None
) -> InitProgram:
    """`init_lanes` jitted, its output placed by `sharding`, with the demonstrations an
    argument of the compiled program (replicated on every device) rather than constants in
    it: a program holding them grows with them (10 million rows, 2 GB: still compiling after
    240 s), one taking them does not. The same carry as `jit(init_lanes)`, bit for bit."""
    replicated = None if sharding is None else NamedSharding(sharding.mesh, P())
    jitted = jax.jit(lambda k, h, d: init_lanes(trainer, k, h, sources, d), out_shardings=sharding)
    return InitProgram(jitted, trainer.expert.demonstrations(), replicated)


def balanced_order(
    configs: dict[str, TrainConfig], devices: int | None = None
) -> dict[str, TrainConfig]:
    """`configs` in the order (on the lane axis) that puts the fewest lanes which grow their
    expert's dataset on any one of `devices` (default: the visible devices), so that the
    evaluation's expert retraining, which each device runs for as many lanes as the most that
    grow on one device (`LaneValues.retrain_bound`), is spread over them; the given order
    where no other is better. Lane results do not depend on their place (to float rounding)."""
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
    """The trainer of `config`, its per-seed keys (n_seeds, 2) and its traced hyperparameters
    with a leading seed axis (default: the config's, broadcast over seeds); no padding."""
    trainer, keys, hp, _ = program_inputs({"": config}, hparams, n_padded=config.n_seeds)
    return trainer, keys, hp
