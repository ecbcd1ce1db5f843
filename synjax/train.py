"""`python -m synjax.train`: train PPO / PPO+BC from the command line.

The flags are `synjax.agents.config.TrainConfig`'s (tyro; `--help` lists them), after
`--preset {paper,default,fast}` and `--resume RUN_DIR`. On CPU the processor is split into one
device per core; `--distributed` joins a cluster first. Examples: the README's quick start;
the details: docs/configuration.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from synjax.agents.config import TrainConfig


def _pre_parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--resume", default=None)
    return pre.parse_known_args(argv)


def _merge_log_flags(args: list[str]) -> list[str]:
    """`--log` given several times as one (`--log tensorboard --log wandb` is `--log
    tensorboard wandb`): tyro would keep the last alone."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--log", nargs="*", action="append")
    ns, rest = parser.parse_known_args(args)
    return args if ns.log is None else [*rest, "--log", *(n for names in ns.log for n in names)]


def _given_fields(args: list[str]) -> set[str]:
    """The TrainConfig fields that command-line flags in `args` set (`--lr 0.1`, `--lr=0.1`,
    `--dedup` / `--no-dedup`)."""
    from synjax.agents.config import TrainConfig

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    given = set()
    for a in args:
        if not a.startswith("--"):
            continue
        flag = a[2:].split("=", 1)[0].replace("-", "_")
        if flag in names:
            given.add(flag)
        elif flag.startswith("no_") and flag[3:] in names:
            given.add(flag[3:])
    return given


def _initialize_distributed(config: TrainConfig) -> str | None:
    """Join the cluster with `jax.distributed.initialize` (the config's coordinator address,
    process count and id; those left None come from the cluster environment jax detects).
    Returns an error line when jax finds no complete cluster setting, else None.

    Before that, unless JAX_CPU_COLLECTIVES_IMPLEMENTATION chooses otherwise, CPU collectives
    are set to gloo (TCP between the processes; read when the CPU backend starts, so it must be
    set before anything runs JAX). It is jax 0.11's default, set here so that CPU runs do not
    depend on it; GPU and TPU collectives do not use it.
    """
    import jax

    if not os.environ.get("JAX_CPU_COLLECTIVES_IMPLEMENTATION"):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=config.coordinator_address,
            num_processes=config.num_processes,
            process_id=config.process_id,
        )
    except ValueError as e:  # jax's "coordinator_address should be defined." and the like
        return (
            f"--distributed: {e} No cluster environment that jax detects (SLURM, Open MPI, "
            "Cloud TPU, ...): give --coordinator-address HOST:PORT --num-processes N "
            "--process-id I"
        )
    return None


def main(argv: list[str] | None = None) -> int:
    import tyro

    from synjax.agents.config import PRESETS, TrainConfig, config_from_json

    argv = sys.argv[1:] if argv is None else argv
    ns, rest = _pre_parse(argv)
    rest = _merge_log_flags(rest)
    if ns.resume is not None and ns.preset is not None:
        print(
            f"error: --preset {ns.preset}: a resumed run keeps its own configuration "
            f"({Path(ns.resume) / 'config.json'}); drop --preset",
            file=sys.stderr,
        )
        return 2
    ns.preset = ns.preset or "default"
    if ns.preset not in PRESETS:
        print(f"error: --preset {ns.preset!r}: expected one of {sorted(PRESETS)}", file=sys.stderr)
        return 2
    description = (
        __doc__.split("\n\n")[0]
        + "\n\nAlso: --preset {"
        + ",".join(PRESETS)
        + "} (default: default) and --resume RUN_DIR."
    )
    config = tyro.cli(TrainConfig, default=PRESETS[ns.preset], args=rest, description=description)
    changes, given = None, _given_fields(rest)
    for name in ("demos", "expert_init"):
        if ns.resume is None and config.method == "ppo" and name in given:
            flag = "--" + name.replace("_", "-")
            print(
                f"error: {flag} {getattr(config, name)}: unused by --method ppo, which "
                "trains no expert",
                file=sys.stderr,
            )
            return 2
    if ns.resume is not None:  # the run's own config, with the changes a resume allows
        if config.distributed:
            print("error: --resume runs in one process: drop --distributed", file=sys.stderr)
            return 2
        # Checked against the run's config.json by the runner (runner.resumed_config), after
        # the CPU devices are set: `check_env` builds the env, which starts the JAX backend.
        changes = {f: getattr(config, f) for f in given if f != "distributed"}
        stored = Path(ns.resume) / "config.json"
        if not stored.is_file():
            print(
                f"error: {ns.resume}: not a run directory to resume (no config.json)",
                file=sys.stderr,
            )
            return 2
        try:
            config = config_from_json(stored.read_text(), str(stored))
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        # A run trained with --distributed resumes in this one process too.
        config = config.replace(distributed=False)

    import jax

    # Orbax logs a failed background checkpoint write with its traceback; the runner reports
    # it in one line (what failed, and how to go on), so only its own line is shown.
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    if config.distributed:
        error = _initialize_distributed(config)
        if error is not None:
            print(f"error: {error}", file=sys.stderr)
            return 2
    from synjax.runner import (
        RunInterrupted,
        configure_cpu_devices,
        run,
        run_report,
        sigterm_as_interrupt,
    )

    if not config.distributed:
        configure_cpu_devices(config.n_seeds, config.devices)
    try:
        with sigterm_as_interrupt():  # as Ctrl-C: the run stops at a checkpoint
            result = run(config if ns.resume is None else None, resume=ns.resume, changes=changes)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RunInterrupted as e:
        print(e.line(), file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted before training started: nothing was trained", file=sys.stderr)
        return 130
    if result.run_dir is not None:
        print(f"run directory: {result.run_dir}")
    else:  # not process 0 of a --distributed run
        i, n = jax.process_index(), jax.process_count()
        print(f"process {i} of {n}: process 0 writes the run directory")
    print(run_report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
