"""The training loop: one program for every lane, run in chunks, its results written between them.

`run` and `run_sweep` check their configurations and find the run directory; `_train` claims
it and `_train_claimed` runs one sitting: build the program (`_program`), start it fresh or
from the newest checkpoint (`_start`), run the chunks (`_chunk`: the same compiled program
each time, then metrics, non-finite check, checkpoint, progress) and gather the results
(`_finish`). What each step writes is in `run_dir`, `checkpoints` and `progress`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from synjax.agents.config import TRACED_FIELDS, Hyperparams, TrainConfig, check_env, validate
from synjax.agents.lanes import LANE_FIELDS, check_program_fields
from synjax.run_lock import RunDirLock, require_free
from synjax.runner.checkpoints import (
    CheckpointNotWritten,
    _Checkpointer,
    _restore_newest,
    check_recorded_settings,
    settings_record,
)
from synjax.runner.lanes import (
    _gather,
    _Lanes,
    _put,
    expert_sources,
    init_program,
    lane_block_map,
    lane_sharding,
    program_env_params,
    program_inputs,
)
from synjax.runner.loggers import Loggers, check_loggers, open_loggers
from synjax.runner.progress import _advance, _progress
from synjax.runner.results import RunResult, SweepResult
from synjax.runner.run_dir import (
    SWEEP_NAME,
    RunWriteError,
    _program_summary,
    _record_spent,
    _require_run_dir,
    _RunFiles,
    _spent_before,
    _summary,
    check_placement,
    check_run_dir_path,
    default_run_dir,
    disk_full,
    make_run_dir,
    not_writable,
    resumed_config,
    sweep_configs,
    why_not_written,
)
from synjax.runner.safety import (
    NonFiniteRun,
    WeakExpert,
    _check_memory,
    _newly_nonfinite,
    weak_experts,
)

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
            extend a run, `chunk_updates`, `progress`, `log`.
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
    check_env(config)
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
        configs = sweep_configs(run_dir)
    else:
        if not configs:
            raise ValueError("run_sweep() needs configurations or a sweep directory to resume")
        for name in configs:
            if not name or "/" in name or name.startswith("."):
                raise ValueError(f"sweep entry name {name!r}: expected a plain directory name")
        for c in configs.values():
            validate(c)
            check_env(c)
        check_program_fields(list(configs.values()), allowed=SWEEP_FIELDS)
        first = next(iter(configs.values()))
        run_dir = Path(run_dir) if run_dir else default_run_dir(first, "sweep")
    return _train(dict(configs), run_dir, resume is not None, write, None, sweep=True)


def _train(
    configs: dict[str, TrainConfig],
    run_dir: Path,
    resume: bool,
    write: bool,
    hparams: Hyperparams | None,
    sweep: bool,
) -> SweepResult:
    """The loop behind `run` and `run_sweep`: one program for every lane of `configs`. The
    process that writes the run directory claims it for the whole run (`synjax.run_lock`),
    once the program is built: a configuration refused on the way leaves no directory."""
    claims = write and jax.process_index() == 0
    check_loggers(next(iter(configs.values())), write=write, writes_here=claims)
    if claims:
        check_run_dir_path(run_dir)
        check_placement(run_dir, own=tuple(configs) if sweep else ())
        require_free(run_dir)  # at once, before the program's build (claimed after it)
    prog = _program(configs, hparams)
    if not claims:
        return _train_claimed(prog, configs, run_dir, resume, write, sweep)
    make_run_dir(run_dir)
    lock = RunDirLock(run_dir)
    try:
        lock.acquire()
    except OSError as e:  # RunDirBusy is a ValueError: it passes
        raise not_writable(run_dir, resume, e) from None
    try:
        return _train_claimed(prog, configs, run_dir, resume, write, sweep)
    finally:
        lock.release()


@dataclass(frozen=True)
class _ChunkProgram:
    """`Trainer.run` of a chunk of updates jitted with the env params as an argument:
    `(carry, hp, start) -> (carry, metrics)`, the carry donated."""

    jitted: Any
    env_params: Any  # placed as the program's arguments (`program_env_params`)

    def __call__(self, carry: Any, hp: Hyperparams, start: jax.Array) -> tuple[Any, Any]:
        return self.jitted(carry, hp, start, self.env_params)

    def lower(self, carry: Any, hp: Hyperparams, start: Any = 0) -> Any:
        """The program lowered for carries shaped and placed like `carry` (abstract or not)."""
        return self.jitted.lower(carry, hp, jnp.int32(start), self.env_params)

    def compile(self, carry: Any, hp: Hyperparams) -> Callable[..., tuple[Any, Any]]:
        """`lower`, compiled: `(carry, hp, start) -> (carry, metrics)`."""
        compiled = self.lower(carry, hp).compile()
        return lambda c, h, start: compiled(c, h, start, self.env_params)


@dataclass
class _Program:
    """The one program every lane runs: its lanes, their keys and hyperparameters placed on the
    lane sharding, and the jitted init and chunk functions."""

    base: TrainConfig  # the first configuration: every field but the lane ones is shared
    lanes: _Lanes
    keys: jax.Array
    hp: Hyperparams
    sharding: NamedSharding | None
    init_fn: Any
    chunk_fn: Any
    demo_act: np.ndarray | None  # the experts' demonstration actions (None: no expert)


@dataclass
class _State:
    """How far a sitting has come: the carry after `done` updates, and the metrics so far."""

    carry: Any
    done: int
    metrics: list[dict[str, np.ndarray]]  # (lanes, n) per chunk, real lanes only
    train_s: float = 0.0  # seconds in the chunks (compilation excluded)
    timed: int = 0  # updates those chunks did
    reported: set[int] = field(default_factory=set)  # lanes reported non-finite ("warn")
    # Each metrics.csv's size at each checkpoint (None: at the start), to cut back to.
    sizes: dict[int | None, dict[Path, int | None]] = field(default_factory=dict)


def _train_claimed(
    prog: _Program,
    configs: dict[str, TrainConfig],
    run_dir: Path,
    resume: bool,
    write: bool,
    sweep: bool,
) -> SweepResult:
    t_start = time.time()
    if resume and jax.process_count() > 1:  # only process 0 has the checkpoints
        raise ValueError("resuming runs in one process (without jax.distributed)")
    base = next(iter(configs.values()))
    is_main = jax.process_index() == 0  # the process that writes the run directory
    # With several processes, checkpointing gathers the carry, which every process takes part in.
    gather_carry = write and base.checkpoint and jax.process_count() > 1
    write = write and is_main
    ckpt = None
    if write and base.checkpoint:
        ckpt = _Checkpointer(run_dir / "checkpoints", settings=settings_record(configs))
    files = _RunFiles.of(run_dir, prog.lanes.names, sweep)
    state = _start(prog, configs, files, ckpt, resume=resume, write=write)
    before = _spent_before(run_dir, state.done) if write else 0.0
    spent = lambda: None if before is None else before + time.time() - t_start  # noqa: E731
    bar = None
    if base.progress and is_main:
        bar = _progress(base, prog.lanes, base.n_updates, state.done)
    trained = state.done < base.n_updates
    loggers = Loggers([], [], base.rollout_steps)  # none: this process writes no files
    if write:
        history = state.metrics[0] if state.metrics else None  # metrics.csv's rows so far
        loggers = open_loggers(configs, run_dir, sweep=sweep, history=history, fresh=not resume)
    try:
        compile_s = _run_chunks(
            prog,
            state,
            files=files,
            write=write,
            ckpt=ckpt,
            loggers=loggers,
            gather_carry=gather_carry,
            spent=spent,
            bar=bar,
        )
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM in the CLI: the files as at a checkpoint
        kept = ckpt.confirmed if ckpt is not None else None
        if write:
            files.roll_back(state.sizes.get(kept, state.sizes.get(None, {})))
        raise RunInterrupted(files.root if write else None, kept, base.n_updates) from None
    wall = time.time() - t_start
    # A finished run that is only reloaded keeps its total: the reload trained nothing.
    wall_total = None if before is None else before + (wall if trained else 0.0)
    try:
        return _finish(
            prog,
            state,
            configs,
            files,
            write=write,
            wall=wall,
            wall_total=wall_total,
            compile_s=compile_s,
        )
    except OSError as e:
        raise RunWriteError(
            f"{files.root}: cannot write the results ({why_not_written(e)}: {e.filename}); "
            f"the training is done and checkpointed: fix that, then --resume {files.root} "
            "writes them"
        ) from None
    except KeyboardInterrupt:  # while writing the results: the training is checkpointed
        kept = ckpt.confirmed if ckpt is not None else None
        raise RunInterrupted(files.root if write else None, kept, base.n_updates) from None


def _run_chunks(
    prog: _Program,
    state: _State,
    *,
    files: _RunFiles,
    write: bool,
    ckpt: _Checkpointer | None,
    loggers: Loggers,
    gather_carry: bool,
    spent: Callable[[], float | None],
    bar,
) -> float | None:
    """Compile the chunk program and run the chunks left (`_chunk`); the compile's seconds (None
    when nothing was left to train). A failed write is a `RunWriteError` (`_not_written`)."""
    compile_s = None
    try:
        if state.done < prog.base.n_updates:  # compiled apart: the chunks' times are training's
            compiled, compile_s = _compile(prog.chunk_fn, state.carry, prog.hp)
        while state.done < prog.base.n_updates:
            _chunk(
                prog,
                state,
                compiled,
                files=files,
                write=write,
                ckpt=ckpt,
                loggers=loggers,
                gather_carry=gather_carry,
                spent=spent,
                bar=bar,
            )
        if ckpt is not None:
            with _interrupts_held():
                ckpt.wait()  # the last checkpoint is whole before the run counts as done
    except (CheckpointNotWritten, OSError) as e:
        raise _not_written(e, state, files, ckpt) from None
    finally:
        if bar is not None:
            bar.close()
        if ckpt is not None:
            ckpt.close()
        loggers.close()
    return compile_s


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C (or SIGTERM in the CLI), its files as at checkpoint `kept`."""

    def __init__(self, run_dir: Path | None, kept: int | None, n_updates: int):
        super().__init__(run_dir, kept, n_updates)
        self.run_dir, self.kept, self.n_updates = run_dir, kept, n_updates

    def line(self) -> str:
        """What a person needs: where the run stands and how to go on."""
        if self.run_dir is None:
            return "interrupted (nothing was written)"
        if self.kept is None:
            return (
                f"interrupted before the first checkpoint: {self.run_dir} holds no training "
                "to resume; run it again to start over"
            )
        return (
            f"interrupted: {self.run_dir} is as at its checkpoint after {self.kept} of "
            f"{self.n_updates} updates; --resume {self.run_dir} continues it exactly"
        )


