"""Past the paper: its three proposed next steps as variants of PPO+DynamicBC, measured beside
PPO+DynamicBC and PPO+StaticBC from the same run.

    python experiments/next_steps.py                                   # CliffCircular, human demos
    python experiments/next_steps.py --demos scripted
    python experiments/next_steps.py --expert-init ../shared/data/paper_bc_expert_cliff.npz
    python experiments/next_steps.py --env river --obs state           # River, 140k steps
    python experiments/next_steps.py --env river --obs latent --quick  # needs a trained encoder

Variants (`VARIANTS`; each a configuration of the one trainer, see `TrainConfig`):

1. transitions selected by advantage: the expert's dataset grows with each training rollout's
   transitions of highest GAE advantage (`dataset_selection` advantage: instead of whole
   evaluation trajectories above T_reward; both: as well as them);
2. when to use the action loss: w3 both ways with hysteresis (`w3_switch=follow`), and a
   per-state Q-filter estimated from the rollout (`action_filter=advantage`);
3. observation history: the last k observations and k - 1 actions (`obs_history`,
   `action_history`; k = 2 and 4; not with `--expert-init`, whose weights see one observation).

The variants that share shapes train as lanes of one program; each history length is one more
program. Every method's best weights are evaluated on fresh episodes (sampled and greedy; on
the river also on River-heldout-v0). Writes `results.md`, `results.json`, `curves.png` and
`violins.png` to `--out` (default `results/next_steps_<env>[...]`).
"""

import sys

from synjax.experiment.next_steps import main

if __name__ == "__main__":
    sys.exit(main())
