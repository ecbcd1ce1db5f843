"""The lane model: what the lanes of one program may differ in, and how the program reads it.

A switch with one value over the lanes is a Python constant (the other branch is never traced),
one with several is read per lane from `Hyperparams`; the `lane_*` helpers take either. See
docs/architecture.md ("Adding a method") and docs/configuration.md ("Sweeps of methods").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from synjax.agents.config import (
    ACTION_FILTERS,
    DATASET_SELECTIONS,
    METHOD_SWITCHES,
    TRACED_FIELDS,
    W3_SWITCHES,
    Hyperparams,
    TrainConfig,
)

LANE_FIELDS: tuple[str, ...] = (
    "method",
    "action_target",
    "w3_switch",
    "dataset_selection",
    "action_filter",
    "bc_river_balance",
)
# The lane switches as Hyperparams carries them
LANE_SWITCHES: dict[str, str] = {
    "ppo_updates": "bool: PPO trains the agent (not static_bc)",
    "has_expert": "bool: a BC expert guides, and is evaluated (not ppo)",
    "grows_dataset": "bool: evaluations grow D_E and retrain (ppo_dynamic_bc)",
    "action_target": "int32: index into ACTION_TARGETS",
    "w3_rule": "int32: index into W3_SWITCHES",
    "dataset_selection": "int32: index into DATASET_SELECTIONS",
    "action_filter": "int32: index into ACTION_FILTERS",
    "bc_river_balance": "bool: the expert's retraining weighs the rivers equally",
}


def stack_hyperparams(configs: list[TrainConfig]) -> Hyperparams:
    """The traced fields and lane switches of `configs`, stacked on a leading axis; they must
    agree on every other static field (one program)."""
    check_program_fields(configs, allowed=TRACED_FIELDS + LANE_FIELDS)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[c.hyperparams() for c in configs])


def check_program_fields(configs: list[TrainConfig], allowed: tuple[str, ...]) -> None:
    """ValueError naming the fields outside `allowed` on which `configs` disagree."""
    base = configs[0]
    diff = sorted(
        {
            f.name
            for c in configs[1:]
            for f in dataclasses.fields(TrainConfig)
            if f.name not in allowed and getattr(c, f.name) != getattr(base, f.name)
        }
    )
    if diff:
        raise ValueError(
            f"configurations trained as one program may differ only in {sorted(allowed)}; "
            f"these fields differ: {diff}"
        )


@dataclass(frozen=True)
class LaneValues:
    """The values the lane fields take over the lanes of one program (static).

    `grows_by_lane`, where known, is every lane's `grows_dataset` in order, padding included,
    so the evaluation retrains only the lanes that grow (`retrain_bound`).
    """

    methods: frozenset[str]
    action_targets: frozenset[str]
    w3_switches: frozenset[str]
    dataset_selections: frozenset[str] = frozenset({"returns"})
    action_filters: frozenset[str] = frozenset({"none"})
    river_balances: frozenset[bool] = frozenset({False})
    grows_by_lane: tuple[bool, ...] = ()

    @classmethod
    def of(cls, configs: list[TrainConfig], n_lanes: int | None = None) -> LaneValues:
        """The values over `configs`; with `n_lanes`, also the layout (each config's seeds in
        order, then copies of lane 0)."""
        grows = [c for c in configs if c.grows_dataset]
        guided = [c for c in configs if c.uses_expert and c.uses_ppo]
        layout = ()
        if n_lanes is not None:
            layout = tuple(c.grows_dataset for c in configs for _ in range(c.n_seeds))
            if not layout or n_lanes < len(layout):
                raise ValueError(
                    f"n_lanes={n_lanes}: expected at least the {len(layout)} lanes of the configs"
                )
            layout += layout[:1] * (n_lanes - len(layout))
        return cls(
            methods=frozenset(c.method for c in configs),
            action_targets=frozenset(c.action_target for c in configs if c.uses_expert)
            or frozenset({"soft"}),
            w3_switches=frozenset(c.w3_switch for c in configs),
            dataset_selections=frozenset(c.dataset_selection for c in grows)
            or frozenset({"returns"}),
            action_filters=frozenset(c.action_filter for c in guided) or frozenset({"none"}),
            river_balances=frozenset(c.bc_river_balance for c in grows) or frozenset({False}),
            grows_by_lane=layout,
        )

    def retrains_some_lanes(self) -> bool:
        """Whether the layout is known and only some lanes grow their dataset."""
        return len(set(self.grows_by_lane)) > 1

    def retrain_bound(self, n_lanes: int, block: int) -> int:
        """The most growing lanes in any consecutive block of `block` of the `n_lanes` lanes
        (a device's)."""
        layout = self.grows_by_lane
        if len(layout) != n_lanes or block < 1 or n_lanes % block:
            raise ValueError(
                f"a program of {n_lanes} lanes in blocks of {block}: the lane layout has "
                f"{len(layout)} lanes (LaneValues.of(configs, n_lanes))"
            )
        return max(sum(layout[i : i + block]) for i in range(0, n_lanes, block))

    def chooses(self, field: str, value: str, hp: Hyperparams) -> bool | jax.Array:
        """Whether a lane's `field` is `value`: a Python bool when the lanes agree (or none
        has it), else traced from `hp`."""
        values, names, index = {
            "w3_switch": (self.w3_switches, W3_SWITCHES, hp.w3_rule),
            "dataset_selection": (
                self.dataset_selections,
                DATASET_SELECTIONS,
                hp.dataset_selection,
            ),
            "action_filter": (self.action_filters, ACTION_FILTERS, hp.action_filter),
        }[field]
        if value not in values:
            return False
        if len(values) == 1:
            return True
        return index == names.index(value)

    def balances_rivers(self, hp: Hyperparams) -> bool | jax.Array:
        """Whether a lane's expert retrains with its rivers balanced (`bc_river_balance`): a
        Python bool when the growing lanes agree, else traced from `hp`."""
        if len(self.river_balances) == 1:
            return next(iter(self.river_balances))
        return hp.bc_river_balance

    def _values(self, switch: str) -> set[bool]:
        return {METHOD_SWITCHES[m][switch] for m in self.methods}

    def any(self, switch: str) -> bool:
        """Whether some lane has the boolean switch on."""
        return True in self._values(switch)

    def switch(self, name: str, hp: Hyperparams) -> bool | jax.Array:
        """A lane's boolean switch: a Python bool when all lanes agree, else traced from `hp`."""
        values = self._values(name)
        return next(iter(values)) if len(values) == 1 else getattr(hp, name)


def lane_where(on: bool | jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """`a` where `on`, else `b`."""
    if isinstance(on, bool):
        return a if on else b
    return jnp.where(on, a, b)


def lane_and(on: bool | jax.Array, x: jax.Array) -> jax.Array:
    """`on & x`, with a Python bool `on` folded away."""
    if isinstance(on, bool):
        return x if on else jnp.zeros_like(x, bool)
    return on & x


def lane_not(on: bool | jax.Array) -> bool | jax.Array:
    """`~on`; a Python bool stays one."""
    return (not on) if isinstance(on, bool) else ~on


def lane_select(on: bool | jax.Array, new: Any, old: Any) -> Any:
    """The pytree `new` where `on`, else `old`."""
    if isinstance(on, bool):
        return new if on else old
    return jax.tree.map(lambda a, b: jnp.where(on, a, b), new, old)
