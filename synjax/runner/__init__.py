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

The modules, each with one purpose (each imports only those above it in this list):

* `results`: what a run and a sweep return (`RunResult`, `SweepResult`);
* `devices`: process setup before anything compiles (compilation cache, CPU device split);
* `lanes`: the lane axis: layout, keys and hyperparameters, sharding, padding, gathering;
* `run_dir`: the run directory's files (what they hold is in its docstring), and which fields
  a resumed run may change;
* `checkpoints`: the carry's orbax checkpoints, restored across device counts;
* `safety`: the memory check before compiling, and seeds gone non-finite;
* `progress`: the progress bar;
* `report`: the lines a person reads at the end of a run;
* `loop`: `run`, `run_sweep` and the chunked loop behind them.

This package re-exports every public name of those modules.
"""

from synjax.runner.checkpoints import load_checkpoint, load_sweep_checkpoint
from synjax.runner.devices import (
    configure_cpu_devices,
    default_compilation_cache,
    use_compilation_cache,
)
from synjax.runner.lanes import (
    balanced_order,
    expert_sources,
    init_lanes,
    lane_sharding,
    padded_lanes,
    program_inputs,
    seed_keys,
    trainer_inputs,
)
from synjax.runner.loop import SWEEP_FIELDS, RunInterrupted, run, run_sweep
from synjax.runner.report import METHOD_NAMES, mean_se, run_report
from synjax.runner.results import RunResult, SweepResult
from synjax.runner.run_dir import (
    CONFIG_NAME,
    CSV_NAME,
    RESUME_CHANGEABLE,
    SUMMARY_NAME,
    SWEEP_NAME,
    TIMING_NAME,
    default_run_dir,
    read_metrics_csv,
    resumed_config,
)
from synjax.runner.safety import NonFiniteRun

__all__ = [
    "CONFIG_NAME",
    "CSV_NAME",
    "METHOD_NAMES",
    "RESUME_CHANGEABLE",
    "SUMMARY_NAME",
    "SWEEP_FIELDS",
    "SWEEP_NAME",
    "TIMING_NAME",
    "NonFiniteRun",
    "RunInterrupted",
    "RunResult",
    "SweepResult",
    "balanced_order",
    "configure_cpu_devices",
    "default_compilation_cache",
    "default_run_dir",
    "expert_sources",
    "init_lanes",
    "lane_sharding",
    "load_checkpoint",
    "load_sweep_checkpoint",
    "mean_se",
    "padded_lanes",
    "program_inputs",
    "read_metrics_csv",
    "resumed_config",
    "run",
    "run_report",
    "run_sweep",
    "seed_keys",
    "trainer_inputs",
    "use_compilation_cache",
]
