"""The run directory's files: what is written there, atomically, and read back on resume.

A run directory holds `config.json`, `metrics.csv`, `summary.json`, `checkpoints/`, `curves.png`
and `timing.json` (the wall time spent on the run when each checkpoint was written, so that a
resumed run's summary also gives its total over all sittings, `wall_time_total_s`). A sweep's
directory holds `sweep.json` (every configuration), `checkpoints/`, `timing.json` and
`summary.json` (the program's wall, compile time and throughput), and one subdirectory per
configuration with its `config.json`, `metrics.csv`, `summary.json` and `curves.png`.

Every file but `metrics.csv` is replaced whole (tmp file + rename), so a reader, or a run killed
mid-write, sees the old contents or the new; `metrics.csv` is appended to and fsynced, and
cut back on resume to the rows its checkpoint covers. Which fields a resumed run may change is
decided here too (`resumed_config`), since it is read from the run's `config.json`.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from synjax.agents.config import TrainConfig, validate

CSV_NAME, CONFIG_NAME, SUMMARY_NAME = "metrics.csv", "config.json", "summary.json"
TIMING_NAME, SWEEP_NAME = "timing.json", "sweep.json"


def _write_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` so that a reader sees the old file or the new one, never a part
    (tmp file + rename, which is atomic on POSIX within one filesystem)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, newline="")
    os.replace(tmp, path)


def _spent_before(run_dir: Path, updates_done: int) -> float | None:
    """Wall seconds the earlier sittings spent up to the checkpoint at `updates_done`
    (0 for a fresh run; None when they did not record it)."""
    if updates_done == 0:
        return 0.0
    p = run_dir / TIMING_NAME
    if not p.exists():
        return None
    return json.loads(p.read_text()).get(str(updates_done))


def _record_spent(run_dir: Path, updates_done: int, spent: float | None, keep: set[int]) -> None:
    """Note `spent` wall seconds at the checkpoint `updates_done` (atomically: tmp + rename),
    keeping only the entries of checkpoints still on disk (`keep`)."""
    p = run_dir / TIMING_NAME
    d = json.loads(p.read_text()) if p.exists() else {}
    d = {k: v for k, v in d.items() if int(k) in keep}
    d[str(updates_done)] = spent
    _write_atomic(p, json.dumps(d))


def _metric_rows(metrics: dict[str, np.ndarray], first_update: int) -> list[list[Any]]:
    names = sorted(metrics)
    n_seeds, n = metrics[names[0]].shape
    rows = []
    for u in range(n):
        for s in range(n_seeds):
            rows.append([s, first_update + u + 1] + [float(metrics[k][s, u]) for k in names])
    return rows


def _append_csv(path: Path, m: dict[str, np.ndarray], first_update: int) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["seed", "update"] + sorted(m))
        w.writerows(_metric_rows(m, first_update))
        f.flush()
        os.fsync(f.fileno())


def _truncate_csv(path: Path, updates_done: int) -> None:
    """Keep the header and the rows of updates <= updates_done (those the checkpoint covers)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    kept = [rows[0]] + [r for r in rows[1:] if r and int(r[1]) <= updates_done]
    buf = io.StringIO()
    csv.writer(buf).writerows(kept)
    _write_atomic(path, buf.getvalue())


def read_metrics_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """metrics.csv back as `{name: (n_seeds, n_updates)}` arrays."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, data = rows[0], np.array(rows[1:], dtype=np.float64)
    seeds, updates = data[:, 0].astype(int), data[:, 1].astype(int)
    n_seeds, n_updates = seeds.max() + 1, updates.max()
    out = {}
    for j, name in enumerate(header[2:], start=2):
        a = np.full((n_seeds, n_updates), np.nan)
        a[seeds, updates - 1] = data[:, j]
        out[name] = a
    return out


def default_run_dir(config: TrainConfig, what: str | None = None) -> Path:
    """`runs/<env>-<method or what>-<time>`."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.env_id}-{what or config.method}-{stamp}"


