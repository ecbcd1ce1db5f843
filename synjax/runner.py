"""Running a training job: lanes vmapped and sharded, chunks, progress, metrics, checkpoints.

`run(config)` trains `config.n_seeds` seeds as one program (`jit(vmap(trainer.run))`);
`run_sweep({name: config, ...})` trains several configurations, each `n_seeds` seeds, as the
lanes of one program: they may differ in the traced fields, the lane fields (`method`,
`action_target`, `w3_switch`) and `n_seeds`, and share everything else (`SWEEP_FIELDS`), so a
whole methods x seeds experiment compiles once. The lane axis is sharded over the visible
devices; when the lane count is not a multiple of the device count, copies of lane 0 pad it
and their results are dropped (each lane's results do not depend on the lanes beside it). The
scan runs in chunks of `chunk_updates` updates (the same compiled program each chunk); between
chunks:

* a progress bar (env steps per lane, steps/s over all lanes, latest mean return),
* each configuration's `metrics.csv` gets one row per update per seed,
* the full training carry is checkpointed with orbax (written to a temporary directory and
  renamed into place, so a kill mid-write leaves the previous checkpoint intact).

`run(resume=RUN_DIR)` / `run_sweep(resume=RUN_DIR)` continue a stopped run from its latest
checkpoint; rows of `metrics.csv` beyond that checkpoint are dropped first, so the files and
the final carry equal those of an uninterrupted run bit for bit.

With several processes (`jax.distributed`), the lane axis is sharded over every process's
devices, each process runs its slice, and process 0 alone writes the run directory: metrics
and the checkpointed carry are gathered to it. Resuming runs in one process.

A run directory holds `config.json`, `metrics.csv`, `summary.json`, `checkpoints/`, `curves.png`
and `timing.json` (the wall time spent on the run when each checkpoint was written, so that a
resumed run's summary also gives its total over all sittings, `wall_time_total_s`). A sweep's
directory holds `sweep.json` (every configuration), `checkpoints/`, `timing.json` and
`summary.json` (the program's wall, compile time and throughput), and one subdirectory per
configuration with its `config.json`, `metrics.csv`, `summary.json` and `curves.png`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, SingleDeviceSharding
from jax.sharding import PartitionSpec as P

from synjax.agents.config import (
    LANE_FIELDS,
    TRACED_FIELDS,
    Hyperparams,
    LaneValues,
    TrainConfig,
    check_program_fields,
    validate,
)
from synjax.agents.ppo import TrainCarry, make_train
from synjax.run_lock import RunDirLock

CSV_NAME, CONFIG_NAME, SUMMARY_NAME = "metrics.csv", "config.json", "summary.json"
TIMING_NAME, SWEEP_NAME = "timing.json", "sweep.json"
# What the configurations of one sweep may differ in; everything else is the shared program.
SWEEP_FIELDS: tuple[str, ...] = TRACED_FIELDS + LANE_FIELDS + ("n_seeds", "run_dir")


@dataclass
class RunResult:
    """What a finished run returns (host numpy arrays)."""

    run_dir: Path | None
    config: TrainConfig
    metrics: dict[str, np.ndarray]  # (n_seeds, n_updates) per metric
    carry: TrainCarry  # leading seed axis
    summary: dict[str, Any]


@dataclass
class SweepResult:
    """What a finished sweep returns: one `RunResult` per configuration, and the program's
    summary (wall and compile time, throughput over all lanes, devices)."""

    run_dir: Path | None
    runs: dict[str, RunResult]
    summary: dict[str, Any]


def seed_keys(config: TrainConfig) -> jax.Array:
    """(n_seeds, 2) uint32 keys: seed i is fold_in(PRNGKey(config.seed), i)."""
    base = jax.random.PRNGKey(config.seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(config.n_seeds))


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


def padded_lanes(n_lanes: int) -> int:
    """The lane count rounded up to a multiple of the device count."""
    d = jax.device_count()
    return math.ceil(n_lanes / d) * d


def _put(tree: Any, sharding: NamedSharding | None) -> Any:
    return tree if sharding is None else jax.device_put(tree, sharding)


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


def run(
    config: TrainConfig | None = None,
    resume: str | os.PathLike | None = None,
    write: bool = True,
    hparams: Hyperparams | None = None,
    changes: Mapping[str, Any] | None = None,
) -> RunResult:
    """Train `config` (or resume the run in `resume`); see the module docstring.

    Args:
        config: the configuration (ignored when resuming: the run's config.json is used).
        resume: a run directory to continue.
        changes: field values to change when resuming (`resumed_config`): `total_steps` to
            extend a run, `chunk_updates`, `progress`.
        write: write the run directory (False: keep everything in memory, no checkpoints).
        hparams: traced hyperparameters with a leading seed axis (a sweep); default: the
            config's, broadcast over seeds.
    """
    if resume is not None:
        run_dir = Path(resume)
        config = resumed_config(run_dir, changes)
    else:
        if config is None:
            raise ValueError("run() needs a config or a run directory to resume")
        validate(config)
        run_dir = Path(config.run_dir) if config.run_dir else default_run_dir(config)
    result = _train({"": config}, run_dir, resume is not None, write, hparams, sweep=False)
    return result.runs[""]


def run_sweep(
    configs: Mapping[str, TrainConfig] | None = None,
    run_dir: str | os.PathLike | None = None,
    resume: str | os.PathLike | None = None,
    write: bool = True,
) -> SweepResult:
    """Train several configurations as the lanes of one program (module docstring).

    Args:
        configs: name -> configuration (names are the subdirectories of the run directory);
            they may differ only in `SWEEP_FIELDS`.
        run_dir: the sweep's directory (default: `runs/<env>-sweep-<time>`).
        resume: a sweep directory to continue (its `sweep.json` gives the configurations).
        write: write the run directory (False: keep everything in memory, no checkpoints).
    """
    if resume is not None:
        run_dir = Path(resume)
        _require_run_dir(run_dir, SWEEP_NAME)
        saved = json.loads((run_dir / SWEEP_NAME).read_text())["configs"]
        configs = {name: TrainConfig.from_json(json.dumps(c)) for name, c in saved.items()}
    else:
        if not configs:
            raise ValueError("run_sweep() needs configurations or a sweep directory to resume")
        for name in configs:
            if not name or "/" in name or name.startswith("."):
                raise ValueError(f"sweep entry name {name!r}: expected a plain directory name")
        for c in configs.values():
            validate(c)
        check_program_fields(list(configs.values()), allowed=SWEEP_FIELDS)
        first = next(iter(configs.values()))
        run_dir = Path(run_dir) if run_dir else default_run_dir(first, "sweep")
    return _train(dict(configs), run_dir, resume is not None, write, None, sweep=True)


def _require_run_dir(run_dir: Path, name: str) -> None:
    if not (run_dir / name).is_file():
        raise ValueError(f"{run_dir}: not a run directory to resume (no {name})")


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
        return cls(list(configs), list(configs.values()), [int(x) for x in starts], n_real,
                   padded_lanes(n_real) if n_padded is None else n_padded)  # fmt: skip

    def part(self, i: int) -> slice:
        return slice(self.starts[i], self.starts[i] + self.configs[i].n_seeds)

    def pad(self, tree: Any) -> Any:
        """Lanes `n_real ..` as copies of lane 0 (their results are dropped)."""
        extra = self.n_padded - self.n_real
        if extra == 0:
            return tree
        return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, 0)]), tree)


def program_inputs(
    configs: dict[str, TrainConfig], hparams: Hyperparams | None = None,
    n_padded: int | None = None,
):  # fmt: skip
    """The trainer serving every configuration, the lane keys `(lanes, 2)` and hyperparameters
    (leading lane axis; padded to a multiple of the device count), and the lane layout.

    Seed i of a configuration has the key `fold_in(PRNGKey(config.seed), i)`, whatever lanes
    sit beside it; `hparams` (with a leading seed axis) replaces a single configuration's.
    """
    lanes = _Lanes.of(configs, n_padded)
    base = lanes.configs[0]
    trainer = make_train(base, *base.make_env(), LaneValues.of(lanes.configs))
    keys = jnp.concatenate([seed_keys(c) for c in lanes.configs])
    if hparams is not None:
        hp = hparams.broadcast(base.n_seeds)
    else:
        hp = jax.tree.map(lambda *x: jnp.concatenate(x),
                          *[c.hyperparams().broadcast(c.n_seeds) for c in lanes.configs])  # fmt: skip
    return trainer, lanes.pad(keys), lanes.pad(hp), lanes


def trainer_inputs(config: TrainConfig, hparams: Hyperparams | None = None):
    """The trainer of `config`, its per-seed keys (n_seeds, 2) and its traced hyperparameters
    with a leading seed axis (default: the config's, broadcast over seeds); no padding."""
    trainer, keys, hp, _ = program_inputs({"": config}, hparams, n_padded=config.n_seeds)
    return trainer, keys, hp


def _train(
    configs: dict[str, TrainConfig], run_dir: Path, resume: bool, write: bool,
    hparams: Hyperparams | None, sweep: bool,
) -> SweepResult:  # fmt: skip
    """The loop behind `run` and `run_sweep`: one program for every lane of `configs`. The
    process that writes the run directory claims it for the whole run (`synjax.run_lock`)."""
    if not (write and jax.process_index() == 0):
        return _train_claimed(configs, run_dir, resume, write, hparams, sweep)
    with RunDirLock(run_dir):
        return _train_claimed(configs, run_dir, resume, write, hparams, sweep)


def _train_claimed(
    configs: dict[str, TrainConfig], run_dir: Path, resume: bool, write: bool,
    hparams: Hyperparams | None, sweep: bool,
) -> SweepResult:  # fmt: skip
    t_start = time.time()
    if resume and jax.process_count() > 1:  # only process 0 has the checkpoints
        raise ValueError("resuming runs in one process (without jax.distributed)")
    base = next(iter(configs.values()))
    is_main = jax.process_index() == 0  # the process that writes the run directory
    # With several processes, checkpointing gathers the carry, which every process takes part in.
    gather_carry = write and base.checkpoint and jax.process_count() > 1
    write = write and is_main
    trainer, keys, hp, lanes = program_inputs(configs, hparams)
    sharding = lane_sharding(lanes.n_padded)
    keys, hp = _put(keys, sharding), _put(hp, sharding)

    # Pin every carry leaf (leading lane axis) and metric (n, lanes) to the lane sharding, so
    # each chunk's output feeds the next call of the same compiled program.
    out_metrics = None if sharding is None else NamedSharding(sharding.mesh, P(None, "seeds"))
    init_fn = jax.jit(jax.vmap(trainer.init), out_shardings=sharding)
    _check_memory(base, lanes, jax.eval_shape(init_fn, keys, hp))
    ckpt = _Checkpointer(run_dir / "checkpoints") if write and base.checkpoint else None
    # Every chunk is the same program; updates past the end are no-ops, dropped below.
    chunk_len = min(base.chunk_updates, base.n_updates)
    chunk_fn = jax.jit(
        lambda c, h, start: trainer.run(c, h, chunk_len, start, seeds=True),
        donate_argnums=0,
        out_shardings=(sharding, out_metrics),
    )
    entry_dirs = [run_dir / name if sweep else run_dir for name in lanes.names]
    csvs = [d / CSV_NAME for d in entry_dirs]

    done_updates = 0
    if write:
        for d in entry_dirs:
            d.mkdir(parents=True, exist_ok=True)
        if not resume:
            if any(p.exists() for p in csvs) or (sweep and (run_dir / SWEEP_NAME).exists()):
                raise ValueError(f"run directory {run_dir} already holds a run; use --resume")
            if sweep:
                saved = {n: json.loads(c.to_json()) for n, c in configs.items()}
                _write_atomic(run_dir / SWEEP_NAME, json.dumps({"configs": saved}, indent=2))
            for d, c in zip(entry_dirs, lanes.configs, strict=True):
                _write_atomic(d / CONFIG_NAME, c.to_json())
    total = base.n_updates
    if resume:
        if ckpt is None or ckpt.latest() is None:
            raise ValueError(f"{run_dir}: no checkpoint to resume from")
        done_updates, carry = _restore_newest(ckpt, run_dir, init_fn, keys, hp, sharding, lanes)
        if done_updates > total:
            raise ValueError(
                f"config.total_steps = {base.total_steps}: expected at least the {done_updates} "
                f"updates ({done_updates * base.rollout_steps} steps) {run_dir} has done"
            )  # fmt: skip
        if write:  # a changed schedule (resumed_config) is the run's from now on
            for d, c in zip(entry_dirs, lanes.configs, strict=True):
                if (d / CONFIG_NAME).read_text() != c.to_json():
                    _write_atomic(d / CONFIG_NAME, c.to_json())
        for p in csvs:
            _truncate_csv(p, done_updates)
    else:
        carry = init_fn(keys, hp)
    before = _spent_before(run_dir, done_updates) if write else 0.0
    spent = lambda: None if before is None else before + time.time() - t_start  # noqa: E731

    parts = [lanes.part(i) for i in range(len(lanes.names))]
    all_metrics: list[dict[str, np.ndarray]] = []  # (lanes, n) per chunk, real lanes only
    if resume and done_updates:
        old = [read_metrics_csv(p) if p.exists() else None for p in csvs]
        if all(m is not None for m in old):
            all_metrics.append({k: np.concatenate([m[k][:, :done_updates] for m in old])
                                for k in old[0]})  # fmt: skip
    bar = _progress(base, lanes, total, done_updates) if (base.progress and is_main) else None
    train_s, timed_updates, trained, compile_s = 0.0, 0, done_updates < total, None
    reported: set[int] = set()  # lanes already reported non-finite (on_nonfinite="warn")
    try:
        if trained:  # compiled apart, so that the chunks' times are the training's alone
            chunk_fn, compile_s = _compile(chunk_fn, carry, hp)
        while done_updates < total:
            n = min(base.chunk_updates, total - done_updates)
            t0 = time.time()
            carry, m = chunk_fn(carry, hp, jnp.int32(done_updates))
            m = {k: np.asarray(v).T[: lanes.n_real, :n] for k, v in _gather(m).items()}
            train_s += time.time() - t0
            timed_updates += n
            all_metrics.append(m)
            if write:
                for p, part in zip(csvs, parts, strict=True):
                    _append_csv(p, {k: v[part] for k, v in m.items()}, done_updates)
            gone = _newly_nonfinite(m, lanes, done_updates, reported)
            if gone and base.on_nonfinite == "stop":
                kept = ckpt.latest() if ckpt is not None else None
                raise NonFiniteRun(
                    f"{gone[0]}; the run stops here (--on-nonfinite warn goes on), "
                    + (f"its last finite checkpoint is after {kept} updates in {run_dir}"
                       if kept is not None else "with no finite checkpoint")  # fmt: skip
                )
            for line in gone:
                print(f"warning: {line}", file=sys.stderr, flush=True)
            done_updates += n
            saved = _gather(carry) if gather_carry else carry
            if ckpt is not None:
                ckpt.save(done_updates, saved)
                _record_spent(run_dir, done_updates, spent(), ckpt.steps())
            if bar is not None:
                _advance(bar, base, lanes, n, m, train_s, timed_updates)
    finally:
        if bar is not None:
            bar.close()
        if ckpt is not None:
            ckpt.close()
    metrics = {k: np.concatenate([m[k] for m in all_metrics], axis=1) for k in all_metrics[0]}
    wall = time.time() - t_start
    # A finished run that is only reloaded keeps its total: the reload trained nothing.
    wall_total = None if before is None else before + (wall if trained else 0.0)
    rate = timed_updates * base.rollout_steps * lanes.n_real / train_s if timed_updates else None
    host_carry = jax.tree.map(lambda x: np.asarray(x)[: lanes.n_real], _gather(carry))
    runs = {}
    for name, c, d, part in zip(lanes.names, lanes.configs, entry_dirs, parts, strict=True):
        mine = {k: v[part] for k, v in metrics.items()}
        share = None if rate is None else rate * c.n_seeds / lanes.n_real
        summary = _summary(c, mine, wall, share, wall_total, compile_s)
        if write:
            _write_atomic(d / SUMMARY_NAME, json.dumps(summary, indent=2))
            from synjax.plotting import plot_training_curves

            plot_training_curves(mine, d / "curves.png", title=f"{c.env_id}: {c.method}")
        runs[name] = RunResult(d if write else None, c, mine,
                               jax.tree.map(lambda x, part=part: x[part], host_carry), summary)  # fmt: skip
    program = {
        "configs": {n: c.n_seeds for n, c in configs.items()},
        "lanes": lanes.n_real,
        "padded_lanes": lanes.n_padded,
        "wall_time_s": wall,
        "wall_time_total_s": wall_total,
        "compile_s": compile_s,  # the chunk program's
        "steps_per_s": rate,
        "devices": [str(d) for d in jax.devices()],
    }
    if write and sweep:
        _write_atomic(run_dir / SUMMARY_NAME, json.dumps(program, indent=2))
    return SweepResult(run_dir if write else None, runs, program)


def _available_memory() -> int | None:
    """Bytes the program may use: the devices' memory limits where they report one (GPU,
    TPU), else the host's physical memory; None when unknown."""
    limits = [(d.memory_stats() or {}).get("bytes_limit") for d in jax.local_devices()]
    if all(limits):
        return int(sum(limits))
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(config: TrainConfig, lanes: _Lanes, carry_shapes: Any) -> None:
    """Refuse, before compiling, a program whose training state and one rollout's batch (the
    lower bound of what an update holds: the observations, actions and the per-step values,
    kept about three times over while the epochs shuffle it) exceed the memory there is."""
    nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))  # noqa: E731
    carry = nbytes(carry_shapes)
    obs_bytes = nbytes(carry_shapes.obs) // max(lanes.n_padded * config.n_envs, 1)
    batch = lanes.n_padded * config.rollout_steps * (obs_bytes + 4 * 8) * 3
    need, have = carry + batch, _available_memory()
    if have is not None and need > have:
        raise ValueError(
            f"config.n_envs = {config.n_envs}, rollout_steps = {config.rollout_steps} over "
            f"{lanes.n_padded} lanes: the training state ({carry / 2**30:.1f} GiB) and one "
            f"rollout's batch (about {batch / 2**30:.1f} GiB) need more than the "
            f"{have / 2**30:.1f} GiB of memory here; use fewer envs, a shorter rollout or fewer seeds"
        )  # fmt: skip


