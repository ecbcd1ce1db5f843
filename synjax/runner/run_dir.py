"""The run directory's files: what is written there, atomically, and read back on resume.

Which files a run and a sweep write, how each is written (replaced whole, or `metrics.csv`
appended and fsynced) and which fields a resumed run may change (`resumed_config`):
docs/configuration.md, "The run directory".
"""

from __future__ import annotations

import csv
import errno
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

from synjax.agents.config import TrainConfig, config_from_json, validate
from synjax.run_lock import LOCK_NAME

CSV_NAME, CONFIG_NAME, SUMMARY_NAME = "metrics.csv", "config.json", "summary.json"
TIMING_NAME, SWEEP_NAME = "timing.json", "sweep.json"
# A folder is a run's when it holds a run's configuration (CONFIG_NAME, SWEEP_NAME) and one of
# what a run writes beside it (other tools write config.json files and .lock files too).
RUN_MARKERS = (CONFIG_NAME, SWEEP_NAME)
_RUN_COMPANIONS = (CSV_NAME, "checkpoints", LOCK_NAME)
# How deep below a run directory another run is looked for: its checkpoints/<step>/ and a
# sweep's <configuration>/ are what its own files could be mistaken for (or overwrite).
_NESTED_DEPTH = 3


def _run_marker(d: Path) -> str | None:
    """What in folder `d` says it is a run's directory (None: it is not)."""
    config = next((m for m in RUN_MARKERS if (d / m).is_file()), None)
    companion = next((m for m in _RUN_COMPANIONS if (d / m).exists()), None)
    return None if config is None or companion is None else f"{config} and {companion}"


def check_placement(run_dir: Path, own: tuple[str, ...] = ()) -> None:
    """Refuse a run directory inside another run's directory, or one holding another run.

    Either way round, one run's files would be taken for the other's: a run in
    `OUTER/checkpoints/999` is checkpoint step 999 of OUTER to orbax, which drops it when it
    does not restore. `own`: the run's configuration subdirectories (a sweep's), which hold run
    files of its own.
    """
    root = run_dir.resolve()
    for parent in root.parents:
        marker = _run_marker(parent)
        if marker is not None:
            raise ValueError(
                f"run directory {run_dir} is inside the run directory {parent} (it holds "
                f"{marker}): its files would be taken for that run's; choose a directory "
                "outside it"
            )
    if not root.is_dir():
        return
    skip = {root / name for name in own}
    for dirpath, dirnames, _ in os.walk(root):
        d = Path(dirpath)
        depth = len(d.relative_to(root).parts)
        if depth >= _NESTED_DEPTH:
            dirnames.clear()
        if d == root or d in skip:
            continue
        marker = _run_marker(d)
        if marker is not None:
            raise ValueError(
                f"run directory {run_dir} holds another run's directory {d} (it holds "
                f"{marker}): its files would be taken for this run's; move it out or choose "
                "another directory"
            )


def _write_atomic(path: Path, text: str | bytes) -> None:
    """Write `text` (or bytes) to `path` so that a reader sees the old file or the new one,
    never a part (tmp file + rename, which is atomic on POSIX within one filesystem)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        if isinstance(text, bytes):
            tmp.write_bytes(text)
        else:
            tmp.write_text(text, newline="")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a part written before the disk filled
        raise


class RunWriteError(ValueError):
    """A run's files could not be written (a full disk, a read-only mount, ...)."""


