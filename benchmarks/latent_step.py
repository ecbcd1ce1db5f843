"""Where a camera step of the generalization experiment's env goes: `River-procgen-v0`
(`--rivers` training rivers, randomized looks) `step_lazy` with `state`, `rgb` and `latent`
observations, side by side in one process (each compiled once, then timed in turns). The rules
alone (`state`), plus the render (`rgb`), plus the VAE encoder (`latent`): their differences are
the render's and the encoder's shares of a step. Wall-clock and process-CPU-time rates.

    python benchmarks/latent_step.py                      # 10 rivers, 16 envs x 200 steps, 5 runs
    python benchmarks/latent_step.py --steps 20 --repeats 1   # a smoke run
"""

from __future__ import annotations

import argparse
import os

from river_looks import (  # benchmarks/: the script's own folder is on sys.path
    program,
    timed_in_turns,
)

import synjax

ENCODER = "synjax/vision/encoders/river-procgen-64"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rivers", type=int, default=10)
    ap.add_argument("--envs", type=int, default=16, help="envs stepped together (vmap)")
    ap.add_argument("--steps", type=int, default=200, help="steps a timed run scans")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--encoder", default=ENCODER)
    a = ap.parse_args()
    bank = dict(n_rivers=a.rivers, split="train")
    cases = {
        "state": dict(obs_mode="state"),
        "rgb": dict(obs_mode="rgb", randomize=True),
        "latent": dict(obs_mode="latent", randomize=True, encoder_path=a.encoder),
    }
    programs = {}
    for name, kw in cases.items():
        env, params = synjax.make("River-procgen-v0", **bank, **kw)
        programs[name] = (program(env, a.envs, a.steps), params)
    load = os.getloadavg()
    compile_s, rates, cpu_rates = timed_in_turns(programs, a.envs * a.steps, a.repeats)
    print(
        f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    print(
        f"\nRiver-procgen-v0 ({a.rivers} training rivers) step_lazy, {a.envs} envs x {a.steps} "
        f"steps, {a.repeats} runs in turns (rgb and latent with randomized looks):"
    )
    print(
        "| observations | compile (s) | best steps/s | median steps/s | ms per env step (median CPU) |"
    )
    print("|---|---:|---:|---:|---:|")
    for name in programs:
        med = sorted(rates[name])[len(rates[name]) // 2]
        cpu = sorted(cpu_rates[name])[len(cpu_rates[name]) // 2]
        print(
            f"| {name} | {compile_s[name]:.1f} | {max(rates[name]):,.0f} | {med:,.0f} | "
            f"{1000 / cpu:.2f} |"
        )


if __name__ == "__main__":
    main()
