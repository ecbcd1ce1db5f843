"""Checkpoints of the training carry: orbax, keyed by updates done, restored across device counts.

How checkpoints are written, recorded and resumed: docs/configuration.md (resuming).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import NamedSharding, SingleDeviceSharding

from synjax.agents.config import ADDED_LATER, Hyperparams, TrainConfig, config_from_json
from synjax.agents.trainer import TrainCarry
from synjax.runner.lanes import _Lanes, _put, program_inputs
from synjax.runner.run_dir import (
    CONFIG_NAME,
    RESUME_CHANGEABLE,
    SWEEP_NAME,
    sweep_configs,
)

# What orbax writes in a step's folder; a folder with anything else is never restored or deleted.
_ORBAX_STEP_FILES = frozenset(
    {"_CHECKPOINT_METADATA", "commit_success.txt", "default", "metrics", "descriptor", "_sharding"}
)
# An unfinished folder is removed until it has stayed away this long (s): a background write
# that failed late may create it again.
UNFINISHED_QUIET_S = 0.5
UNFINISHED_GIVE_UP_S = 10.0  # then the removals stop
# Fields a resumed run's config.json may change against its checkpoints' record.
_UNRECORDED = (
    *RESUME_CHANGEABLE,
    "run_dir",
    "distributed",
    "coordinator_address",
    "num_processes",
    "process_id",
)


def check_checkpoint_folder(directory: Path) -> None:
    """Refuse a step folder orbax did not write: orbax would restore it, and delete it."""
    if not directory.is_dir():
        return
    for entry in sorted(directory.iterdir()):
        if not entry.name.isdigit():
            continue
        names = {p.name for p in entry.iterdir()} if entry.is_dir() else {entry.name}
        foreign = sorted(names - _ORBAX_STEP_FILES) if entry.is_dir() else sorted(names)
        if foreign:
            raise ValueError(
                f"{entry} is not a checkpoint synjax wrote (it holds {', '.join(foreign[:3])}): "
                f"move it out of {directory}; nothing was changed"
            )


class _Checkpointer:
    """Orbax CheckpointManager of the training carry, keyed by updates done. With several
    processes only process 0 makes one, as orbax's only process, so it waits on no barrier
    the others never reach."""

    def __init__(self, directory: Path, settings: dict[str, Any] | None = None):
        import orbax.checkpoint as ocp

        check_checkpoint_folder(directory)
        self.directory = directory
        self.confirmed: int | None = None  # the newest known to be written whole
        self.pending: int | None = None
        self._ocp = ocp
        self.settings = settings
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
        """Start writing `carry` as checkpoint `step` in the background, after the previous one.
        It is copied to the host first, so the next chunk may donate its device buffers."""
        self.wait()
        host = jax.tree.map(np.asarray, jax.device_get(carry))
        self.pending = step
        try:
            self.manager.save(
                step, args=self._ocp.args.StandardSave(host), custom_metadata=self.settings
            )
        except Exception as e:  # noqa: BLE001 (orbax, tensorstore and the OS raise their own)
            raise CheckpointNotWritten(step, e) from e

    def wait(self) -> None:
        """Wait for the checkpoint being written; `CheckpointNotWritten` if it failed."""
        try:
            self.manager.wait_until_finished()
        except Exception as e:  # noqa: BLE001 (as in `save`)
            raise CheckpointNotWritten(self.pending, e) from e
        finally:
            step, self.pending = self.pending, None
        if step is not None:
            self.confirmed = step

    def recorded_settings(self, step: int) -> dict[str, Any] | None:
        """The settings checkpoint `step` was trained with (None: it records none)."""
        custom = self.manager.metadata(step).custom_metadata or {}
        return custom.get("configs")

    def restore(self, step: int, abstract: Any) -> Any:
        return self.manager.restore(step, args=self._ocp.args.StandardRestore(abstract))

    def lanes(self, step: int | None = None) -> int | None:
        """The lane count of checkpoint `step` (default: the latest); None without one."""
        step = self.latest() if step is None else step
        if step is None:
            return None
        meta = self.manager.item_metadata(step)
        return int(jax.tree.leaves(meta, is_leaf=lambda x: hasattr(x, "shape"))[0].shape[0])

    def delete(self, step: int) -> None:
        self.manager.delete(step)

    def close(self) -> None:
        """Wait for the last checkpoint and close; a failed write is raised by `wait`, not here."""
        try:
            self.wait()
        except CheckpointNotWritten:
            pass
        try:
            self.manager.close()
        except Exception:  # noqa: BLE001, S110 (a failed write: reported by `wait`)
            pass

    def remove_unfinished(self, step: int) -> None:
        """Remove orbax's temporary folder of the checkpoint `step` it failed to write, once
        its background writes have stopped and until it stays away (a write that failed late
        can create it again after the wait)."""
        try:
            self.manager.wait_until_finished()
        except Exception:  # noqa: BLE001, S110 (the failed write, reported by the caller)
            pass
        start = quiet = time.monotonic()
        while time.monotonic() - start < UNFINISHED_GIVE_UP_S:
            found = list(self.directory.glob(f"{step}.orbax-checkpoint-tmp*"))
            for tmp in found:
                shutil.rmtree(tmp, ignore_errors=True)
            now = time.monotonic()
            if found:
                quiet = now
            elif now - quiet >= UNFINISHED_QUIET_S:
                return
            time.sleep(0.05)


class CheckpointNotWritten(Exception):
    """Orbax failed to write checkpoint `step` (`cause`: its error)."""

    def __init__(self, step: int | None, cause: BaseException):
        super().__init__(f"the checkpoint after {step} updates was not written: {cause}")
        self.step, self.cause = step, cause


def _abstract(init_fn, keys: jax.Array, hp: Hyperparams, sharding: NamedSharding | None) -> Any:
    """The carry's shapes, dtypes and placement for an orbax restore; the placement is always
    given, so a checkpoint of another device count restores too."""
    abstract = jax.eval_shape(init_fn, keys, hp)
    sharding = sharding or SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(
        lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), abstract
    )


def settings_record(configs: dict[str, TrainConfig]) -> dict[str, Any]:
    """What every checkpoint records of the settings it was trained with."""
    return {"configs": {name: json.loads(c.to_json()) for name, c in configs.items()}}


def check_recorded_settings(ckpt: _Checkpointer, configs: dict[str, TrainConfig], run_dir: Path):
    """Refuse a resumed run whose config.json (or sweep.json) differs from its checkpoints'
    record outside `_UNRECORDED`; warn for checkpoints that record none."""
    where = run_dir / (CONFIG_NAME if list(configs) == [""] else SWEEP_NAME)
    unrecorded = []
    for step in sorted(ckpt.steps()):
        try:
            recorded = ckpt.recorded_settings(step)
        except Exception:  # noqa: BLE001 (unreadable: `_restore_newest` reports and skips it)
            continue
        if recorded is None:
            unrecorded.append(step)
            continue
        for name, config in configs.items():
            then = recorded.get(name)
            if then is None:
                raise ValueError(
                    f"{where}: configuration {name!r} is not among those the "
                    f"checkpoint after {step} updates was trained with"
                )
            now = json.loads(config.to_json())
            for field in sorted(set(now) | set(then)):
                if field in _UNRECORDED or now.get(field) == _recorded(then, field):
                    continue
                label = f"{name}: " if name else ""
                raise ValueError(
                    f"{where}: {label}{field} = {now.get(field)!r}, but the checkpoint after "
                    f"{step} updates was trained with {then.get(field)!r}; a resumed run keeps "
                    f"its settings: put {then.get(field)!r} back, or start a new run"
                )
    if unrecorded:
        print(
            f"warning: {run_dir}: the checkpoints after {unrecorded} updates record no "
            f"settings (written by an older synjax); {where.name} is taken as it is",
            file=sys.stderr,
            flush=True,
        )


def _recorded(then: dict[str, Any], field: str) -> Any:
    """A recorded setting; one added to synjax after the record (`ADDED_LATER`) reads as its
    default, the behaviour the recorded run had."""
    if field in then or field not in ADDED_LATER:
        return then.get(field)
    return json.loads(TrainConfig().to_json())[field]


def _leaf_names(tree: Any) -> set[str]:
    """The dotted key paths of `tree`'s array leaves (an orbax metadata tree's or a carry's)."""

    def name(key: Any) -> str:
        for attr in ("key", "name", "idx"):
            if hasattr(key, attr):
                return str(getattr(key, attr))
        return str(key)

    leaves = jax.tree_util.tree_flatten_with_path(tree, is_leaf=lambda x: hasattr(x, "shape"))[0]
    return {".".join(name(k) for k in path) for path, _ in leaves}


