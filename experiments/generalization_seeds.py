"""Every seed of a generalization run, not only the one whose training evaluation peaked.

    python experiments/generalization_seeds.py results/generalization --n-rivers 10 1000

Plays each method's best and final agent weights of every seed (from the programs'
checkpoints) on the envs asked (default: the test rivers and River-heldout-v0) as the
experiment plays them, and prints per cell the mean over seeds ± standard error of the mean
return and lap rate, and the seeds' means. The peak seed's cell must equal the experiment's;
a mismatch stops it. Writes `seeds.json` beside `results.json`; docs/generalization.md.
"""

import argparse
import json
import sys
import time
from pathlib import Path

from synjax.evaluate import evaluate_saved
from synjax.experiment.generalization import LANES, WEIGHTS
from synjax.runner.policies import read_policy
from synjax.runner.report import mean_se
from synjax.runner.run_dir import _write_atomic


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="a generalization run's --out, with its checkpoints")
    p.add_argument("--n-rivers", type=int, nargs="+", required=True, metavar="N")
    p.add_argument("--envs", nargs="+", default=["test", "heldout"], metavar="KEY")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    results = json.loads((args.out / "results.json").read_text())
    table: dict = {}
    for n in map(str, args.n_rivers):
        envs = {e["key"]: e for e in results["envs"][n] if e["key"] in args.envs}
        if set(envs) != set(args.envs):
            raise SystemExit(f"error: --envs {' '.join(args.envs)}: N = {n} has {sorted(envs)}")
        for lane in LANES:
            for weights in WEIGHTS:
                for key, env in envs.items():
                    cell = results["evaluations"][n][lane][weights][key]
                    rows = []
                    for seed in range(results["seeds"]):
                        saved = read_policy(
                            args.out / f"n{n}", weights=weights, seed=seed, config=lane
                        )
                        t = time.time()
                        report = evaluate_saved(
                            saved,
                            env["env_id"],
                            list(env["env_kwargs"]),
                            n_episodes=results["episodes"],
                            seed=results.get("seed", 0),
                        )
                        row = report["rows"][-1]
                        rows.append({k: row[k] for k in ("mean", "lap_rate")})
                        if seed == cell["seed"] and row["mean"] != cell["mean"]:
                            raise SystemExit(
                                f"error: N = {n} {lane} {weights} {key} seed {seed}: mean "
                                f"{row['mean']} here, {cell['mean']} in results.json"
                            )
                        print(
                            f"N = {n} {lane} {weights} {key} seed {seed}: mean "
                            f"{row['mean']:.2f}, laps {100 * row['lap_rate']:.0f}% "
                            f"({time.time() - t:.0f} s)",
                            flush=True,
                        )
                    mean, mean_sd = mean_se([r["mean"] for r in rows])
                    laps, laps_sd = mean_se([r["lap_rate"] for r in rows])
                    several = len(rows) > 1  # one seed has no standard error: None
                    table.setdefault(n, {}).setdefault(lane, {}).setdefault(weights, {})[key] = {
                        "mean": mean,
                        "mean_se": mean_sd if several else None,
                        "lap_rate": laps,
                        "lap_rate_se": laps_sd if several else None,
                        "seeds": rows,
                        "peak_seed": cell["seed"],
                    }
    _write_atomic(args.out / "seeds.json", json.dumps(table, indent=1))
    for n, by_lane in table.items():
        print(f"\nN = {n}: mean ± s.e. over seeds (lap rate); the seeds' means")
        for lane, by_weights in by_lane.items():
            for weights, by_env in by_weights.items():
                cells = [
                    f"{key} {c['mean']:.2f} ± {c['mean_se'] or 0:.2f} ({100 * c['lap_rate']:.0f}%) "
                    f"[{', '.join(f'{r["mean"]:.2f}' for r in c['seeds'])}]"
                    for key, c in by_env.items()
                ]
                print(f"  {LANES[lane][0]}, {weights}: " + "; ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
