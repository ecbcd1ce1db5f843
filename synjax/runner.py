"""Running a training job: seeds vmapped and sharded, chunks, progress, metrics, checkpoints.

`run(config)` trains `config.n_seeds` seeds as one program (`jit(vmap(trainer.run))`), the seed
axis sharded over the visible devices. The scan runs in chunks of `chunk_updates` updates (the
same compiled program each chunk; a shorter final chunk compiles once more); between chunks:

* a progress bar (env steps per seed, steps/s over all seeds, latest mean return),
* `metrics.csv` gets one row per update per seed,
* the full training carry is checkpointed with orbax (written to a temporary directory and
  renamed into place, so a kill mid-write leaves the previous checkpoint intact).

`run(config, resume=RUN_DIR)` continues a stopped run from its latest checkpoint; rows of
`metrics.csv` beyond that checkpoint are dropped first, so the files and the final carry equal
those of an uninterrupted run bit for bit.

A run directory holds `config.json`, `metrics.csv`, `summary.json`, `checkpoints/`, `curves.png`
and `timing.json` (the wall time spent on the run when each checkpoint was written, so that a
resumed run's summary also gives its total over all sittings, `wall_time_total_s`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, SingleDeviceSharding
from jax.sharding import PartitionSpec as P

from synjax.agents.config import Hyperparams, TrainConfig, validate
from synjax.agents.ppo import TrainCarry, make_train

CSV_NAME, CONFIG_NAME, SUMMARY_NAME = "metrics.csv", "config.json", "summary.json"
TIMING_NAME = "timing.json"


@dataclass
class RunResult:
    """What a finished run returns (host numpy arrays)."""

    run_dir: Path | None
    config: TrainConfig
    metrics: dict[str, np.ndarray]  # (n_seeds, n_updates) per metric
    carry: TrainCarry
    summary: dict[str, Any]


def seed_keys(config: TrainConfig) -> jax.Array:
    """(n_seeds, 2) uint32 keys: seed i is fold_in(PRNGKey(config.seed), i)."""
    base = jax.random.PRNGKey(config.seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(config.n_seeds))


def seed_sharding(n_seeds: int) -> NamedSharding | None:
    """Shard the leading (seed) axis over all devices; None on a single device."""
    devices = jax.devices()
    if len(devices) == 1:
        return None
    if n_seeds % len(devices):
        raise ValueError(
            f"config.n_seeds = {n_seeds}: expected a multiple of the {len(devices)} visible "
            f"devices (the seed axis is split evenly over them); change n_seeds or the device count"
        )
    return NamedSharding(Mesh(np.array(devices), ("seeds",)), P("seeds"))


def _put(tree: Any, sharding: NamedSharding | None) -> Any:
    return tree if sharding is None else jax.device_put(tree, sharding)


class _Checkpointer:
    """Orbax CheckpointManager of the training carry, keyed by updates done."""

    def __init__(self, directory: Path):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.manager = ocp.CheckpointManager(
            directory.resolve(),
            options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True),
        )

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def steps(self) -> set[int]:
        return set(self.manager.all_steps())

    def save(self, step: int, carry: Any) -> None:
        self.manager.save(step, args=self._ocp.args.StandardSave(carry))
        self.manager.wait_until_finished()

    def restore(self, step: int, abstract: Any) -> Any:
        return self.manager.restore(step, args=self._ocp.args.StandardRestore(abstract))

    def close(self) -> None:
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


def default_run_dir(config: TrainConfig) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.env_id}-{config.method}-{stamp}"


def _summary(
    config: TrainConfig, metrics: dict[str, np.ndarray], wall: float, train_s: float, timed: int,
    wall_total: float | None,
):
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
        # Throughput over the chunks that ran without compiling (None if every chunk compiled).
        "steps_per_s": timed * config.rollout_steps * config.n_seeds / train_s if timed else None,
        "devices": [str(d) for d in jax.devices()],
        "seeds": per_seed,
    }


def run(
    config: TrainConfig | None = None,
    resume: str | os.PathLike | None = None,
    write: bool = True,
    hparams: Hyperparams | None = None,
) -> RunResult:
    """Train `config` (or resume the run in `resume`); see the module docstring.

    Args:
        config: the configuration (ignored when resuming: the run's config.json is used).
        resume: a run directory to continue.
        write: write the run directory (False: keep everything in memory, no checkpoints).
        hparams: traced hyperparameters with a leading seed axis (a sweep); default: the
            config's, broadcast over seeds.
    """
    t_start = time.time()
    if resume is not None:
        run_dir = Path(resume)
        config = TrainConfig.from_json((run_dir / CONFIG_NAME).read_text())
    else:
        if config is None:
            raise ValueError("run() needs a config or a run directory to resume")
        validate(config)
        run_dir = Path(config.run_dir) if config.run_dir else default_run_dir(config)
    is_main = jax.process_index() == 0
    write = write and is_main
    trainer, keys, hp = trainer_inputs(config, hparams)
    sharding = seed_sharding(config.n_seeds)
    keys, hp = _put(keys, sharding), _put(hp, sharding)

    # Pin every carry leaf (leading seed axis) and metric (n, seeds) to the seed sharding, so
    # each chunk's output feeds the next call of the same compiled program.
    out_carry = sharding
    out_metrics = None if sharding is None else NamedSharding(sharding.mesh, P(None, "seeds"))
    init_fn = jax.jit(jax.vmap(trainer.init), out_shardings=out_carry)
    # Every chunk is the same program; updates past the end are no-ops, dropped below.
    chunk_len = min(config.chunk_updates, config.n_updates)
    chunk_fn = jax.jit(
        lambda c, h, start: trainer.run(c, h, chunk_len, start, seeds=True),
        donate_argnums=0,
        out_shardings=(out_carry, out_metrics),
    )

    ckpt = None
    done_updates = 0
    if write:
        run_dir.mkdir(parents=True, exist_ok=True)
        if resume is None:
            if (run_dir / CSV_NAME).exists():
                raise ValueError(f"run directory {run_dir} already holds a run; use --resume")
            _write_atomic(run_dir / CONFIG_NAME, config.to_json())
        if config.checkpoint:
            ckpt = _Checkpointer(run_dir / "checkpoints")
    if resume is not None:
        if ckpt is None or ckpt.latest() is None:
            raise ValueError(f"{run_dir}: no checkpoint to resume from")
        done_updates = int(ckpt.latest())
        carry = ckpt.restore(done_updates, _abstract(init_fn, keys, hp, sharding))
        _truncate_csv(run_dir / CSV_NAME, done_updates)
    else:
        carry = init_fn(keys, hp)
    before = _spent_before(run_dir, done_updates) if write else 0.0
    spent = lambda: None if before is None else before + time.time() - t_start  # noqa: E731

    total = config.n_updates
    all_metrics: list[dict[str, np.ndarray]] = []
    if resume is not None and (run_dir / CSV_NAME).exists() and done_updates:
        all_metrics.append(
            {k: v[:, :done_updates] for k, v in read_metrics_csv(run_dir / CSV_NAME).items()}
        )
    bar = _progress(config, total, done_updates) if (config.progress and is_main) else None
    train_s, timed_updates, compiled = 0.0, 0, False
    try:
        while done_updates < total:
            n = min(config.chunk_updates, total - done_updates)
            t0 = time.time()
            carry, m = chunk_fn(carry, hp, jnp.int32(done_updates))
            m = {k: np.asarray(v).T[:, :n] for k, v in _gather(m).items()}  # (seeds, n)
            if compiled:  # the first call includes compilation
                train_s += time.time() - t0
                timed_updates += n
            compiled = True
            all_metrics.append(m)
            if write:
                _append_csv(run_dir / CSV_NAME, m, done_updates)
            done_updates += n
            if ckpt is not None:
                ckpt.save(done_updates, carry)
                _record_spent(run_dir, done_updates, spent(), ckpt.steps())
            if bar is not None:
                _advance(bar, config, n, m, train_s, timed_updates)
    finally:
        if bar is not None:
            bar.close()
        if ckpt is not None:
            ckpt.close()
    metrics = {k: np.concatenate([m[k] for m in all_metrics], axis=1) for k in all_metrics[0]}
    wall = time.time() - t_start
    # A finished run that is only reloaded keeps its total: the reload trained nothing.
    wall_total = None if before is None else before + (wall if compiled else 0.0)
    summary = _summary(config, metrics, wall, train_s, timed_updates, wall_total)
    if write:
        _write_atomic(run_dir / SUMMARY_NAME, json.dumps(summary, indent=2))
        from synjax.plotting import plot_training_curves

        plot_training_curves(metrics, run_dir / "curves.png", title=f"{config.env_id}: {config.method}")
    return RunResult(run_dir if write else None, config, metrics, carry, summary)


def trainer_inputs(config: TrainConfig, hparams: Hyperparams | None = None):
    """The trainer of `config`, its per-seed keys (n_seeds, 2) and its traced hyperparameters
    with a leading seed axis (default: the config's, broadcast over seeds)."""
    trainer = make_train(config, *config.make_env())
    hp = (config.hyperparams() if hparams is None else hparams).broadcast(config.n_seeds)
    return trainer, seed_keys(config), hp


def _abstract(init_fn, keys: jax.Array, hp: Hyperparams, sharding: NamedSharding | None) -> Any:
    """The carry's shapes, dtypes and placement for an orbax restore. The placement is always
    given (one device when `sharding` is None), so a checkpoint written with another device
    count restores here too."""
    abstract = jax.eval_shape(init_fn, keys, hp)
    sharding = sharding or SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), abstract)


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
        trainer, keys, hp = trainer_inputs(config)
        init_fn = jax.vmap(trainer.init)
        return config, ckpt.restore(updates, _abstract(init_fn, keys, hp, None)), int(updates)
    finally:
        ckpt.close()