def check_carry_layout(ckpt, step: int, abstract: Any, run_dir: Path) -> None:
    """ValueError in one line where checkpoint `step` holds a training carry of another
    layout than this synjax's (`abstract`'s): written by an older synjax, it cannot be
    continued. Unreadable metadata is left to the restore to report."""
    try:
        stored = _leaf_names(ckpt.manager.item_metadata(step))
    except Exception:  # noqa: BLE001 (orbax, tensorstore and the OS raise their own)
        return
    missing, extra = sorted(_leaf_names(abstract) - stored), sorted(stored - _leaf_names(abstract))
    if not missing and not extra:
        return
    shown = lambda names: ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")  # noqa: E731
    parts = ([f"no {shown(missing)}"] if missing else []) + (
        [f"{shown(extra)} this synjax does not have"] if extra else []
    )
    raise ValueError(
        f"{run_dir}: the checkpoint after {step} updates holds the training carry of another "
        f"synjax version ({'; '.join(parts)}), which this one cannot continue: resume it with "
        "the synjax that wrote it, or start the run again"
    )


def _restore_newest(ckpt, run_dir: Path, *, init_fn, keys, hp, sharding, lanes: _Lanes):
    """`(updates, carry)` of the newest checkpoint that restores; those that do not are
    reported and deleted."""
    failed: list[tuple[int, str]] = []
    abstract = jax.eval_shape(init_fn, keys, hp)
    for step in sorted(ckpt.steps(), reverse=True):
        check_carry_layout(ckpt, step, abstract, run_dir)
        try:
            carry = _restore(
                ckpt,
                step,
                init_fn=init_fn,
                keys=keys,
                hp=hp,
                sharding=sharding,
                lanes=lanes,
                stored=ckpt.lanes(step),
            )
        except Exception as e:  # orbax, tensorstore and zarr each raise their own kinds
            first = str(e).strip().splitlines()
            reason = type(e).__name__ + (f": {first[0][:200]}" if first else "")
            failed.append((step, reason))
            print(
                f"warning: {run_dir}: the checkpoint after {step} updates does not restore "
                f"({reason}); trying the one before it",
                file=sys.stderr,
                flush=True,
            )
            continue
        for bad, _ in failed:  # so that the run can write those steps again
            ckpt.delete(bad)
        return step, carry
    tried = "; ".join(f"after {step} updates: {reason}" for step, reason in failed)
    raise ValueError(f"{run_dir}: no checkpoint restores ({tried})")


