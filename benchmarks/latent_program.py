"""The `latent` River training program, this tree against an earlier revision, side by side in
one run: `experiments/river.py --obs latent --train-only` (every method x `--seeds` as lanes of
one program: rollouts with the camera and the VAE encoder, PPO epochs, the in-training
evaluations) in each tree, in turns, each in a fresh process with no compilation cache.

    python benchmarks/latent_program.py                        # against 0f08aa4, 5 seeds x 10,240
    python benchmarks/latent_program.py --steps 5120 --seeds 1 --repeats 1   # a smoke run

The baseline is exported with `git archive` into a temporary folder (removed afterwards) and run
with this environment's Python; the default, 0f08aa4, is the code the generalization issue
measured its 990 env steps/s on (docs/results/river_latent). Prints each run's training line
(training s, compile s, env steps/s over all lanes), the medians' ratio and the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
from pathlib import Path

from experiment_time import timed  # benchmarks/: the script's own folder is on sys.path

ROOT = Path(__file__).resolve().parents[1]


def short_hash(rev: str) -> str | None:
    """`rev`'s short commit hash in this repository, None where it names no commit."""
    proc = subprocess.run(
        ["git", "rev-parse", "--verify", "--short", f"{rev}^{{commit}}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    return proc.stdout.strip() if proc.returncode == 0 else None


def export(rev: str, into: Path) -> None:
    """`rev`'s tracked files, extracted under `into`."""
    archive = subprocess.run(
        ["git", "archive", "--format=tar", rev], cwd=ROOT, check=True, capture_output=True
    ).stdout
    into.mkdir(parents=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)


def run(tree: Path, out: Path, seeds: int, steps: int) -> dict:
    """One training of `tree`'s latent river program; its training line and wall seconds."""
    args = ["--obs", "latent", "--seeds", str(seeds), "--steps", str(steps)]
    wall, line = timed(
        [*args, "--train-only", "--no-compile-cache", "--out", str(out)], "river.py", tree
    )
    return {**line, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="0f08aa4", help="git revision to compare with")
    ap.add_argument(
        "--seeds", type=int, default=5, help="seeds per method (5: the paper's 15 lanes)"
    )
    ap.add_argument("--steps", type=int, default=10_240, help="env steps per lane")
    ap.add_argument("--repeats", type=int, default=2, help="runs per tree, in turns")
    a = ap.parse_args()
    if a.seeds < 1 or a.steps < 5000 or a.repeats < 1:
        ap.error(
            f"--seeds {a.seeds}, --steps {a.steps}, --repeats {a.repeats}: expected at least "
            "1, 5000 (one evaluation interval) and 1"
        )
    base, head = short_hash(a.baseline), short_hash("HEAD")
    if base is None:
        ap.error(f"--baseline {a.baseline!r}: expected a commit of this repository")
    load0 = os.getloadavg()
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="latent_program_") as tmp:
        base_tree = Path(tmp) / "baseline"
        export(a.baseline, base_tree)
        trees = {f"baseline {base}": base_tree, f"this tree (HEAD {head})": ROOT}
        order = list(trees)
        for i in range(a.repeats):
            for name in order if i % 2 == 0 else order[::-1]:
                r = run(
                    trees[name],
                    Path(tmp) / f"out{i}_{order.index(name)}",
                    a.seeds,
                    a.steps,
                )
                rows.setdefault(name, []).append(r)
                print(
                    f"{name}: training {r['train_s']:.1f} s, compile {r['compile_s']:.1f} s, "
                    f"{r['steps_per_s']:,.0f} env steps/s over {r['lanes']} lanes",
                    flush=True,
                )
    load1 = os.getloadavg()
    print(
        f"\n{a.seeds} seeds x {a.steps:,} env steps per lane, {os.cpu_count()} CPUs; load average "
        f"{load0[0]:.2f} before, {load1[0]:.2f} after\n"
    )
    print("| tree | runs | training (s) | compile (s) | env steps/s (median) | ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    base_rate = statistics.median(r["steps_per_s"] for r in rows[order[0]])
    for name in order:
        rate = statistics.median(r["steps_per_s"] for r in rows[name])
        train = statistics.median(r["train_s"] for r in rows[name])
        comp = statistics.median(r["compile_s"] for r in rows[name])
        print(
            f"| {name} | {len(rows[name])} | {train:.1f} | {comp:.1f} | {rate:,.0f} | "
            f"{rate / base_rate:.2f}x |"
        )


if __name__ == "__main__":
    main()
