"""Fly rivers it never saw: every method x N training rivers, evaluated on unseen rivers.

    python experiments/generalization.py                    # latent, N in {1, 10, 100, 1000}, 3 seeds
    python experiments/generalization.py --obs state        # the privileged state (upper bound)
    python experiments/generalization.py --quick --obs state  # N in {1, 10}, 1 seed (QUICK)
    python experiments/generalization.py --resume           # continue a stopped run

PPO, PPO+StaticBC, PPO+DynamicBC and PPO+DynamicBC with the dataset chosen by advantage and
returns, as the lanes of one program per N (River-procgen-v0, `n_rivers=N`, randomized looks
for camera observations), the scripted pilot's demonstrations on the training rivers. Each
method's best and final agent weights are played with `synjax.evaluate` on the 100 test rivers
(canonical and randomized looks), River-heldout-v0, River-v0, the Unity training river and
the training rivers. Writes `results.md`, `results.json`, `lap_rate.png` and a folder per N to
`--out` (default `results/generalization[_OBS][_quick]`); docs/generalization.md.
"""

import sys

from synjax.experiment.generalization import main

if __name__ == "__main__":
    sys.exit(main())
