"""The paper's experiments: each module (`cliff_circular`, `river`, `next_steps`,
`generalization`) holds a `Spec` and the `main` its script under `experiments/` runs;
docs/architecture.md ("Adding an experiment") has the protocol.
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
    prepare_sweep,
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
    "prepare_sweep",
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
