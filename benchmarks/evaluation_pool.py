"""One evaluation of a run's checkpoint, as the trainer plays it (every lane's agent and expert
in one pool of env slots), against the per-lane loops it replaced, side by side.

    python benchmarks/evaluation_pool.py RUN_DIR [--updates N] [--per-slot 5 10 20] [--repeats 3]

RUN_DIR is a run or a sweep directory (`synjax.runner.load_checkpoint`,
`load_sweep_checkpoint`). From its checkpoint, every lane's policies are evaluated as at an
`eval_interval` boundary (`Trainer._policies`, `Trainer._play`), for each
`--per-slot` q (the pool has `policies x n_eval_episodes / q` slots): the env steps the pool
computes (its slots at every step of its loop), the steps that belong to episodes, and its
wall time, best of `--repeats` after a compile.

The per-lane scheme it replaced (each lane, vmapped, evaluated its agent and then its expert,
each in slots of q consecutive episodes, in loops that ran until the longest slot of any lane
ended; every lane played both networks' episodes, whatever its method reports) is counted from
the same episodes: with greedy actions and deterministic rules an episode is a function of its
reset key, which both schemes draw alike, so the pool's episode lengths with every policy
played give that scheme's loop lengths exactly. Its wall time is not measured here (the code
is gone); `docs/benchmarks.md` has both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from update_profile import best_of  # benchmarks/: the script's own folder is on sys.path


def per_lane_steps(lengths, q: int) -> int:
    """Env steps of the per-lane scheme for one network: `lengths` `(lanes, n)` of every lane's
    episodes; each lane's `n / q` slots play q episodes in a row, all lanes until the longest
    slot ends."""
    lanes, n = lengths.shape
    return int(lanes * (n // q) * lengths.reshape(lanes, n // q, q).sum(-1).max())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--updates", type=int, default=None, help="checkpoint (default: latest)")
    p.add_argument(
        "--per-slot",
        type=int,
        nargs="+",
        default=None,
        help="episodes per slot (default: the run's eval_episodes_per_slot)",
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from synjax.runner import load_checkpoint, load_sweep_checkpoint, program_inputs

    run_dir = Path(args.run_dir)
    if (run_dir / "sweep.json").is_file():
        configs, carry, updates = load_sweep_checkpoint(run_dir, args.updates)
    else:
        config, carry, updates = load_checkpoint(run_dir, args.updates)
        configs = {config.method: config}
    n_lanes = jax.tree.leaves(carry)[0].shape[0]
    trainer, _, hp, _ = program_inputs(configs, n_padded=n_lanes)
    base = next(iter(configs.values()))
    keys = jax.random.split(jax.random.PRNGKey(0), n_lanes)
    policies, _ = jax.jit(jax.vmap(trainer._policies))(carry, hp, keys)
    every = tuple((params, k, jnp.ones_like(on)) for params, k, on in policies)
    n, protocol = base.n_eval_episodes, trainer.eval_protocol
    print(
        f"{base.env_id} {' '.join(base.env_kwargs)}: {', '.join(configs)}; {n_lanes} lanes, "
        f"checkpoint after {updates} updates, {len(policies)} network(s), {n} episodes each "
        f"of at most {protocol.max_steps} steps, {'greedy' if base.eval_greedy else 'sampled'}; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    if not base.eval_greedy:
        print("  (sampled actions: the per-lane counts below are of other episodes, not exact)")
    played_all = jax.jit(trainer._play)(every)
    all_lengths = [np.asarray(r.lengths) for r in played_all]
    rows = []
    print(
        f"  {'q':>3} {'slots':>6} {'in episodes':>12} {'pool computes':>14} {'wasted':>7} "
        f"{'pool s':>7} {'per-lane computes':>18} {'wasted':>7}"
    )
    for q in args.per_slot or [base.eval_episodes_per_slot]:
        trainer.eval_protocol = dataclasses.replace(protocol, episodes_per_slot=q)
        seconds, results = best_of(jax.jit(trainer._play), (policies,), args.repeats)
        slots = len(policies) * n_lanes * n // q
        useful = int(sum(np.asarray(r.lengths).sum() for r in results))
        pool = slots * int(results[0].iterations[0])
        per_lane = sum(per_lane_steps(lengths, q) for lengths in all_lengths)
        rows.append(
            {
                "per_slot": q,
                "slots": slots,
                "in_episodes": useful,
                "pool_computed": pool,
                "pool_s": seconds,
                "per_lane_computed": per_lane,
            }
        )
        print(
            f"  {q:3d} {slots:6d} {useful:12,d} {pool:14,d} {1 - useful / pool:7.0%} "
            f"{seconds:7.2f} {per_lane:18,d} {1 - useful / per_lane:7.0%}",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"run_dir": str(run_dir), "updates": updates, "lanes": n_lanes, "rows": rows},
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
