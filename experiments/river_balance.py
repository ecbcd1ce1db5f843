"""Does balancing the expert's retraining over rivers matter? PPO+DynamicBC on a bank of N
training rivers (River-procgen-v0, the generalization experiment's configuration), with
`bc_river_balance` off and on as the lanes of one program:

    python experiments/river_balance.py --obs state --n-rivers 10 --seeds 2 --steps 80000

Prints and writes (`--out`, default `results/river_balance`: the sweep and `summary.json`)
each lane's evaluation returns (the trainer's greedy evaluations on the training rivers), its
final training return, the expert's, and how the rows its last retraining took from the
dataset (the latest `bc_retrain_latest`) spread over the rivers. docs/generalization.md
("Before the full run") has a measurement.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

from synjax.agents.config import TrainConfig
from synjax.data.buffer import latest_rows
from synjax.experiment.generalization import LANES, spec_for
from synjax.experiment.protocol import start_backend, train_program
from synjax.experiment.river import OBS_MODES
from synjax.runner.run_dir import _write_atomic

BALANCE = {"unbalanced": False, "balanced": True}


def configs(obs: str, encoder: str, n_rivers: int, seeds: int, steps: int, seed: int) -> dict:
    """The generalization experiment's PPO+DynamicBC lane, unbalanced and balanced."""
    spec = spec_for(obs, encoder, n_rivers)
    base = TrainConfig(
        env_id=spec.env_id,
        env_kwargs=spec.env_kwargs,
        total_steps=steps,
        n_seeds=seeds,
        seed=seed,
        progress=True,
        on_weak_expert="warn",  # a seed's initial expert may fit no better than the majority
        **spec.base,
        **LANES["ppo_dynamic_bc"][1],
    )
    return {name: dataclasses.replace(base, bc_river_balance=on) for name, on in BALANCE.items()}


def lane_report(run, n_rivers: int) -> dict:
    """One configuration's returns per seed and its last retraining rows per river."""
    m, c = run.metrics, run.config
    evals = ~np.isnan(m["eval_return"][0])
    ds = run.carry.synergy.dataset
    rows_per_river = []
    for s in range(c.n_seeds):
        rows, valid = latest_rows(jax.tree.map(lambda x, s=s: x[s], ds), c.bc_retrain_latest)
        rivers = np.asarray(ds.river[s])[np.asarray(rows)[np.asarray(valid)]]
        rows_per_river.append(np.bincount(rivers, minlength=n_rivers).tolist())
    return {
        "eval_return_final": m["eval_return"][:, evals][:, -1].tolist(),
        "eval_return_best": np.nanmax(m["eval_return"], axis=1).tolist(),
        "eval_return_mean_last3": m["eval_return"][:, evals][:, -3:].mean(axis=1).tolist(),
        "expert_eval_return_final": m["expert_eval_return"][:, evals][:, -1].tolist(),
        "mean_return_final": m["mean_return"][:, -1].tolist(),
        "dataset_size_final": m["dataset_size"][:, evals][:, -1].tolist(),
        "latest_rows_per_river": rows_per_river,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--obs", choices=OBS_MODES, default="state")
    p.add_argument("--encoder", default="", help="VAE encoder (latent obs)")
    p.add_argument("--n-rivers", type=int, default=10)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--steps", type=int, default=80_000, help="env steps per lane")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/river_balance"))
    p.add_argument("--resume", action="store_true", help="continue (or reload) the sweep")
    p.add_argument("--compile-cache", default=None)
    p.add_argument("--no-compile-cache", action="store_true")
    args = p.parse_args(argv)
    lanes = configs(args.obs, args.encoder, args.n_rivers, args.seeds, args.steps, args.seed)
    start_backend(2 * args.seeds, args)
    sweep, runs = train_program(lanes, args.out, resume=args.resume)
    summary = {
        "command": "python experiments/river_balance.py " + " ".join(argv or sys.argv[1:]),
        "wall_time_s": sweep.summary.get("wall_time_total_s"),
        "compile_s": sweep.summary.get("compile_s"),
        "lanes": {name: lane_report(run, args.n_rivers) for name, run in runs.items()},
    }
    _write_atomic(args.out / "summary.json", json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
