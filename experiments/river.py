"""The paper's river experiment: every method x 5 seeds x 140k steps on River-v0, one process.

    python experiments/river.py                       # VAE-latent observations (the paper's)
    python experiments/river.py --obs state           # the privileged state vector (upper bound)
    python experiments/river.py --obs rgb             # end-to-end from pixels (CNN torso)
    python experiments/river.py --quick               # 2 seeds x 28k steps (labelled QUICK)

Evaluation every 5,000 steps, T_reward 4, no dedup, 50 scripted-pilot demonstrations of 50
steps (or `--demos`), as in the paper; the best weights of every method are also evaluated on
`River-heldout-v0` (generalisation, which the paper did not measure). Latent observations need a
trained encoder (`python -m synjax.vision.train_vae --env River-v0 --out synjax/vision/encoders/river-v0-64`).
Writes to `results/river_<obs>[_quick]` as `experiments/cliff_circular.py` does.

Every run checkpoints, so a stopped experiment continues with `--resume` (`--methods ...
--train-only` fills one `--out` piecewise). The full `latent` experiment runs in about 40
minutes on 2 CPU cores, about half of it evaluations (`benchmarks/evaluation_pool.py` on its
checkpoint); `rgb` trains a CNN from pixels and takes several times longer, so it also runs in
pieces of seeds (`--seeds 1 --seed-offset K`, then `--merge` the pieces' folders:
docs/configuration.md, "A sweep in pieces"). Run times, results and figures: docs/river.md.
"""

import sys

from synjax.experiment.river import main

if __name__ == "__main__":
    sys.exit(main())
