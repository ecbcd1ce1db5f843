"""The paper's experiments: a `Spec` (env, base configuration, the paper's figures), trained
as the lanes of one program per group of configurations, each method's best weights evaluated
on fresh episodes, tables (`results.md`, `results.json`) and figures; pieces of a sweep merged.

The experiments themselves are modules here (`cliff_circular`, `river`, `next_steps`), each
with the `main` its script under `experiments/` runs.
"""

from synjax.experiment.figures import (
    figures,
    trajectory_figure,
    trajectory_paths,
    violin_figure,
)
from synjax.experiment.protocol import (
    SWEEP_FILES,
    EvalEnvs,
    NotOwnResults,
    base_config,
    best_weights_evaluations,
    clear_earlier_sweep,
    merge_pieces,
    run_experiment,
    start_backend,
    static_expert_of,
    train_program,
)
from synjax.experiment.report import fmt, markdown, summarise, w3_switched
from synjax.experiment.spec import (
    LABELS,
    N_FINAL_EVAL,
    Spec,
    add_compile_cache_arguments,
    finish_args,
    parser,
)

__all__ = [
    "LABELS",
    "N_FINAL_EVAL",
    "SWEEP_FILES",
    "EvalEnvs",
    "NotOwnResults",
    "Spec",
    "add_compile_cache_arguments",
    "base_config",
    "best_weights_evaluations",
    "clear_earlier_sweep",
    "figures",
    "finish_args",
    "fmt",
    "markdown",
    "merge_pieces",
    "parser",
    "run_experiment",
    "start_backend",
    "static_expert_of",
    "summarise",
    "train_program",
    "trajectory_figure",
    "trajectory_paths",
    "violin_figure",
    "w3_switched",
]