class NonFiniteRun(ValueError):
    """A seed's parameters stopped being finite (`TrainConfig.on_nonfinite`)."""


# The losses looked at, in this order, to say what went non-finite first.
_LOSSES = ("policy_loss", "value_loss", "action_loss", "entropy", "approx_kl")


def _newly_nonfinite(m: dict[str, np.ndarray], lanes: _Lanes, first_update: int,
                     reported: set[int]) -> list[str]:  # fmt: skip
    """One line per lane (not in `reported`, which is updated) whose parameters went
    non-finite in this chunk's metrics `m` ((lanes, n) arrays): which seed of which config,
    at which update (1-based, as metrics.csv), and what was non-finite there."""
    flag = m.get("params_finite")
    if flag is None:
        return []
    lines = []
    for lane in np.flatnonzero((flag == 0).any(axis=1)):
        if lane in reported:
            continue
        reported.add(int(lane))
        u = int(np.flatnonzero(flag[lane] == 0)[0])
        i = max(i for i, start in enumerate(lanes.starts) if start <= lane)
        name = f" of {lanes.names[i]}" if len(lanes.names) > 1 else ""
        losses = [k for k in _LOSSES if k in m and not np.isfinite(m[k][lane, u])]
        what = f"{', '.join(losses)} non-finite, then the parameters" if losses else "the parameters"
        lines.append(f"seed {lane - lanes.starts[i]}{name} went non-finite at update "
                     f"{first_update + u + 1}: {what}")  # fmt: skip
    return lines


