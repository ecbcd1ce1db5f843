"""The training loop: one program for every lane, run in chunks, its results written between them.

`run` and `run_sweep` check their configurations and find the run directory; `_train` claims
it and `_train_claimed` runs one sitting. What each step writes is in `run_dir`,
`checkpoints` and `progress`.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from synjax.agents.config import (
    LANE_FIELDS,
    TRACED_FIELDS,
    Hyperparams,
    TrainConfig,
    check_program_fields,
    validate,
)
from synjax.run_lock import RunDirLock
from synjax.runner.checkpoints import _Checkpointer, _restore_newest
from synjax.runner.lanes import _gather, _put, lane_sharding, program_inputs
from synjax.runner.progress import _advance, _progress
from synjax.runner.results import RunResult, SweepResult
from synjax.runner.run_dir import (
    CONFIG_NAME,
    CSV_NAME,
    SUMMARY_NAME,
    SWEEP_NAME,
    _append_csv,
    _record_spent,
    _require_run_dir,
    _spent_before,
    _summary,
    _truncate_csv,
    _write_atomic,
    default_run_dir,
    read_metrics_csv,
    resumed_config,
)
from synjax.runner.safety import NonFiniteRun, _check_memory, _newly_nonfinite

# What the configurations of one sweep may differ in; everything else is the shared program.
SWEEP_FIELDS: tuple[str, ...] = TRACED_FIELDS + LANE_FIELDS + ("n_seeds", "run_dir")


def run(
    config: TrainConfig | None = None,
    resume: str | os.PathLike | None = None,
    write: bool = True,
    hparams: Hyperparams | None = None,
    changes: Mapping[str, Any] | None = None,
) -> RunResult:
    """Train `config` (or resume the run in `resume`); see the `synjax.runner` docstring.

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
    """Train several configurations as the lanes of one program (`synjax.runner` docstring).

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


def _compile(chunk_fn, carry: Any, hp: Hyperparams):
    """`(compiled chunk program, seconds)`: `chunk_fn` compiled for carries shaped and placed
    like `carry` (which may still be computing: only its shapes and shardings are read)."""
    t0 = time.time()
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), carry)
    compiled = chunk_fn.lower(like, hp, jnp.int32(0)).compile()
    return compiled, time.time() - t0
