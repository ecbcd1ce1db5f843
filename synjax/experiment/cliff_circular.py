"""The paper's CliffCircular experiment (`experiments/cliff_circular.py` runs `main`)."""

from __future__ import annotations

import sys

from synjax.experiment.protocol import run_experiment
from synjax.experiment.spec import Spec, finish_args, parser

SPEC = Spec(
    name="cliff_circular",
    title="CliffCircular",
    env_id="CliffCircular-v0",
    base=dict(n_envs=16, eval_interval=10_000, t_reward=18.0, dedup=True, chunk_updates=25),
    paper={  # ../shared/spec/synergy.md, cliff_circular.md
        "ppo_dynamic_bc": {"return_85k": 17.90, "eval": 19.04, "length_after_10k": 28.50},
        "ppo_static_bc": {"return_85k": "< 11.31", "length_after_10k": 32.62},
        "ppo": {"note": "passes the BC expert only after ~85k steps", "length_after_10k": 88.40},
        "static_bc": {"eval": -0.24},
    },
    checkpoints=(85_000,),
    ylim=(-105, 21),
    full_return=20.0,
)
DEFAULT_STEPS = 100_000


def main(argv: list[str] | None = None) -> int:
    """The experiment with the command line `argv` (default: `sys.argv[1:]`): 0, or 2."""
    args = parser(SPEC, DEFAULT_STEPS).parse_args(sys.argv[1:] if argv is None else argv)
    return run_experiment(SPEC, finish_args(SPEC, args))
