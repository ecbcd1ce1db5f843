"""Checkpoints of the training carry: orbax, keyed by updates done, restored across device counts.

A checkpoint is written in the background while training goes on, to a temporary directory
renamed into place, so a kill mid-write leaves the previous one intact; a resumed run restores
the newest one that does restore (`_restore_newest`). The carry is saved with its padded lane
axis; one written for another device count is cut to the real lanes and padded anew
(`_restore`). `load_checkpoint` reads a run's carry without training.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import NamedSharding, SingleDeviceSharding

from synjax.agents.config import Hyperparams, TrainConfig
from synjax.agents.ppo import TrainCarry
from synjax.runner.lanes import _Lanes, _put, program_inputs
from synjax.runner.run_dir import CONFIG_NAME, SWEEP_NAME, sweep_configs


class _Checkpointer:
    """Orbax CheckpointManager of the training carry, keyed by updates done.

    In a multi-process run only process 0 makes one, and it saves the carry gathered to host
    numpy (`_gather`): orbax is told that process 0 is its only process (`active_processes`),
    so it waits on no barrier the other processes never reach, and the checkpoint is whole in
    process 0's run directory (no filesystem shared between hosts is needed).
    """

    def __init__(self, directory: Path):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        multi = ocp.options.MultiprocessingOptions(
            primary_host=0, active_processes={0} if jax.process_count() > 1 else None
        )
        self.manager = ocp.CheckpointManager(
            directory.resolve(),
            options=ocp.CheckpointManagerOptions(
                max_to_keep=2, create=True, multiprocessing_options=multi
            ),
            item_handlers=ocp.StandardCheckpointHandler(),
        )

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def steps(self) -> set[int]:
        return set(self.manager.all_steps())

    def save(self, step: int, carry: Any) -> None:
        """Start writing `carry` as checkpoint `step`; the files are written in the background
        while training goes on (the previous save is waited for first). The carry is copied to
        host memory here, so the next chunk may reuse (donate) its device buffers."""
        self.manager.wait_until_finished()
        host = jax.tree.map(np.asarray, jax.device_get(carry))
        self.manager.save(step, args=self._ocp.args.StandardSave(host))

    def restore(self, step: int, abstract: Any) -> Any:
        return self.manager.restore(step, args=self._ocp.args.StandardRestore(abstract))

    def lanes(self, step: int | None = None) -> int | None:
        """The lane count (leading axis) of checkpoint `step` (default: the latest); None
        without one."""
        step = self.latest() if step is None else step
        if step is None:
            return None
        meta = self.manager.item_metadata(step)
        return int(jax.tree.leaves(meta, is_leaf=lambda x: hasattr(x, "shape"))[0].shape[0])

    def delete(self, step: int) -> None:
        self.manager.delete(step)

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()


def _abstract(init_fn, keys: jax.Array, hp: Hyperparams, sharding: NamedSharding | None) -> Any:
    """The carry's shapes, dtypes and placement for an orbax restore. The placement is always
    given (one device when `sharding` is None), so a checkpoint written with another device
    count restores here too."""
    abstract = jax.eval_shape(init_fn, keys, hp)
    sharding = sharding or SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), abstract)


def _restore_newest(ckpt, run_dir: Path, *, init_fn, keys, hp, sharding, lanes: _Lanes):
    """`(updates, carry)` of the newest checkpoint that restores. One that does not (its files
    truncated or deleted) is reported in one line on stderr and deleted, and the one before it
    is tried; when none restores, a ValueError says so."""
    failed: list[tuple[int, str]] = []
    for step in sorted(ckpt.steps(), reverse=True):
        try:
            carry = _restore(ckpt, step, init_fn=init_fn, keys=keys, hp=hp, sharding=sharding,
                             lanes=lanes, stored=ckpt.lanes(step))  # fmt: skip
        except Exception as e:  # orbax, tensorstore and zarr each raise their own kinds
            first = str(e).strip().splitlines()
            reason = type(e).__name__ + (f": {first[0][:200]}" if first else "")
            failed.append((step, reason))
            print(f"warning: {run_dir}: the checkpoint after {step} updates does not restore "
                  f"({reason}); trying the one before it", file=sys.stderr, flush=True)  # fmt: skip
            continue
        for bad, _ in failed:  # deleted, so that the run can write those steps again
            ckpt.delete(bad)
        return step, carry
    tried = "; ".join(f"after {step} updates: {reason}" for step, reason in failed)
    raise ValueError(f"{run_dir}: no checkpoint restores ({tried})")


def _restore(ckpt, step: int, *, init_fn, keys, hp, sharding, lanes: _Lanes, stored: int | None):
    """The checkpointed carry on this program's lanes. A checkpoint padded for another device
    count (`stored` lanes) is restored on one device, cut to the real lanes and padded anew."""
    if stored is None or stored == lanes.n_padded:
        return ckpt.restore(step, _abstract(init_fn, keys, hp, sharding))
    old = _Lanes(lanes.names, lanes.configs, lanes.starts, lanes.n_real, stored)
    real = lambda tree: jax.tree.map(lambda x: x[: lanes.n_real], tree)  # noqa: E731
    carry = ckpt.restore(step, _abstract(init_fn, old.pad(real(keys)), old.pad(real(hp)), None))
    return _put(lanes.pad(real(carry)), sharding)


def load_checkpoint(
    run_dir: str | os.PathLike, updates: int | None = None
) -> tuple[TrainConfig, TrainCarry, int]:
    """A run directory's config and its training carry (leading seed axis) at the checkpoint
    after `updates` updates (default: the latest), without training or writing anything."""
    run_dir = Path(run_dir)
    config = TrainConfig.from_json((run_dir / CONFIG_NAME).read_text())
    carry, updates = _load_carry(run_dir, {"": config}, updates)
    return config, carry, updates


def load_sweep_checkpoint(
    run_dir: str | os.PathLike, updates: int | None = None
) -> tuple[dict[str, TrainConfig], TrainCarry, int]:
    """`load_checkpoint` of a sweep directory (`sweep.json`): its configurations by name and
    the carry of all their lanes, in their order (each configuration's seeds in a row)."""
    run_dir = Path(run_dir)
    if not (run_dir / SWEEP_NAME).is_file():
        raise ValueError(f"{run_dir}: no {SWEEP_NAME} (not a sweep directory)")
    configs = sweep_configs(run_dir)
    carry, updates = _load_carry(run_dir, configs, updates)
    return configs, carry, updates


def _load_carry(run_dir: Path, configs: dict[str, TrainConfig], updates: int | None):
    if not (run_dir / "checkpoints").is_dir():
        raise ValueError(f"{run_dir}: no checkpoints/ directory (was it run with checkpoint=False?)")
    ckpt = _Checkpointer(run_dir / "checkpoints")
    try:
        steps = ckpt.steps()
        updates = ckpt.latest() if updates is None else updates
        if updates is None or updates not in steps:
            raise ValueError(
                f"{run_dir}: no checkpoint after {updates} updates (have: {sorted(steps)})"
            )  # fmt: skip
        trainer, keys, hp, lanes = program_inputs(configs, n_padded=ckpt.lanes())
        init_fn = jax.vmap(trainer.init)
        carry = ckpt.restore(updates, _abstract(init_fn, keys, hp, None))
        return jax.tree.map(lambda x: x[: lanes.n_real], carry), int(updates)
    finally:
        ckpt.close()