def _not_written(e: Exception, state: _State, files: _RunFiles, ckpt) -> RunWriteError:
    """The line for a run that could not write its files: the run directory is cut back to
    its newest whole checkpoint (metrics.csv rows past it removed, in place; orbax's unfinished
    folder removed), and the line says what failed, the space a checkpoint needs and how to
    go on."""
    cause = e.cause if isinstance(e, CheckpointNotWritten) else e
    kept = ckpt.confirmed if ckpt is not None else None
    files.roll_back(state.sizes.get(kept, state.sizes.get(None, {})))
    if isinstance(e, CheckpointNotWritten) and e.step is not None:
        ckpt.remove_unfinished(e.step)
        what = f"the checkpoint after {e.step} updates (about {_mib(state.carry)} MiB)"
    else:
        what = getattr(cause, "filename", None) or "the run's files"
    where = (
        f"its checkpoint after {kept} updates"
        if kept is not None
        else "its start (no checkpoint was written)"
    )
    then = f"--resume {files.root}" if kept is not None else "run it again"
    free = shutil.disk_usage(files.root).free if files.root.exists() else None
    room = f", {free / 2**20:.1f} MiB free" if free is not None and disk_full(cause) else ""
    return RunWriteError(
        f"{files.root}: cannot write {what}: {why_not_written(cause)}{room}; the run directory "
        f"is as it was at {where}: free space (or fix the cause), then {then}"
    )