def _summary(
    config: TrainConfig, metrics: dict[str, np.ndarray], wall: float, steps_per_s: float | None,
    wall_total: float | None, compile_s: float | None,
) -> dict[str, Any]:  # fmt: skip
    per_seed = []
    steps = config.n_updates * config.rollout_steps
    for s in range(config.n_seeds):
        def last(name, s=s):
            v = metrics.get(name)
            if v is None:
                return None
            v = v[s][~np.isnan(v[s])]
            return float(v[-1]) if len(v) else None

        def best(name, s=s):
            v = metrics.get(name)
            if v is None or np.all(np.isnan(v[s])):
                return None
            return float(np.nanmax(v[s]))

        per_seed.append({
            "seed": s,
            "mean_return_last100": last("mean_return"),
            "mean_length_last100": last("mean_length"),
            "final_eval_return": last("eval_return"),
            "best_eval_return": best("eval_return"),
            "final_expert_eval_return": last("expert_eval_return"),
            "best_expert_eval_return": best("expert_eval_return"),
        })  # fmt: skip
    return {
        "env_id": config.env_id,
        "method": config.method,
        "n_seeds": config.n_seeds,
        "env_steps_per_seed": steps,
        "wall_time_s": wall,  # this sitting
        "wall_time_total_s": wall_total,  # all sittings (None if one did not record its time)
        "compile_s": compile_s,  # the program's compilation in this sitting (None: none)
        # Throughput of the training chunks, compilation excluded (None when none ran).
        "steps_per_s": steps_per_s,
        "devices": [str(d) for d in jax.devices()],
        "seeds": per_seed,
    }


def _program_summary(
    configs: Mapping[str, TrainConfig], *, lanes: int, padded_lanes: int, wall: float,
    wall_total: float | None, compile_s: float | None, steps_per_s: float | None,
) -> dict[str, Any]:  # fmt: skip
    """The program's summary, over every lane: a sweep's `summary.json`, and `SweepResult.summary`."""
    return {
        "configs": {n: c.n_seeds for n, c in configs.items()},
        "lanes": lanes,
        "padded_lanes": padded_lanes,
        "wall_time_s": wall,
        "wall_time_total_s": wall_total,
        "compile_s": compile_s,  # the chunk program's
        "steps_per_s": steps_per_s,
        "devices": [str(d) for d in jax.devices()],
    }


# Fields a resumed run may change: the schedule's length (extending a run equals running the
# longer schedule from the start: nothing in the program depends on the total but the loop's
# end, unless the learning rate anneals over it) and how the run is shown and chunked (a run in
# 1 chunk and in 10 is identical). Every other field would make the result something no
# uninterrupted run gives.
RESUME_CHANGEABLE = ("total_steps", "chunk_updates", "progress")


def resumed_config(run_dir: Path, changes: Mapping[str, Any] | None = None) -> TrainConfig:
    """The configuration a resumed run continues with: the run's `config.json`, validated
    again (it may have been edited by hand), with `changes` applied where they are allowed
    (`RESUME_CHANGEABLE`); a change to any other field is an error naming it."""
    _require_run_dir(run_dir, CONFIG_NAME)
    try:
        stored = TrainConfig.from_json((run_dir / CONFIG_NAME).read_text())
        validate(stored)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{run_dir / CONFIG_NAME}: {e}") from None
    changes = {k: v for k, v in (changes or {}).items() if getattr(stored, k) != v}
    for name, value in changes.items():
        if name not in RESUME_CHANGEABLE:
            raise ValueError(
                f"--{name.replace('_', '-')} {value!r} differs from the run's {getattr(stored, name)!r} "
                f"({run_dir / CONFIG_NAME}): a resumed run keeps its configuration; only "
                f"{', '.join('--' + f.replace('_', '-') for f in RESUME_CHANGEABLE)} can change"
            )  # fmt: skip
    if "total_steps" in changes and stored.anneal_lr:
        raise ValueError(
            f"--total-steps {changes['total_steps']}: the run anneals its learning rate over "
            f"{stored.total_steps} steps, so a longer schedule would not continue it"
        )  # fmt: skip
    config = stored.replace(**changes)
    validate(config)
    return config


def _require_run_dir(run_dir: Path, name: str) -> None:
    if not (run_dir / name).is_file():
        raise ValueError(f"{run_dir}: not a run directory to resume (no {name})")


