"""Scalars beside metrics.csv: TensorBoard and Weights & Biases (`--log tensorboard wandb`).

Each chunk's metrics.csv rows go to every logger the run names, each row once over resumes; the
libraries are optional (`pip install 'synjax[log]'`) and imported only for a run that names
them. What each writes where: docs/configuration.md ("Logging to TensorBoard and W&B").
"""

from __future__ import annotations

import importlib.util
import json
import os
import secrets
import string
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from synjax.agents.config import TrainConfig
from synjax.runner.run_dir import _write_atomic

LOG_PACKAGES = {"tensorboard": "tensorboardX", "wandb": "wandb"}  # what each logger imports
TENSORBOARD_DIR, WANDB_STATE = "tensorboard", "wandb_run.json"
_EVENT_FILES = "events.out.tfevents.*"  # tensorboardX's event file names


@dataclass(frozen=True)
class UpdateRow:
    """One update's metrics.csv rows, every lane's: what a logger writes of them."""

    update: int
    step: int  # env steps per seed after the update: the loggers' step
    scalars: dict[str, dict[str, float]]  # lane label -> column -> value (NaN left out)


class Logger(Protocol):
    """Somewhere metrics.csv's rows go too, once per chunk."""

    def write(self, rows: Sequence[UpdateRow]) -> None: ...

    def close(self) -> None: ...


def lane_labels(names: Sequence[str], n_seeds: Sequence[int], sweep: bool) -> list[str]:
    """Each lane's name in the loggers, in lane order: `seed<i>` as metrics.csv's seed column
    numbers it, under its configuration's name in a sweep (`<name>/seed<i>`)."""
    return [
        f"{name}/seed{s}" if sweep else f"seed{s}"
        for name, n in zip(names, n_seeds, strict=True)
        for s in range(n)
    ]


def update_rows(
    metrics: Mapping[str, np.ndarray], labels: Sequence[str], first_update: int, rollout_steps: int
) -> list[UpdateRow]:
    """The rows of `metrics` (`(lanes, n)` per column, the updates after `first_update`)."""
    names = sorted(metrics)
    n = metrics[names[0]].shape[1] if names else 0
    rows = []
    for u in range(n):
        scalars = {
            label: {k: float(metrics[k][i, u]) for k in names if not np.isnan(metrics[k][i, u])}
            for i, label in enumerate(labels)
        }
        update = first_update + u + 1
        rows.append(UpdateRow(update, update * rollout_steps, scalars))
    return rows


def _missing(config: TrainConfig, name: str) -> str:
    return (
        f"config.log = {config.log!r}: {name} needs the {LOG_PACKAGES[name]} package, which is "
        "not installed: pip install 'synjax[log]' (or resume without it: --log alone logs "
        "nothing)"
    )


def check_loggers(config: TrainConfig, *, write: bool, writes_here: bool) -> None:
    """A ValueError in one line, before anything compiles, when `config.log` names a logger
    that cannot run: the run writes no directory (`write`), or the library it needs is not
    installed in the process that writes the directory (`writes_here`)."""
    if config.loggers and not write:
        raise ValueError(
            f"config.log = {config.log!r}: the loggers write into the run directory, and "
            "write=False writes none"
        )
    for name in config.loggers if writes_here else ():
        if importlib.util.find_spec(LOG_PACKAGES[name]) is None:
            raise ValueError(_missing(config, name))


class TensorBoardLogger:
    """One tensorboardX `SummaryWriter` per lane in `RUN_DIR/tensorboard/<lane>/`, its tags the
    columns, its step the env steps; written anew from `history` each sitting."""

    def __init__(
        self, config: TrainConfig, root: Path, labels: Sequence[str], history: Sequence[UpdateRow]
    ):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ValueError(_missing(config, "tensorboard")) from None
        top = root / TENSORBOARD_DIR
        earlier = sorted(top.glob(f"**/{_EVENT_FILES}")) if top.is_dir() else []
        # Names sort in the order written (a sitting's file after the one before, also within
        # a second); purge_step 0 hides the earlier files' events from a TensorBoard reading
        # them all, should one be watching while they are replaced.
        suffix = f".{time.time_ns()}"
        self.writers = {
            label: SummaryWriter(str(top / label), purge_step=0, filename_suffix=suffix)
            for label in labels
        }
        self.write(history)
        for p in earlier:
            p.unlink(missing_ok=True)

    def write(self, rows: Sequence[UpdateRow]) -> None:
        for row in rows:
            for label, scalars in row.scalars.items():
                writer = self.writers[label]
                for tag, value in scalars.items():
                    writer.add_scalar(tag, value, global_step=row.step)
        for writer in self.writers.values():
            writer.flush()

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