def _mib(tree: Any) -> str:
    return f"{sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)) / 2**20:.1f}"


def _program(configs: dict[str, TrainConfig], hparams: Hyperparams | None) -> _Program:
    """The program serving every lane of `configs`, refused before compiling when it would not
    fit in memory (`_check_memory`)."""
    trainer, keys, hp, lanes = program_inputs(configs, hparams)
    base = lanes.configs[0]
    sharding = lane_sharding(lanes.n_padded)
    sources = expert_sources(keys, hp)  # lanes that train one initial expert train it once
    keys, hp = _put(keys, sharding), _put(hp, sharding)
    # Pin every carry leaf (leading lane axis) and metric (n, lanes) to the lane sharding, so
    # each chunk's output feeds the next call of the same compiled program.
    out_metrics = None if sharding is None else NamedSharding(sharding.mesh, P(None, "seeds"))
    env_params = program_env_params(trainer, sharding)
    init_fn = init_program(trainer, sources, sharding, env_params)  # demonstrations: arguments
    _check_memory(base, lanes, jax.eval_shape(init_fn, keys, hp))
    # Every chunk is the same program; updates past the end are no-ops, dropped in `_chunk`.
    chunk_len = min(base.chunk_updates, base.n_updates)
    lane_map = lane_block_map(sharding)
    chunk = lambda c, h, start, e: trainer.with_env_params(e).run(  # noqa: E731
        c, h, chunk_len, start, lane_map=lane_map
    )
    jitted = jax.jit(chunk, donate_argnums=0, out_shardings=(sharding, out_metrics))
    chunk_fn = _ChunkProgram(jitted, env_params)
    demo_act = trainer.expert.demo_act if trainer.expert.network is not None else None
    return _Program(base, lanes, keys, hp, sharding, init_fn, chunk_fn, demo_act)


