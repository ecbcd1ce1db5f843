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
`results.json` (the protocol: `synjax.experiment`).
"""

import sys

from synjax.experiment.cliff_circular import main

if __name__ == "__main__":
    sys.exit(main())
