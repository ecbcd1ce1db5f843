"""River-procgen-v0, a bank of generated rivers: build, load, memory, and steps beside River-v0.

Three processes, so that each one's peak memory is its own:

* build: `synjax.make("River-procgen-v0", n_rivers=N)` into an empty cache directory (the
  first time: every river generated, every world rasterized, the cache written);
* run: the same call again (the bank loaded from the cache), then `step_lazy` with rgb
  observations (64 x 64, the default) in `jit(scan(vmap))`, random actions, for River-v0 and
  the bank side by side: each compiled once, then timed `--repeats` times in turns (River-v0,
  bank, River-v0, ...); the params, the bank with them, are arguments of the jitted program.
  Besides wall-clock steps/s, steps per second of the process's CPU time (both threads): on a
  shared machine the other jobs move the wall clock more than the CPU time.

    python benchmarks/river_bank.py                      # 1,000 rivers, a fresh cache
    python benchmarks/river_bank.py --rivers 40 --steps 20 --repeats 2   # a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time


def _peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 2**30


def build(a) -> dict:
    import synjax  # in the child processes only: the parent starts no JAX

    t, c = time.perf_counter(), time.process_time()
    synjax.make("River-procgen-v0", n_rivers=a.rivers, cache_dir=a.cache_dir, progress=True)
    return {
        "build_s": time.perf_counter() - t,
        "build_cpu_s": time.process_time() - c,
        "build_peak_gib": _peak_gib(),
    }


def run(a) -> dict:
    # benchmarks/: the script's own folder is on sys.path
    from river_looks import program, timed_in_turns

    import synjax

    t = time.perf_counter()
    bank_env, bank_params = synjax.make(
        "River-procgen-v0", n_rivers=a.rivers, cache_dir=a.cache_dir
    )
    load_s = time.perf_counter() - t
    cells = int(bank_params.bank.height.shape[0])
    river_env, river_params = synjax.make("River-v0")

    cases = {
        "River-v0": (program(river_env, a.envs, a.steps), river_params),
        "bank": (program(bank_env, a.envs, a.steps), bank_params),
    }
    compile_s, rates, cpu_rates = timed_in_turns(cases, a.envs * a.steps, a.repeats)
    return {
        "load_s": load_s,
        "cells": cells,
        "compile_s": compile_s,
        "rates": rates,
        "cpu_rates": cpu_rates,
        "run_peak_gib": _peak_gib(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rivers", type=int, default=1000)
    ap.add_argument("--envs", type=int, default=16, help="envs stepped together (vmap)")
    ap.add_argument("--steps", type=int, default=200, help="steps a timed run scans")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--cache-dir", default=None, help="default: a fresh temporary directory")
    ap.add_argument("--phase", choices=("build", "run"), default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.phase is not None:
        print(json.dumps(build(a) if a.phase == "build" else run(a)))
        return
    fresh = a.cache_dir is None
    cache_dir = tempfile.mkdtemp(prefix="river-bank-bench-") if fresh else a.cache_dir
    argv = [sys.executable, __file__, "--rivers", str(a.rivers), "--envs", str(a.envs)]
    argv += ["--steps", str(a.steps), "--repeats", str(a.repeats), "--cache-dir", cache_dir]
    load = os.getloadavg()
    out = {}
    for phase in ("build", "run"):
        done = subprocess.run([*argv, "--phase", phase], stdout=subprocess.PIPE, check=True)
        out.update(json.loads(done.stdout.decode().strip().splitlines()[-1]))
    print(
        f"\nload average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    print(
        f"bank of {a.rivers} rivers ({out['cells']:,} raster cells): built in "
        f"{out['build_s']:.0f} s ({out['build_cpu_s']:.0f} s of CPU, peak "
        f"{out['build_peak_gib']:.2f} GiB), loaded in {out['load_s']:.1f} s; the loading "
        f"and stepping process peaked at {out['run_peak_gib']:.2f} GiB"
    )
    print(f"\nstep_lazy, rgb 64 x 64, {a.envs} envs x {a.steps} steps, {a.repeats} runs each:")
    print("| env | compile (s) | best steps/s | median steps/s | median steps per CPU s |")
    print("|---|---:|---:|---:|---:|")
    med, cpu = {}, {}
    for name, rates in out["rates"].items():
        med[name] = sorted(rates)[len(rates) // 2]
        cpu[name] = sorted(out["cpu_rates"][name])[len(rates) // 2]
        label = name if name == "River-v0" else f"River-procgen-v0, {a.rivers} rivers"
        print(
            f"| {label} | {out['compile_s'][name]:.1f} | {max(rates):,.0f} | {med[name]:,.0f} | "
            f"{cpu[name]:,.0f} |"
        )
    best = {n: max(r) for n, r in out["rates"].items()}
    print(
        f"\nbank / River-v0: best {best['bank'] / best['River-v0']:.2f}x, median "
        f"{med['bank'] / med['River-v0']:.2f}x, CPU time {cpu['bank'] / cpu['River-v0']:.2f}x"
    )
    if fresh:
        shutil.rmtree(cache_dir, ignore_errors=True)


if __name__ == "__main__":
    main()
