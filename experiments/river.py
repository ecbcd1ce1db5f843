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

from __future__ import annotations

import sys

from synergy_experiment import Spec, finish_args, parser, run_experiment

PAPER = {  # ../shared/spec/synergy.md
    "ppo_dynamic_bc": {"return_105k": 2.0, "eval": "reaches 10 (a lap)"},
    "ppo_static_bc": {"return_105k": "< 1.5", "eval": "reaches 10 (a lap)"},
    "ppo": {"note": "below BC"},
    "static_bc": {"eval": 0.60, "accuracy": "93.27%"},
}


def spec_for(obs: str, encoder: str) -> Spec:
    env_kwargs = {"state": ("obs_mode=state",), "rgb": ("obs_mode=rgb",),
                  "latent": ("obs_mode=latent", f"encoder_path={encoder}")}[obs]  # fmt: skip
    return Spec(
        name=f"river_{obs}",
        title=f"River ({obs} observations)",
        env_id="River-v0",
        env_kwargs=env_kwargs,
        base=dict(
            n_envs=16, eval_interval=5_000, t_reward=4.0, dedup=False, n_demo_episodes=50,
            dataset_capacity=20_000, eval_max_steps=500, torso="cnn" if obs == "rgb" else "mlp",
            eval_episodes_per_slot=10,
        ),  # fmt: skip
        paper=PAPER,
        heldout_env_id="River-heldout-v0",
        checkpoints=(105_000,),
        full_return=10.0,
        argmax_variants=False,
        trajectory_methods=("ppo_static_bc", "ppo_dynamic_bc"),
    )


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    pre = parser(spec_for("state", ""), 140_000)
    pre.add_argument("--obs", choices=("latent", "state", "rgb"), default="latent")
    pre.add_argument("--encoder", default="synjax/vision/encoders/river-v0-64", help="VAE encoder (latent obs)")
    args = pre.parse_args(argv)
    spec = spec_for(args.obs, args.encoder)
    return run_experiment(spec, finish_args(spec, args))


if __name__ == "__main__":
    sys.exit(main())