def disk_full(e: BaseException) -> bool:
    """Whether `e` (or an exception it was raised from) says the disk or a quota is full."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if getattr(e, "errno", None) in (errno.ENOSPC, errno.EDQUOT):
            return True
        if "No space left on device" in str(e) or "RESOURCE_EXHAUSTED" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


def why_not_written(e: BaseException) -> str:
    """The reason a write failed, in a few words."""
    if disk_full(e):
        return "no space left on device"
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.strerror:
            return e.strerror.lower()
        e = e.__cause__ or e.__context__
    return str(e).splitlines()[0][:200] if str(e) else type(e).__name__


def check_run_dir_path(run_dir: Path) -> None:
    """A `RunWriteError` in one line when `run_dir` cannot be a directory (a file is in the
    way); nothing is written."""
    if run_dir.exists() and not run_dir.is_dir():
        raise RunWriteError(
            f"run directory {run_dir} is a file: expected a directory, or a path "
            "where one can be made"
        )
    parent = next((q for q in run_dir.parents if q.exists()), None)
    if parent is not None and not parent.is_dir():
        raise RunWriteError(f"run directory {run_dir}: {parent} is a file, not a directory")


def make_run_dir(run_dir: Path) -> None:
    """Make `run_dir` (and its parents) where missing, or a `RunWriteError` in one line
    naming the path and the problem (a file in the way, a read-only or full disk)."""
    check_run_dir_path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunWriteError(
            f"run directory {run_dir} cannot be made: {why_not_written(e)}"
        ) from None


def not_writable(run_dir: Path, resume: bool, e: OSError) -> RunWriteError:
    """The line for a run directory that cannot be written into."""
    then = (
        "a resumed run writes its checkpoints and metrics there: make it writable"
        if resume
        else "choose another --run-dir"
    )
    return RunWriteError(f"run directory {run_dir} is not writable ({why_not_written(e)}): {then}")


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


def _csv_rows(path: Path) -> list[list[str]]:
    """A metrics.csv's rows, without a last line cut short (a run killed while appending it:
    the file then does not end with a line break)."""
    text = path.read_text()
    rows = list(csv.reader(io.StringIO(text)))
    if rows and text and not text.endswith("\n"):
        rows.pop()
    return rows


def _truncate_csv(path: Path, updates_done: int) -> None:
    """Keep the header and the rows of updates <= updates_done (those the checkpoint covers;
    `check_metrics` has checked that they parse)."""
    if not path.exists():
        return
    rows = _csv_rows(path)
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
    config: TrainConfig,
    metrics: dict[str, np.ndarray],
    wall: float,
    steps_per_s: float | None,
    wall_total: float | None,
    compile_s: float | None,
) -> dict[str, Any]:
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

        per_seed.append(
            {
                "seed": s,
                "mean_return_last100": last("mean_return"),
                "mean_length_last100": last("mean_length"),
                "final_eval_return": last("eval_return"),
                "best_eval_return": best("eval_return"),
                "final_expert_eval_return": last("expert_eval_return"),
                "best_expert_eval_return": best("expert_eval_return"),
            }
        )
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
    configs: Mapping[str, TrainConfig],
    *,
    lanes: int,
    padded_lanes: int,
    wall: float,
    wall_total: float | None,
    compile_s: float | None,
    steps_per_s: float | None,
) -> dict[str, Any]:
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
# end, unless the learning rate anneals over it) and how the run is shown, logged and chunked
# (a run in 1 chunk and in 10 is identical). Every other field would make the result something
# no uninterrupted run gives.
RESUME_CHANGEABLE = ("total_steps", "chunk_updates", "progress", "log")


def resumed_config(run_dir: Path, changes: Mapping[str, Any] | None = None) -> TrainConfig:
    """The configuration a resumed run continues with: the run's `config.json`, validated
    again (it may have been edited by hand), with `changes` applied where they are allowed
    (`RESUME_CHANGEABLE`); a change to any other field is an error naming it."""
    _require_run_dir(run_dir, CONFIG_NAME)
    stored = config_from_json((run_dir / CONFIG_NAME).read_text(), str(run_dir / CONFIG_NAME))
    changes = {k: v for k, v in (changes or {}).items() if getattr(stored, k) != v}
    for name, value in changes.items():
        if name not in RESUME_CHANGEABLE:
            raise ValueError(
                f"--{name.replace('_', '-')} {value!r} differs from the run's {getattr(stored, name)!r} "
                f"({run_dir / CONFIG_NAME}): a resumed run keeps its configuration; only "
                f"{', '.join('--' + f.replace('_', '-') for f in RESUME_CHANGEABLE)} can change"
            )
    if "total_steps" in changes and stored.anneal_lr:
        raise ValueError(
            f"--total-steps {changes['total_steps']}: the run anneals its learning rate over "
            f"{stored.total_steps} steps, so a longer schedule would not continue it"
        )
    config = stored.replace(**changes)
    validate(config)
    return config


def _require_run_dir(run_dir: Path, name: str) -> None:
    if not (run_dir / name).is_file():
        raise ValueError(f"{run_dir}: not a run directory to resume (no {name})")


def sweep_configs(run_dir: Path) -> dict[str, TrainConfig]:
    """A sweep directory's configurations by name (its `sweep.json`), each checked as a
    resumed run's `config.json` is (`config_from_json`)."""
    path = run_dir / SWEEP_NAME
    try:
        saved = json.loads(path.read_text())["configs"]
        names = list(saved.items())
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: expected a JSON object with 'configs' ({e})") from None
    return {name: config_from_json(json.dumps(c), f"{path} (configs.{name})") for name, c in names}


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

    def check_new(self) -> None:
        """A ValueError when the directory already holds a run (a fresh one would mix in)."""
        held = [self.root / SWEEP_NAME] if self.sweep else []
        if any(p.exists() for p in [*self.csvs, *held]):
            raise ValueError(f"run directory {self.root} already holds a run; use --resume")

    def write_new(self, configs: Mapping[str, TrainConfig]) -> None:
        """A fresh run's static files: a sweep's `sweep.json` and each configuration's
        `config.json`. A directory that already holds a run is an error."""
        self.check_new()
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

    def check_metrics(self, updates: int, n_seeds: list[int], names: list[str]) -> None:
        """Each `metrics.csv` against the checkpoint a run resumes from, before anything is
        changed: a ValueError naming the file and what does not match (a header that is not
        the program's metrics, a row that does not parse, a (seed, update) the checkpoint
        covers that is missing or there twice)."""
        header = ["seed", "update", *sorted(names)]
        for path, seeds in zip(self.csvs, n_seeds, strict=True):
            fix = f"; it must match the checkpoint after {updates} updates: restore it (nothing was changed)"
            if not path.exists():
                if updates:
                    raise ValueError(f"{path}: missing{fix}")
                continue
            rows = _csv_rows(path)
            if not rows:
                raise ValueError(f"{path}: empty, expected its header and rows{fix}")
            if rows[0] != header:
                gone = sorted(set(header) - set(rows[0]))
                new = sorted(set(rows[0]) - set(header))
                what = (
                    "; ".join(
                        part
                        for part in (
                            f"lacks {', '.join(gone)}" * bool(gone),
                            f"has {', '.join(new)}" * bool(new),
                        )
                        if part
                    )
                    or "its columns are in another order"
                )
                raise ValueError(f"{path}: the header {what} (expected the program's metrics){fix}")
            seen: set[tuple[int, int]] = set()
            for i, row in enumerate(rows[1:], start=2):
                try:
                    seed, update = int(row[0]), int(row[1])
                    [float(x) for x in row[2:]]
                except (ValueError, IndexError):
                    raise ValueError(
                        f"{path}: line {i} does not parse ({','.join(row)[:80]!r}){fix}"
                    ) from None
                if len(row) != len(header):
                    raise ValueError(
                        f"{path}: line {i} has {len(row)} values, expected {len(header)}{fix}"
                    )
                if update <= updates:  # later rows are the run's past its checkpoint: cut
                    if (seed, update) in seen:
                        raise ValueError(
                            f"{path}: seed {seed}, update {update} is there twice (line {i}){fix}"
                        )
                    seen.add((seed, update))
            expected = {(s, u) for s in range(seeds) for u in range(1, updates + 1)}
            missing = sorted(expected - seen, key=lambda su: (su[1], su[0]))
            if missing:
                s0, u0 = missing[0]
                raise ValueError(
                    f"{path}: {len(missing)} row(s) missing, the first seed {s0}, update {u0}{fix}"
                )
            if seen - expected:
                s0, u0 = sorted(seen - expected)[0]
                raise ValueError(f"{path}: a row of seed {s0}, which the run does not have{fix}")

    def sizes(self) -> dict[Path, int | None]:
        """Each `metrics.csv`'s size in bytes (None: not written yet), for `roll_back`."""
        return {p: p.stat().st_size if p.exists() else None for p in self.csvs}

    def roll_back(self, sizes: dict[Path, int | None]) -> None:
        """Cut each `metrics.csv` back to the size `sizes` gives (the rows up to a checkpoint),
        in place, so that it needs no free space; one that did not exist then is removed."""
        for p, size in sizes.items():
            if size is None:
                p.unlink(missing_ok=True)
            elif p.exists():
                os.truncate(p, size)

    def append_metrics(
        self, m: dict[str, np.ndarray], parts: list[slice], first_update: int
    ) -> None:
        """One chunk's metrics (`(lanes, n)` per metric; `parts`: each configuration's lanes)
        appended to each configuration's `metrics.csv`."""
        for p, part in zip(self.csvs, parts, strict=True):
            _append_csv(p, {k: v[part] for k, v in m.items()}, first_update)

    def write_results(
        self, i: int, config: TrainConfig, summary: dict[str, Any], metrics: dict[str, np.ndarray]
    ) -> None:
        """Configuration `i`'s `summary.json` and `curves.png`."""
        _write_atomic(self.dirs[i] / SUMMARY_NAME, json.dumps(summary, indent=2))
        # Imported here: synjax.plotting loads matplotlib, which only runs that write their
        # results need; importing the runner stays light.
        from synjax.plotting import plot_training_curves

        plot_training_curves(
            metrics, self.dirs[i] / "curves.png", title=f"{config.env_id}: {config.method}"
        )

    def write_program_summary(self, summary: dict[str, Any]) -> None:
        """A sweep's own `summary.json` (`_program_summary`); a run's is its configuration's."""
        if self.sweep:
            _write_atomic(self.root / SUMMARY_NAME, json.dumps(summary, indent=2))
