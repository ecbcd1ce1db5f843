"""Running a training job: lanes vmapped and sharded over devices, chunks, checkpoints, resuming.

`run(config)` trains one configuration's seeds, `run_sweep({name: config})` several as lanes of
one program. What a run writes and how it resumes: docs/configuration.md; the modules and their
order: docs/architecture.md. This package re-exports their public names.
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
from synjax.runner.loggers import LOG_PACKAGES, TENSORBOARD_DIR, WANDB_STATE
from synjax.runner.loop import (
    SWEEP_FIELDS,
    RunInterrupted,
    run,
    run_sweep,
    sigterm_as_interrupt,
)
from synjax.runner.policies import (
    POLICIES,
    WEIGHTS,
    SavedPolicy,
    load_policy,
    read_policy,
    save_policy,
)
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
    "LOG_PACKAGES",
    "METHOD_NAMES",
    "POLICIES",
    "RESUME_CHANGEABLE",
    "SUMMARY_NAME",
    "SWEEP_FIELDS",
    "SWEEP_NAME",
    "TENSORBOARD_DIR",
    "TIMING_NAME",
    "WANDB_STATE",
    "WEIGHTS",
    "NonFiniteRun",
    "RunInterrupted",
    "RunResult",
    "SavedPolicy",
    "SweepResult",
    "balanced_order",
    "configure_cpu_devices",
    "default_compilation_cache",
    "default_run_dir",
    "expert_sources",
    "init_lanes",
    "lane_sharding",
    "load_checkpoint",
    "load_policy",
    "load_sweep_checkpoint",
    "mean_se",
    "padded_lanes",
    "program_inputs",
    "read_metrics_csv",
    "read_policy",
    "save_policy",
    "sigterm_as_interrupt",
    "resumed_config",
    "run",
    "run_report",
    "run_sweep",
    "seed_keys",
    "trainer_inputs",
    "use_compilation_cache",
]