def _gather(tree: Any) -> Any:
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


def _progress(config: TrainConfig, total: int, done: int):
    from tqdm.auto import tqdm

    return tqdm(
        total=total * config.rollout_steps,
        initial=done * config.rollout_steps,
        unit="step",
        unit_scale=True,
        desc=f"{config.env_id} {config.method} x{config.n_seeds}",
        dynamic_ncols=True,
    )


def _advance(bar, config: TrainConfig, n: int, m: dict[str, np.ndarray], train_s: float, timed: int):
    ret = m["mean_return"][:, -1]
    post = {"return": f"{np.nanmean(ret):.2f}" if not np.all(np.isnan(ret)) else "-"}
    ev = m.get("eval_return")
    if ev is not None and not np.all(np.isnan(ev)):
        post["eval"] = f"{np.nanmean(ev[:, ~np.all(np.isnan(ev), axis=0)][:, -1]):.2f}"
    if timed:
        post["steps/s"] = f"{timed * config.rollout_steps * config.n_seeds / train_s:,.0f}"
    bar.set_postfix(post)
    bar.update(n * config.rollout_steps)


def configure_cpu_devices(n_seeds: int, requested: int = 0) -> int:
    """Split the CPU into several XLA devices (one per core) before JAX starts its backend.

    Measured on 2 cores: seeds sharded over one device per core run about 2.3x faster than on
    one device. Does nothing when XLA_FLAGS already sets a device count. Once the backend has
    started the count is fixed: a `requested` count it cannot give is an error, and an
    automatic split it can no longer make is a warning. Returns the device count chosen (1 when
    nothing was done).
    """
    import warnings

    from jax._src import xla_bridge

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 1
    if requested:
        n = requested
    else:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        n = max(d for d in range(1, max(cores or 1, 1) + 1) if n_seeds % d == 0)
    if xla_bridge.backends_are_initialized():
        have = jax.local_device_count()
        if requested and have != requested:
            raise RuntimeError(
                f"devices = {requested} requested, but the JAX backend has already started with "
                f"{have} device(s); choose the device count before anything runs JAX"
            )  # fmt: skip
        if n > have and jax.default_backend() == "cpu":
            warnings.warn(
                f"{n_seeds} seeds could use {n} CPU devices, but the JAX backend has already "
                f"started with {have}: something ran JAX before configure_cpu_devices",
                stacklevel=2,
            )  # fmt: skip
        return 1
    if n > 1:
        jax.config.update("jax_num_cpu_devices", n)
    return n
