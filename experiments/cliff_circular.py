"""The paper's CliffCircular experiment: every method x 5 seeds x 100k steps, in one process.

    python experiments/cliff_circular.py                          # scripted demonstrations
    python experiments/cliff_circular.py --demos human             # the paper's human demonstrations
    python experiments/cliff_circular.py --quick                  # 2 seeds x 20k steps, a smoke run

Methods (every method x seeds as the lanes of one compiled program): ppo, static_bc, ppo_static_bc,
ppo_dynamic_bc with the paper's action loss (cross-entropy to the expert's full distribution),
and the two PPO+BC methods again with the reference code's hard target (the expert's argmax),
`dynamic_bc` being the evolving expert inside each ppo_dynamic_bc run. Writes to `--out`
(default `results/cliff_circular[_human]`): one run directory per method, `curves.png`,
`violins.png` (50 evaluation episodes per method with its best weights), `results.md` and
`results.json` (see `synergy_experiment.py`).
"""

from __future__ import annotations

import sys

from synergy_experiment import Spec, finish_args, parser, run_experiment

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


def main(argv=None) -> int:
    args = finish_args(SPEC, parser(SPEC, 100_000).parse_args(sys.argv[1:] if argv is None else argv))
    return run_experiment(SPEC, args)


if __name__ == "__main__":
    sys.exit(main())