def _compile(chunk_fn, carry: Any, hp: Hyperparams):
    """`(compiled chunk program, seconds)`: `chunk_fn` compiled for carries shaped and placed
    like `carry` (which may still be computing: only its shapes and shardings are read)."""
    t0 = time.time()
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), carry)
    compiled = chunk_fn.lower(like, hp, jnp.int32(0)).compile()
    return compiled, time.time() - t0


def _abstract(init_fn, keys: jax.Array, hp: Hyperparams, sharding: NamedSharding | None) -> Any:
    """The carry's shapes, dtypes and placement for an orbax restore. The placement is always
    given (one device when `sharding` is None), so a checkpoint written with another device
    count restores here too."""
    abstract = jax.eval_shape(init_fn, keys, hp)
    sharding = sharding or SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), abstract)


def _restore_newest(ckpt, run_dir: Path, init_fn, keys, hp, sharding, lanes: _Lanes):
    """`(updates, carry)` of the newest checkpoint that restores. One that does not (its files
    truncated or deleted) is reported in one line on stderr and deleted, and the one before it
    is tried; when none restores, a ValueError says so."""
    failed: list[tuple[int, str]] = []
    for step in sorted(ckpt.steps(), reverse=True):
        try:
            carry = _restore(ckpt, step, init_fn, keys, hp, sharding, lanes, ckpt.lanes(step))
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