class WandbLogger:
    """One W&B run per run directory (offline unless WANDB_MODE says otherwise; project synjax
    unless WANDB_PROJECT says), each update one `log` of every lane's columns at its env steps.
    `RUN_DIR/wandb_run.json` keeps the run's id and the last update logged, so that a resumed
    run continues it from the next row; a fresh run starts a new one."""

    def __init__(
        self,
        config: TrainConfig,
        root: Path,
        configs: Mapping[str, TrainConfig],
        history: Sequence[UpdateRow],
        fresh: bool,
    ):
        try:
            import wandb
        except ImportError:
            raise ValueError(_missing(config, "wandb")) from None
        self.state = root / WANDB_STATE
        kept = None if fresh or not self.state.is_file() else json.loads(self.state.read_text())
        alphabet = string.ascii_lowercase + string.digits
        self.id = kept["id"] if kept else "".join(secrets.choice(alphabet) for _ in range(8))
        self.logged = kept["logged_update"] if kept else 0
        settings = {c: json.loads(v.to_json()) for c, v in configs.items()}
        try:
            self.run = wandb.init(
                project=None if os.environ.get("WANDB_PROJECT") else "synjax",
                mode=None if os.environ.get("WANDB_MODE") else "offline",
                dir=str(root),
                id=self.id,
                resume="allow",
                name=root.name,
                config=settings[""] if list(settings) == [""] else settings,
                settings=wandb.Settings(console="off"),
            )
        except wandb.errors.Error as e:
            raise ValueError(f"config.log = {config.log!r}: wandb.init failed: {e}") from None
        self._save()
        self.write(history)

    def _save(self) -> None:
        _write_atomic(self.state, json.dumps({"id": self.id, "logged_update": self.logged}))

    def write(self, rows: Sequence[UpdateRow]) -> None:
        new = [r for r in rows if r.update > self.logged]
        for row in new:
            values = {f"{lane}/{k}": v for lane, s in row.scalars.items() for k, v in s.items()}
            self.run.log(values, step=row.step, commit=True)
        if new:
            self.logged = new[-1].update
            self._save()

    def close(self) -> None:
        self.run.finish()


class Loggers:
    """The loggers of one sitting, and how a chunk's metrics become their rows."""

    def __init__(self, loggers: list[Logger], labels: Sequence[str], rollout_steps: int):
        self.loggers, self.labels, self.rollout_steps = loggers, list(labels), rollout_steps

    def write(self, metrics: Mapping[str, np.ndarray], first_update: int) -> None:
        """One chunk's metrics (`(lanes, n)` per column, the updates after `first_update`)."""
        if self.loggers:
            rows = update_rows(metrics, self.labels, first_update, self.rollout_steps)
            for logger in self.loggers:
                logger.write(rows)

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def open_loggers(
    configs: Mapping[str, TrainConfig],
    root: Path,
    *,
    sweep: bool,
    history: Mapping[str, np.ndarray] | None,
    fresh: bool,
) -> Loggers:
    """The loggers the configurations' `log` names (they share it), each given the rows
    metrics.csv holds so far (`history`, `(lanes, updates)` per column; None: none yet)."""
    base = next(iter(configs.values()))
    labels = lane_labels(list(configs), [c.n_seeds for c in configs.values()], sweep)
    rows = update_rows(history, labels, 0, base.rollout_steps) if history and base.loggers else []
    opened: list[Logger] = []
    try:
        for name in base.loggers:
            if name == "tensorboard":
                opened.append(TensorBoardLogger(base, root, labels, rows))
            else:
                opened.append(WandbLogger(base, root, configs, rows, fresh))
    except BaseException:
        Loggers(opened, labels, base.rollout_steps).close()
        raise
    return Loggers(opened, labels, base.rollout_steps)
