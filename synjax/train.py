"""`python -m synjax.train`: train PPO / PPO+BC from the command line.

    python -m synjax.train                                # the default: PPO+DynamicBC on CliffCircular
    python -m synjax.train --preset fast --n-seeds 8      # a preset, with overrides
    python -m synjax.train --method ppo --env-id CartPole-v1
    python -m synjax.train --resume runs/<dir>            # continue a stopped run exactly

The flags are generated from `synjax.agents.config.TrainConfig` (tyro); `--help` lists them.
Two more flags come first: `--preset {paper,default,fast}` (the defaults the other flags
override) and `--resume RUN_DIR`.

On CPU, unless XLA_FLAGS sets a device count, the CPU is split into one XLA device per core
(as many as divide n_seeds) and the seed axis is sharded over them (`--devices N` to choose).
With `--distributed`, `jax.distributed.initialize` is called first (multi-host).
"""

from __future__ import annotations

import argparse
import sys


def _pre_parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="default")
    pre.add_argument("--resume", default=None)
    return pre.parse_known_args(argv)


def main(argv: list[str] | None = None) -> int:
    import tyro

    from synjax.agents.config import PRESETS, TrainConfig

    argv = sys.argv[1:] if argv is None else argv
    ns, rest = _pre_parse(argv)
    if ns.preset not in PRESETS:
        print(f"--preset {ns.preset!r}: expected one of {sorted(PRESETS)}", file=sys.stderr)
        return 2
    description = (
        __doc__.split("\n\n")[0]
        + "\n\nAlso: --preset {" + ",".join(PRESETS) + "} (default: default) and --resume RUN_DIR."
    )
    config = tyro.cli(TrainConfig, default=PRESETS[ns.preset], args=rest, description=description)
    if ns.resume is not None:  # the run's own config; flags other than --resume are ignored
        from pathlib import Path

        config = TrainConfig.from_json((Path(ns.resume) / "config.json").read_text())

    import jax

    if config.distributed:
        jax.distributed.initialize(
            coordinator_address=config.coordinator_address,
            num_processes=config.num_processes,
            process_id=config.process_id,
        )
    from synjax.runner import configure_cpu_devices, run

    if not config.distributed:
        configure_cpu_devices(config.n_seeds, config.devices)
    try:
        result = run(config if ns.resume is None else None, resume=ns.resume)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    s = result.summary
    print(f"run directory: {result.run_dir}")
    rets = [x["mean_return_last100"] for x in s["seeds"]]
    print(f"final mean return (last 100 episodes) per seed: {rets}")
    evals = [x["final_eval_return"] for x in s["seeds"]]
    if any(e is not None for e in evals):
        print(f"final evaluation return per seed: {evals}")
    if s["steps_per_s"]:
        print(f"throughput: {s['steps_per_s']:,.0f} env steps/s over {len(s['devices'])} device(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