def _restore(ckpt, step: int, init_fn, keys, hp, sharding, lanes: _Lanes, stored: int | None):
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
        trainer, keys, hp, lanes = program_inputs({"": config}, n_padded=ckpt.lanes())
        init_fn = jax.vmap(trainer.init)
        carry = ckpt.restore(updates, _abstract(init_fn, keys, hp, None))
        return config, jax.tree.map(lambda x: x[: lanes.n_real], carry), int(updates)
    finally:
        ckpt.close()


def _gather(tree: Any) -> Any:
    """Every leaf's global value as host numpy, on every process (a collective: with several
    processes each must call it, in the same order); on one process, `tree` itself."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def _append_csv(path: Path, m: dict[str, np.ndarray], first_update: int) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["seed", "update"] + sorted(m))
        w.writerows(_metric_rows(m, first_update))
        f.flush()
        os.fsync(f.fileno())


def _progress(config: TrainConfig, lanes: _Lanes, total: int, done: int):
    """A bar over the env steps of one lane (each seed of each configuration takes as many)."""
    from tqdm.auto import tqdm

    what = (f"{config.method} x{config.n_seeds}" if len(lanes.names) == 1
            else f"{len(lanes.names)} configs, {lanes.n_real} lanes")  # fmt: skip
    return tqdm(
        total=total * config.rollout_steps,
        initial=done * config.rollout_steps,
        unit="step",
        unit_scale=True,
        desc=f"{config.env_id} {what}",
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} env steps per seed "
        "[{elapsed}<{remaining}{postfix}]",
        dynamic_ncols=True,
    )


def _advance(
    bar, config: TrainConfig, lanes: _Lanes, n: int, m: dict[str, np.ndarray], train_s: float,
    timed: int,
) -> None:  # fmt: skip
    ret = m["mean_return"][:, -1]
    post = {"return": f"{np.nanmean(ret):.2f}" if not np.all(np.isnan(ret)) else "-"}
    ev = m.get("eval_return")
    if ev is not None and not np.all(np.isnan(ev)):
        post["eval"] = f"{np.nanmean(ev[:, ~np.all(np.isnan(ev), axis=0)][:, -1]):.2f}"
    if timed:  # over every lane, the chunks that did not compile
        rate = timed * config.rollout_steps * lanes.n_real / train_s
        post["env steps/s, all seeds"] = f"{rate:,.0f}"
    bar.set_postfix(post)
    bar.update(n * config.rollout_steps)


# What a return means, per env family: shown beside the figures a run ends with.
RETURN_SCALES = {
    "CliffCircular": "a return of 20 is a full lap, every track cell credited",
    "River": "a return of 10 is a full lap",
    "CartPole": "500 is the most an episode can return",
}
METHOD_NAMES = {"ppo": "PPO", "static_bc": "BC (static expert)", "ppo_static_bc": "PPO+StaticBC",
                "ppo_dynamic_bc": "PPO+DynamicBC"}  # fmt: skip


def mean_se(values: Any) -> tuple[float | None, float | None]:
    """Mean and standard error of the mean of the non-NaN `values` (0 for a single value;
    `(None, None)` when there are none)."""
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def run_report(result: RunResult) -> str:
    """A few lines for a person at the end of a run: per seed and mean ± standard error over
    seeds of the final training return and evaluations (rounded; `summary.json` keeps full
    precision), with what a return is out of, the wall time and throughput, and where the
    curves are."""
    c, s = result.config, result.summary
    scale = next((v for k, v in RETURN_SCALES.items() if c.env_id.startswith(k)), None)
    demos = ""
    if c.uses_expert:
        path = c.demos_path()
        if path is None:
            demos = ", scripted demonstrations"
        elif c.demos in ("auto", "human"):  # the shipped file (TrainConfig.demos_path)
            demos = ", the paper's human demonstrations"
        else:
            demos = f", demonstrations {path}"
    steps = s["env_steps_per_seed"]
    lines = [f"{METHOD_NAMES.get(c.method, c.method)} on {c.env_id}: {c.n_seeds} seed(s) x "
             f"{steps:,} env steps{demos}"]  # fmt: skip
    rows = [
        ("training return, last 100 episodes", "mean_return_last100"),
        (f"evaluation, final ({'greedy' if c.eval_greedy else 'sampled'}, {c.n_eval_episodes} episodes)",
         "final_eval_return"),
        ("evaluation, best during training", "best_eval_return"),
        ("expert evaluation, final", "final_expert_eval_return"),
    ]  # fmt: skip
    width = max(len(r[0]) for r in rows)
    header = " " * width + "  " + "".join(f"{'seed ' + str(i):>8}" for i in range(c.n_seeds))
    lines.append(header + f"  {'mean ± s.e.':>14}")
    for label, key in rows:
        v = [x[key] for x in s["seeds"]]
        if all(x is None for x in v):
            continue
        vals = np.array([np.nan if x is None else x for x in v], float)
        cells = "".join(f"{'-':>8}" if np.isnan(x) else f"{x:>8.1f}" for x in vals)
        mean, se = mean_se(vals)
        lines.append(f"{label:<{width}}  {cells}  {f'{mean:.2f} ± {se:.2f}':>14}")
    if scale:
        lines.append(f"({scale})")
    wall = s.get("wall_time_total_s") or s.get("wall_time_s")
    timing = f"wall time {wall:.0f} s" if wall is not None else "wall time not recorded"
    if s.get("compile_s"):
        timing += f" (compile {s['compile_s']:.0f} s)"
    if s.get("steps_per_s"):
        timing += (f"; {s['steps_per_s']:,.0f} env steps/s over all seeds after compiling, "
                   f"{len(s['devices'])} device(s)")  # fmt: skip
    lines.append(timing)
    if result.run_dir is not None:
        lines.append(f"curves: {result.run_dir / 'curves.png'}")
    return "\n".join(lines)


def use_compilation_cache(path: str | os.PathLike | None) -> None:
    """Keep compiled programs on disk in `path` (JAX's persistent compilation cache), so that a
    later process running the same program with the same shapes, devices and jax version loads
    it instead of compiling it again; the results are those of a fresh compile (the same
    executable). `None` or an empty path leaves JAX's setting alone, as does a cache directory
    the caller already chose (`JAX_COMPILATION_CACHE_DIR`). Call before anything compiles. The
    cache is trusted code: keep it in a directory only you can write.
    """
    if not path or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    Path(path).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def default_compilation_cache() -> Path:
    """`$XDG_CACHE_HOME/synjax/xla`, or `~/.cache/synjax/xla`."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "synjax" / "xla"


def configure_cpu_devices(n_lanes: int, requested: int = 0) -> int:
    """Split the CPU into several XLA devices (one per core, at most one per lane) before JAX
    starts its backend, so that the lanes (seeds) run on every core; a lane count that the
    device count does not divide is padded (`padded_lanes`).

    Does nothing when XLA_FLAGS already sets a device count. Once the backend has started the
    count is fixed: a `requested` count it cannot give is an error, and an automatic split it
    can no longer make is a warning. Returns the device count chosen (1 when nothing was done).
    """
    import warnings

    from jax._src import xla_bridge

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 1
    if requested:
        n = requested
    else:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        n = max(1, min(cores or 1, n_lanes))
    if xla_bridge.backends_are_initialized():
        have = jax.local_device_count()
        if requested and have != requested:
            raise RuntimeError(
                f"devices = {requested} requested, but the JAX backend has already started with "
                f"{have} device(s); choose the device count before anything runs JAX"
            )  # fmt: skip
        if n > have and jax.default_backend() == "cpu":
            warnings.warn(
                f"{n_lanes} lanes could use {n} CPU devices, but the JAX backend has already "
                f"started with {have}: something ran JAX before configure_cpu_devices",
                stacklevel=2,
            )  # fmt: skip
        return 1
    if n > 1:
        jax.config.update("jax_num_cpu_devices", n)
    return n