def sweep_configs(run_dir: Path) -> dict[str, TrainConfig]:
    """A sweep directory's configurations by name (its `sweep.json`)."""
    saved = json.loads((run_dir / SWEEP_NAME).read_text())["configs"]
    return {name: TrainConfig.from_json(json.dumps(c)) for name, c in saved.items()}


@dataclass(frozen=True)
class _RunFiles:
    """The files of one run directory (`root`) and of each configuration in it (`dirs`: the
    run directory itself for a run, one subdirectory per configuration for a sweep)."""

    root: Path
    sweep: bool
    dirs: list[Path]

    @classmethod
    def of(cls, root: Path, names: list[str], sweep: bool) -> _RunFiles:
        return cls(root, sweep, [root / name if sweep else root for name in names])

    @property
    def csvs(self) -> list[Path]:
        return [d / CSV_NAME for d in self.dirs]

    def make_dirs(self) -> None:
        for d in self.dirs:
            d.mkdir(parents=True, exist_ok=True)

    def write_new(self, configs: Mapping[str, TrainConfig]) -> None:
        """A fresh run's static files: a sweep's `sweep.json` and each configuration's
        `config.json`. A directory that already holds a run is an error."""
        if any(p.exists() for p in self.csvs) or (self.sweep and (self.root / SWEEP_NAME).exists()):
            raise ValueError(f"run directory {self.root} already holds a run; use --resume")
        if self.sweep:
            saved = {n: json.loads(c.to_json()) for n, c in configs.items()}
            _write_atomic(self.root / SWEEP_NAME, json.dumps({"configs": saved}, indent=2))
        for d, c in zip(self.dirs, configs.values(), strict=True):
            _write_atomic(d / CONFIG_NAME, c.to_json())

    def resume_at(self, configs: Mapping[str, TrainConfig], updates_done: int) -> None:
        """The files of a run resumed from its checkpoint after `updates_done` updates: a
        changed schedule (`resumed_config`) is written to `config.json`, the run's from now on,
        and each `metrics.csv` keeps only the rows the checkpoint covers."""
        for d, c in zip(self.dirs, configs.values(), strict=True):
            if (d / CONFIG_NAME).read_text() != c.to_json():
                _write_atomic(d / CONFIG_NAME, c.to_json())
        for p in self.csvs:
            _truncate_csv(p, updates_done)

    def read_metrics(self, updates: int) -> dict[str, np.ndarray] | None:
        """The first `updates` updates of every configuration's `metrics.csv`, their seeds
        concatenated in lane order (`(lanes, updates)` per metric); None when one is missing."""
        old = [read_metrics_csv(p) if p.exists() else None for p in self.csvs]
        if not all(m is not None for m in old):
            return None
        return {k: np.concatenate([m[k][:, :updates] for m in old]) for k in old[0]}

    def append_metrics(self, m: dict[str, np.ndarray], parts: list[slice], first_update: int) -> None:
        """One chunk's metrics (`(lanes, n)` per metric; `parts`: each configuration's lanes)
        appended to each configuration's `metrics.csv`."""
        for p, part in zip(self.csvs, parts, strict=True):
            _append_csv(p, {k: v[part] for k, v in m.items()}, first_update)

    def write_results(self, i: int, config: TrainConfig, summary: dict[str, Any],
                      metrics: dict[str, np.ndarray]) -> None:  # fmt: skip
        """Configuration `i`'s `summary.json` and `curves.png`."""
        _write_atomic(self.dirs[i] / SUMMARY_NAME, json.dumps(summary, indent=2))
        # Imported here: synjax.plotting loads matplotlib, which only runs that write their
        # results need; importing the runner stays light.
        from synjax.plotting import plot_training_curves

        plot_training_curves(metrics, self.dirs[i] / "curves.png",
                             title=f"{config.env_id}: {config.method}")  # fmt: skip

    def write_program_summary(self, summary: dict[str, Any]) -> None:
        """A sweep's own `summary.json` (`_program_summary`); a run's is its configuration's."""
        if self.sweep:
            _write_atomic(self.root / SUMMARY_NAME, json.dumps(summary, indent=2))
