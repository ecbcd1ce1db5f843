"""The paper's river experiment (`experiments/river.py` runs `main`): one spec per
observation mode."""

from __future__ import annotations

import sys

from synjax.experiment.protocol import run_experiment
from synjax.experiment.spec import Spec, finish_args, parser

PAPER = {  # ../shared/spec/synergy.md
    "ppo_dynamic_bc": {"return_105k": 2.0, "eval": "reaches 10 (a lap)"},
    "ppo_static_bc": {"return_105k": "< 1.5", "eval": "reaches 10 (a lap)"},
    "ppo": {"note": "below BC"},
    "static_bc": {"eval": 0.60, "accuracy": "93.27%"},
}
OBS_MODES = ("latent", "state", "rgb")
DEFAULT_ENCODER = "synjax/vision/encoders/river-v0-64"
DEFAULT_STEPS = 140_000


def spec_for(obs: str, encoder: str) -> Spec:
    """The river experiment on `obs` observations (`encoder`: the VAE of `latent` ones)."""
    env_kwargs = {
        "state": ("obs_mode=state",),
        "rgb": ("obs_mode=rgb",),
        "latent": ("obs_mode=latent", f"encoder_path={encoder}"),
    }[obs]
    return Spec(
        name=f"river_{obs}",
        title=f"River ({obs} observations)",
        env_id="River-v0",
        env_kwargs=env_kwargs,
        base=dict(
            n_envs=16,
            eval_interval=5_000,
            t_reward=4.0,
            dedup=False,
            n_demo_episodes=50,
            dataset_capacity=20_000,
            eval_max_steps=500,
            torso="cnn" if obs == "rgb" else "mlp",
            eval_episodes_per_slot=10,
        ),
        paper=PAPER,
        heldout_env_id="River-heldout-v0",
        checkpoints=(105_000,),
        full_return=10.0,
        argmax_variants=False,
        trajectory_methods=("ppo_static_bc", "ppo_dynamic_bc"),
    )


def main(argv: list[str] | None = None) -> int:
    """The experiment with the command line `argv` (default: `sys.argv[1:]`): 0, or 2."""
    argv = sys.argv[1:] if argv is None else argv
    pre = parser(spec_for("state", ""), DEFAULT_STEPS)
    pre.add_argument("--obs", choices=OBS_MODES, default="latent")
    pre.add_argument("--encoder", default=DEFAULT_ENCODER, help="VAE encoder (latent obs)")
    args = pre.parse_args(argv)
    spec = spec_for(args.obs, args.encoder)
    return run_experiment(spec, finish_args(spec, args))
