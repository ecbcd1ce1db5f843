"""Is the river BC gap (77% action accuracy against the paper's 93.27%) the data or the model?

    python experiments/river_bc_budget.py                    # state observations
    python experiments/river_bc_budget.py --widths 32 256 --epochs 50 400 --n-eval 100

The BC expert of the river experiment is `PolicyNet((32, 32))` trained for the paper's 50 epochs
on the scripted pilot's 50 x 50 demonstrations. For each hidden width and epoch budget this
fits the same expert (the trainer's optimiser settings) twice:

- on 40 of the 50 trajectories, reporting its strict accuracy (all four keys right) on those 40
  (fit) and on the other 10 (generalisation to unseen trajectories);
- on all 50, as the trainer does, reporting its accuracy and `--n-eval` evaluation episodes with
  greedy and with sampled actions.

Writes `results.json` and `results.md` to `--out` (default `results/river_bc_budget`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

N_TRAJ, TRAJ_LEN, N_FIT = 50, 50, 40  # the paper's dataset shape; trajectories fitted in the split


def budget_rows(
    env_id: str,
    obs_mode: str,
    widths,
    epochs,
    n_eval: int,
    eval_steps: int | None,
    seed: int,
    mistakes: bool,
) -> list[dict]:
    """One row per (width, epochs): split and full-data accuracies, evaluation of the latter."""
    import jax

    import synjax
    from synjax.agents.bc import action_match, demo_obs, evaluate_expert, fit_expert
    from synjax.data.river_demonstrator import generate_river_demonstrations
    from synjax.envs.river.env import LAP_REWARD
    from synjax.envs.river.pilot import PilotConfig

    env, params = synjax.make(env_id, obs_mode=obs_mode)
    cfg = PilotConfig() if mistakes else PilotConfig(p_wrong_key=0.0, p_two_keys=0.0)
    key = jax.random.PRNGKey(seed)
    demos = generate_river_demonstrations(key, env, params, N_TRAJ, TRAJ_LEN, cfg)
    obs, act, episode = (
        demo_obs(demos, env, params),
        np.asarray(demos.act),
        np.asarray(demos.episode),
    )
    fit_rows = np.nonzero(episode < N_FIT)[0]
    held = episode >= N_FIT
    steps = eval_steps or int(params.max_steps_in_episode)
    rows = []
    for width in widths:
        for n_epochs in epochs:
            t = time.time()
            hidden = (width, width)
            net, p, _ = fit_expert(
                demos, env, params, key, hidden=hidden, epochs=n_epochs, train_rows=fit_rows
            )
            ok = action_match(net, p, obs, act).all(axis=1)
            net, p, m = fit_expert(demos, env, params, key, hidden=hidden, epochs=n_epochs)
            ev = evaluate_expert(
                net,
                p,
                env,
                params,
                jax.random.split(key, 3)[2],
                n_eval=n_eval,
                eval_steps=steps,
                full_return=LAP_REWARD,
            )
            rows.append(
                {
                    "hidden": list(hidden),
                    "epochs": n_epochs,
                    "fit_accuracy": float(ok[~held].mean()),
                    "heldout_accuracy": float(ok[held].mean()),
                    "accuracy": m["bc_accuracy"],
                    **ev,
                    "n_eval": n_eval,
                    "eval_steps": steps,
                    "seconds": round(time.time() - t, 1),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    return rows


def markdown(rows: list[dict], args, command: str, wall: float) -> str:
    def ev(r, mode):
        se = r[f"eval_{mode}_std"] / np.sqrt(r["n_eval"])
        return (
            f"{r[f'eval_{mode}_mean']:.2f} ± {se:.2f} ({r[f'eval_{mode}_laps']} laps), "
            f"{r[f'eval_{mode}_length']:.0f} steps"
        )

    lines = [
        f"# BC budget on the river ({args.env_id}, {args.obs_mode} observations, pilot mistakes "
        f"{'on' if not args.no_mistakes else 'off'})",
        "",
        f"`{command}`",
        "",
        f"total wall time: {wall:.0f} s",
        "",
        f"Accuracy: strict (all four keys). Split: fitted on {N_FIT} of {N_TRAJ} trajectories, "
        f"measured on those and on the other {N_TRAJ - N_FIT}. Full: fitted on all {N_TRAJ}; "
        f"{rows[0]['n_eval']} evaluation episodes of up to {rows[0]['eval_steps']} steps "
        "(mean ± standard error over episodes; laps = return 10). The river experiment's expert "
        "is the (32, 32), 50-epoch row. The paper: 93.27% and 0.60.",
        "",
        "| hidden | epochs | split: fit | split: held-out trajectories | full: accuracy | full: greedy | full: sampled |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {tuple(r['hidden'])} | {r['epochs']} | {r['fit_accuracy']:.1%} | "
            f"{r['heldout_accuracy']:.1%} | {r['accuracy']:.1%} | {ev(r, 'greedy')} | {ev(r, 'sampled')} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env-id", default="River-v0")
    ap.add_argument(
        "--obs-mode",
        default="state",
        choices=("state",),
        help="state only: the question is about the data and the MLP",
    )
    ap.add_argument("--widths", type=int, nargs="+", default=[32, 256])
    ap.add_argument("--epochs", type=int, nargs="+", default=[50, 400])
    ap.add_argument("--n-eval", type=int, default=100)
    ap.add_argument("--eval-steps", type=int, default=None, help="default: the env's episode cap")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-mistakes", action="store_true", help="the pilot without wrong keys")
    ap.add_argument("--out", default="results/river_bc_budget")
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    command = " ".join(["python experiments/river_bc_budget.py", *argv])
    for name in ("widths", "epochs"):
        bad = [v for v in getattr(args, name) if v < 1]
        if bad:
            ap.error(f"--{name} must be positive integers, got {bad}")
    if args.n_eval < 1:
        ap.error(f"--n-eval must be >= 1, got {args.n_eval}")
    t_start = time.time()
    rows = budget_rows(
        args.env_id,
        args.obs_mode,
        args.widths,
        args.epochs,
        args.n_eval,
        args.eval_steps,
        args.seed,
        not args.no_mistakes,
    )
    wall = time.time() - t_start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(
        json.dumps({"rows": rows, "total_wall_time_s": wall}, indent=1) + "\n"
    )
    (out / "results.md").write_text(markdown(rows, args, command, wall))
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