def _start(
    prog: _Program,
    configs: dict[str, TrainConfig],
    files: _RunFiles,
    ckpt: _Checkpointer | None,
    *,
    resume: bool,
    write: bool,
) -> _State:
    """Where a sitting starts. A fresh run writes its directory's static files (`write`) and
    starts from the initial carry; a resumed one continues from its newest checkpoint that
    restores, its files cut back to that checkpoint, with the metrics they hold up to it."""
    if not resume:
        if write:
            files.check_new()
        carry = prog.init_fn(prog.keys, prog.hp)
        _check_experts(prog, carry)  # before any file: a stopped run leaves none
        if write:
            files.make_dirs()
            files.write_new(configs)
        return _State(carry, 0, [], sizes={None: files.sizes()})
    if write:
        files.make_dirs()
    if ckpt is None:
        raise ValueError(f"{files.root}: no checkpoint to resume from (checkpoint=False)")
    if ckpt.latest() is None:  # stopped before its first checkpoint: continuing is starting
        print(
            f"warning: {files.root}: no checkpoint yet (the run stopped before its first); "
            "training it from the start",
            file=sys.stderr,
            flush=True,
        )
        files.resume_at(configs, 0)
        files.roll_back({p: None for p in files.csvs})  # its rows of updates no checkpoint has
        return _State(prog.init_fn(prog.keys, prog.hp), 0, [], sizes={None: files.sizes()})
    check_recorded_settings(ckpt, configs, files.root)
    done, carry = _restore_newest(
        ckpt,
        files.root,
        init_fn=prog.init_fn,
        keys=prog.keys,
        hp=prog.hp,
        sharding=prog.sharding,
        lanes=prog.lanes,
    )
    base = prog.base
    if done > base.n_updates:
        raise ValueError(
            f"config.total_steps = {base.total_steps}: expected at least the {done} "
            f"updates ({done * base.rollout_steps} steps) {files.root} has done"
        )
    metrics = jax.eval_shape(prog.chunk_fn, carry, prog.hp, jnp.int32(0))[1]
    files.check_metrics(done, [c.n_seeds for c in prog.lanes.configs], list(metrics))
    files.resume_at(configs, done)  # a checkpoint is only there when the run directory is written
    ckpt.confirmed = done
    old = files.read_metrics(done) if done else None
    return _State(carry, done, [] if old is None else [old], sizes={done: files.sizes()})


def _check_experts(prog: _Program, carry: Any) -> None:
    """Stop (or warn, `on_weak_expert`) when an initial expert's fit collapsed (`weak_experts`)."""
    act = prog.demo_act
    if act is None or carry.synergy.expert_accuracy is None:
        return
    accuracy = np.asarray(_gather(carry.synergy.expert_accuracy))
    line = weak_experts(accuracy, prog.lanes, act)
    if line is None:
        return
    if prog.base.on_weak_expert == "stop":
        raise WeakExpert(f"{line}; the run stops before training (--on-weak-expert warn goes on)")
    print(f"warning: {line}", file=sys.stderr, flush=True)


def _compile(chunk_fn, carry: Any, hp: Hyperparams):
    """`(compiled chunk program, seconds)`: `chunk_fn` compiled for carries shaped and placed
    like `carry` (which may still be computing: only its shapes and shardings are read)."""
    t0 = time.time()
    like = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), carry
    )
    compiled = chunk_fn.compile(like, hp)
    return compiled, time.time() - t0