def _restore(ckpt, step: int, *, init_fn, keys, hp, sharding, lanes: _Lanes, stored: int | None):
    """The checkpointed carry on this program's lanes; one of `stored` lanes (another device
    count) is restored on one device, cut to the real lanes and padded anew."""
    if stored is None or stored == lanes.n_padded:
        return ckpt.restore(step, _abstract(init_fn, keys, hp, sharding))
    old = _Lanes(lanes.names, lanes.configs, lanes.starts, lanes.n_real, stored)
    real = lambda tree: jax.tree.map(lambda x: x[: lanes.n_real], tree)  # noqa: E731
    carry = ckpt.restore(step, _abstract(init_fn, old.pad(real(keys)), old.pad(real(hp)), None))
    return _put(lanes.pad(real(carry)), sharding)


def load_checkpoint(
    run_dir: str | os.PathLike, updates: int | None = None
) -> tuple[TrainConfig, TrainCarry, int]:
    """A run directory's config and carry (leading seed axis) after `updates` updates
    (default: the latest), writing nothing."""
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_NAME).is_file():
        raise ValueError(f"{run_dir}: no {CONFIG_NAME} (not a run directory)")
    config = config_from_json((run_dir / CONFIG_NAME).read_text(), str(run_dir / CONFIG_NAME))
    carry, updates = _load_carry(run_dir, {"": config}, updates)
    return config, carry, updates


def load_sweep_checkpoint(
    run_dir: str | os.PathLike, updates: int | None = None
) -> tuple[dict[str, TrainConfig], TrainCarry, int]:
    """`load_checkpoint` of a sweep directory: its configurations and all their lanes' carry."""
    run_dir = Path(run_dir)
    if not (run_dir / SWEEP_NAME).is_file():
        raise ValueError(f"{run_dir}: no {SWEEP_NAME} (not a sweep directory)")
    configs = sweep_configs(run_dir)
    carry, updates = _load_carry(run_dir, configs, updates)
    return configs, carry, updates


def _load_carry(run_dir: Path, configs: dict[str, TrainConfig], updates: int | None):
    if not (run_dir / "checkpoints").is_dir():
        raise ValueError(
            f"{run_dir}: no checkpoints/ directory (was it run with checkpoint=False?)"
        )
    ckpt = _Checkpointer(run_dir / "checkpoints")
    try:
        steps = ckpt.steps()
        updates = ckpt.latest() if updates is None else updates
        if updates is None or updates not in steps:
            raise ValueError(
                f"{run_dir}: no checkpoint after {updates} updates (have: {sorted(steps)})"
            )
        trainer, keys, hp, lanes = program_inputs(configs, n_padded=ckpt.lanes())
        init_fn = jax.vmap(trainer.init)
        carry = ckpt.restore(updates, _abstract(init_fn, keys, hp, None))
        return jax.tree.map(lambda x: x[: lanes.n_real], carry), int(updates)
    finally:
        ckpt.close()
