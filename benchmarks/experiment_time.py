"""The paper's CliffCircular experiment, timed: every method as lanes of one program against one
program per method, side by side in one invocation.

    python benchmarks/experiment_time.py                       # the human demonstrations
    python benchmarks/experiment_time.py --demos scripted --seeds 5 --steps 100000

Runs, each in a fresh process (the CPU device split is chosen at start-up):

1. `experiments/cliff_circular.py` as a user runs it the first time: the sweep (one compile,
   the lanes over every core), the best-weights evaluations, the figures, with an empty
   compilation cache; its wall time and what it printed (compile, env steps/s).
2. The same methods trained one program per method, one after the other
   (`--one-program-per-method`, training only, no compilation cache), as the experiment ran
   before the sweep.
3. Run 1 again, as a user reruns it: its programs now load from the compilation cache.

and prints a Markdown table with wall time, compile time, env steps/s and the ratios, plus the
machine's load average before and after (the machines are shared: compare ratios from one run).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINE = re.compile(
    r"training: ([\d.]+) s.*compile ([\d.]+) s, ([\d,]+) env steps/s over (\d+) lanes"
)


def training_line(output: str) -> dict | None:
    """The training line an experiment prints (`training: ... s, compile ... s, N env steps/s
    over L lanes`) as numbers, None where `output` has none."""
    m = LINE.search(output)
    if m is None:
        return None
    return {
        "train_s": float(m[1]),
        "compile_s": float(m[2]),
        "steps_per_s": float(m[3].replace(",", "")),
        "lanes": int(m[4]),
    }


def timed(
    args: list[str], script: str = "cliff_circular.py", tree: Path = ROOT
) -> tuple[float, dict]:
    """Wall seconds of `python experiments/SCRIPT ARGS` run from `tree` (its code first on the
    path, no compilation cache from the environment) and its training line."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR", "PYTHONPATH")
    }
    env["PYTHONPATH"] = str(tree)
    t0 = time.time()
    out = subprocess.run(
        [sys.executable, str(tree / "experiments" / script), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
    )
    wall = time.time() - t0
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: {script} {' '.join(args)} failed:\n{out.stderr[-3000:]}")
    line = training_line(out.stdout)
    if line is None:
        raise RuntimeError(f"{tree}: no training line in the output:\n{out.stdout[-2000:]}")
    return wall, line


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", default="human", help="scripted, human or an .npz path")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=100_000)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    common = ["--seeds", str(args.seeds), "--steps", str(args.steps), "--demos", args.demos]
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        cache = ["--compile-cache", f"{tmp}/xla"]
        lanes_wall, lanes = timed([*common, "--out", f"{tmp}/lanes", *cache])
        apart_wall, apart = timed(
            [*common, "--out", f"{tmp}/apart", "--one-program-per-method", "--no-compile-cache"]
        )
        warm_wall, warm = timed([*common, "--out", f"{tmp}/warm", *cache])
    load1 = os.getloadavg()
    print(
        f"CliffCircular experiment, {args.seeds} seeds x {args.steps:,} steps, demonstrations: "
        f"{args.demos}; {os.cpu_count()} CPUs, load average {load0[0]:.2f} before, "
        f"{load1[0]:.2f} after\n"
    )
    print("| | wall (s) | training (s) | compile (s) | env steps/s after compile |")
    print("|---|---:|---:|---:|---:|")
    print(
        f"| the experiment: methods as lanes of one program (with the evaluations and figures) "
        f"| {lanes_wall:.1f} | {lanes['train_s']:.1f} | {lanes['compile_s']:.1f} "
        f"| {lanes['steps_per_s']:,.0f} |"
    )
    print(
        f"| training only, one program per method | {apart_wall:.1f} | {apart['train_s']:.1f} "
        f"| {apart['compile_s']:.1f} | {apart['steps_per_s']:,.0f} |"
    )
    print(
        f"| the experiment again, programs from the compilation cache | {warm_wall:.1f} "
        f"| {warm['train_s']:.1f} | {warm['compile_s']:.1f} | {warm['steps_per_s']:,.0f} |"
    )
    print(
        f"\ntraining time, one program per method / lanes: {apart['train_s'] / lanes['train_s']:.2f}x; "
        f"compile: {apart['compile_s'] / lanes['compile_s']:.2f}x"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