def _chunk(
    prog: _Program,
    state: _State,
    compiled,
    *,
    files: _RunFiles,
    write: bool,
    ckpt: _Checkpointer | None,
    loggers: Loggers,
    gather_carry: bool,
    spent: Callable[[], float | None],
    bar,
) -> None:
    """One chunk of updates: run, gather its metrics to the host, append them to the csvs
    (when this process `write`s), stop or warn on a seed gone non-finite, checkpoint the carry
    with the wall time spent so far, and advance the progress bar."""
    base, lanes = prog.base, prog.lanes
    n = min(base.chunk_updates, base.n_updates - state.done)
    t0 = time.time()
    state.carry, m = compiled(state.carry, prog.hp, jnp.int32(state.done))
    m = {k: np.asarray(v).T[: lanes.n_real, :n] for k, v in _gather(m).items()}
    state.train_s += time.time() - t0
    state.timed += n
    state.metrics.append(m)
    with _interrupts_held():  # the files and the checkpoint move on together, or not at all
        _record_chunk(
            prog,
            state,
            m,
            n,
            files=files,
            write=write,
            ckpt=ckpt,
            loggers=loggers,
            gather_carry=gather_carry,
            spent=spent,
        )
    if bar is not None:
        _advance(bar, base, lanes, n, m, state.train_s, state.timed)


def _record_chunk(
    prog: _Program,
    state: _State,
    m: dict[str, np.ndarray],
    n: int,
    *,
    files: _RunFiles,
    write: bool,
    ckpt: _Checkpointer | None,
    loggers: Loggers,
    gather_carry: bool,
    spent: Callable[[], float | None],
) -> None:
    """A chunk's metrics appended (and logged), its non-finite lanes reported, its checkpoint
    started."""
    base, lanes = prog.base, prog.lanes
    if write:
        files.append_metrics(m, [lanes.part(i) for i in range(len(lanes.names))], state.done)
    loggers.write(m, state.done)
    gone = _newly_nonfinite(m, lanes, state.done, state.reported)
    if gone and base.on_nonfinite == "stop":
        kept = ckpt.latest() if ckpt is not None else None
        raise NonFiniteRun(
            f"{gone[0]}; the run stops here (--on-nonfinite warn goes on), "
            + (
                f"its last finite checkpoint is after {kept} updates in {files.root}"
                if kept is not None
                else "with no finite checkpoint"
            )
        )
    for line in gone:
        print(f"warning: {line}", file=sys.stderr, flush=True)
    state.done += n
    saved = _gather(state.carry) if gather_carry else state.carry  # every process takes part
    if ckpt is not None:
        state.sizes[state.done] = files.sizes()  # metrics.csv as this checkpoint covers it
        ckpt.save(state.done, saved)
        _record_spent(files.root, state.done, spent(), ckpt.steps())


def _raise_interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM acts as Ctrl-C until the block ends: a run in it stops as at a checkpoint
    (`RunInterrupted`). Only in the main thread (where signals are handled); the handler
    before is put back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _interrupts_held():
    """Hold Ctrl-C (and SIGTERM where a handler of the caller's takes it, as the CLI's does)
    until the block ends, then let it act: an interrupt never lands between a chunk's rows and
    its checkpoint's start, so the run stops as at a checkpoint. Only in the main thread (where
    signals are handled); elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            previous[sig] = handler
            signal.signal(sig, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if held:
        previous[held[0]](held[0], None)


def _finish(
    prog: _Program,
    state: _State,
    configs: dict[str, TrainConfig],
    files: _RunFiles,
    *,
    write: bool,
    wall: float,
    wall_total: float | None,
    compile_s: float | None,
) -> SweepResult:
    """Each configuration's results (its metrics, carry and summary; when this process
    `write`s, also its `summary.json` and `curves.png`) and the program's summary."""
    lanes, base = prog.lanes, prog.base
    metrics = {k: np.concatenate([m[k] for m in state.metrics], axis=1) for k in state.metrics[0]}
    rate = state.timed * base.rollout_steps * lanes.n_real / state.train_s if state.timed else None
    host_carry = jax.tree.map(lambda x: np.asarray(x)[: lanes.n_real], _gather(state.carry))
    runs = {}
    for i, (name, c) in enumerate(zip(lanes.names, lanes.configs, strict=True)):
        part = lanes.part(i)
        mine = {k: v[part] for k, v in metrics.items()}
        share = None if rate is None else rate * c.n_seeds / lanes.n_real
        summary = _summary(c, mine, wall, share, wall_total, compile_s)
        if write:
            files.write_results(i, c, summary, mine)
        runs[name] = RunResult(
            files.dirs[i] if write else None,
            c,
            mine,
            jax.tree.map(lambda x, part=part: x[part], host_carry),
            summary,
        )
    program = _program_summary(
        configs,
        lanes=lanes.n_real,
        padded_lanes=lanes.n_padded,
        wall=wall,
        wall_total=wall_total,
        compile_s=compile_s,
        steps_per_s=rate,
    )
    if write:
        files.write_program_summary(program)
    return SweepResult(files.root if write else None, runs, program)
