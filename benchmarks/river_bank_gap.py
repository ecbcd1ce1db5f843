"""Where a bank's `step_lazy` loses to River-v0's: the program of benchmarks/river_bank.py on
variants that change one thing at a time, from the bank's first river alone to the bank as it
is. Each turn runs every variant once; a variant's figure is the median over turns of River-v0's
CPU time over its own in that turn (with the quartiles), so the machine's drift between turns
cancels. Figures: docs/benchmarks.md.

    python benchmarks/river_bank_gap.py                 # a 100-river bank (the cache's)
    python benchmarks/river_bank_gap.py --rivers 20 --turns 3 --steps 10   # a smoke run
"""

from __future__ import annotations

import argparse
import copy
import os

import jax
import numpy as np
from river_looks import program, timed_in_turns  # benchmarks/: the script's folder

import synjax
from synjax.envs.river import make_bank_river


def _as_river_0(params):
    """The bank's params with every river's rules and camera frame its first river's."""

    def first(v):
        return jax.numpy.asarray(np.broadcast_to(np.asarray(v)[:1], np.shape(v)))

    bank = params.bank
    return params.replace(
        bank=bank.replace(
            rules=jax.tree.map(first, bank.rules), frame=jax.tree.map(first, bank.frame)
        )
    )


def _fewer_box_slots(env, params, n: int):
    """The env and params with the first `n` box slots only."""
    f = params.bank.frame
    frame = f.replace(boxes=f.boxes[:, :n], box_rgb=f.box_rgb[:, :n], box_valid=f.box_valid[:, :n])
    env = copy.copy(env)
    env.axis_groups = env.axis_groups[:n]
    return env, params.replace(bank=params.bank.replace(frame=frame))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rivers", type=int, default=100)
    ap.add_argument("--envs", type=int, default=16, help="envs stepped together (vmap)")
    ap.add_argument("--steps", type=int, default=50, help="steps a timed run scans")
    ap.add_argument("--turns", type=int, default=24)
    ap.add_argument("--cache-dir", default=None, help="default: the river cache")
    a = ap.parse_args()
    kw = {"cache_dir": a.cache_dir, "progress": False}
    bank_env, bank = synjax.make("River-procgen-v0", n_rivers=a.rivers, **kw)
    one_env, one = synjax.make("River-procgen-v0", n_rivers=1, **kw)
    alone_env, alone = make_bank_river(0, n_rivers=a.rivers)
    own_boxes = int(np.asarray(bank.bank.frame.box_valid)[0].sum())
    slots = int(np.shape(bank.bank.frame.box_valid)[1])
    variants = {
        "River-v0": synjax.make("River-v0"),
        "the bank's river 0 alone (River-v0's path)": (alone_env, alone),
        "a bank of river 0 alone": (one_env, one),
        f"the bank, every river river 0, {own_boxes} box slots": _fewer_box_slots(
            bank_env, _as_river_0(bank), own_boxes
        ),
        f"the bank, every river river 0, {slots} box slots": (bank_env, _as_river_0(bank)),
        f"the bank of {a.rivers} rivers": (bank_env, bank),
    }
    cases = {name: (program(env, a.envs, a.steps), p) for name, (env, p) in variants.items()}
    load = os.getloadavg()
    _, _, cpu_rates = timed_in_turns(cases, a.envs * a.steps, a.turns)
    print(
        f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    print(f"\nstep_lazy, rgb 64 x 64, {a.envs} envs x {a.steps} steps, {a.turns} turns:")
    print("| variant | steps per CPU s (median) | against River-v0 (median, quartiles) |")
    print("|---|---:|---:|")
    base = np.array(cpu_rates["River-v0"])
    for name, rates in cpu_rates.items():
        r = np.array(rates) / base
        q1, med, q3 = np.percentile(r, [25, 50, 75])
        print(f"| {name} | {np.median(rates):,.0f} | {med:.2f}x ({q1:.2f}-{q3:.2f}) |")


if __name__ == "__main__":
    main()
