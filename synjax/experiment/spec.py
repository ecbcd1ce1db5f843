"""What an experiment is (`Spec`), the runs it reports (`LABELS`) and its command line."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from synjax.runner import METHOD_NAMES

# The runs of an experiment, in the order of its tables: the methods, the evolving experts
# inside the ppo_dynamic_bc runs, and the argmax-target variants.
LABELS = {
    **METHOD_NAMES,
    "dynamic_bc": "DynamicBC (evolving expert)",
    "ppo_static_bc_argmax": "PPO+StaticBC, argmax target",
    "ppo_dynamic_bc_argmax": "PPO+DynamicBC, argmax target",
    "dynamic_bc_argmax": "DynamicBC, argmax target",
}
N_FINAL_EVAL = 50  # fresh episodes of each method's best weights


@dataclass(frozen=True)
class Spec:
    """One experiment: the env, the base configuration and the paper's figures to compare."""

    name: str  # results/<name>[_suffix]
    title: str
    env_id: str
    base: dict  # TrainConfig fields shared by every method
    paper: dict  # method -> {figure: value}
    env_kwargs: tuple[str, ...] = ()
    heldout_env_id: str | None = None  # evaluate best weights here too (generalisation)
    checkpoints: tuple[int, ...] = (85_000,)  # report the training return at these steps
    ylim: tuple[float, float] | None = None
    full_return: float | None = None  # a return that counts as a full episode / lap
    methods: tuple[str, ...] = ("ppo", "static_bc", "ppo_static_bc", "ppo_dynamic_bc")
    argmax_variants: bool = True
    trajectory_methods: tuple[str, ...] = ()  # river: the paper's trajectory figure


def add_compile_cache_arguments(p: argparse.ArgumentParser) -> None:
    """`--compile-cache DIR` and `--no-compile-cache` (read by `protocol.start_backend`)."""
    p.add_argument(
        "--compile-cache",
        default=None,
        metavar="DIR",
        help="keep compiled programs in DIR, so a rerun with the same shapes loads them instead "
        "of compiling (default: ~/.cache/synjax/xla)",
    )
    p.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh")


def parser(spec: Spec, default_steps: int) -> argparse.ArgumentParser:
    """The command line of an experiment script (`finish_args` completes what it parses)."""
    p = argparse.ArgumentParser(description=spec.title)
    p.add_argument(
        "--demos",
        default="scripted",
        metavar="{scripted,human,PATH}",
        help="the expert's demonstrations: the scripted demonstrator (default), 'human' (the "
        "paper's human demonstrations shipped with synjax, where there are some) or an .npz file",
    )
    p.add_argument(
        "--out", default=None, help=f"results folder (default: results/{spec.name}[_human|_quick])"
    )
    p.add_argument(
        "--expert-init",
        default=None,
        metavar="PATH",
        help="start every method's expert from these weights instead of training it (e.g. the "
        "paper's shared/data/paper_bc_expert_cliff.npz); results go to <out>_expert_init",
    )
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=default_steps)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seed-offset",
        type=int,
        default=None,
        metavar="K",
        help="run seeds K .. K + --seeds - 1 of the family (a piece of a larger sweep, e.g. one "
        "sitting's share; default out: results/<name>_seeds<K>-<last>); --merge joins the pieces",
    )
    p.add_argument(
        "--quick", action="store_true", help="2 seeds, a fifth of the steps (labelled QUICK)"
    )
    p.add_argument("--no-argmax", action="store_true", help="skip the argmax-target variants")
    p.add_argument(
        "--methods",
        nargs="+",
        choices=spec.methods,
        default=None,
        help="run only these methods (default: all)",
    )
    p.add_argument(
        "--train-only",
        action="store_true",
        help="train (or reload) the methods and stop: no best-weights evaluations, figures or "
        "results.md",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep from its latest checkpoint in --out (a finished one is only "
        "reloaded); without it the sweep in --out is rewritten",
    )
    p.add_argument(
        "--one-program-per-method",
        action="store_true",
        help="train each method as its own program, one after the other (the way before the "
        "sweep; for benchmarks/experiment_time.py's comparison); implies --train-only",
    )
    add_compile_cache_arguments(p)
    p.add_argument(
        "--merge",
        nargs="+",
        default=None,
        metavar="PIECE",
        help="train nothing: join the results folders of pieces of this experiment (--seed-offset "
        "runs of one configuration whose seeds follow on from 0) into --out, as one run of all "
        "their seeds",
    )
    p.add_argument(
        "--chunk-updates",
        type=int,
        default=None,
        metavar="N",
        help="updates per chunk, i.e. between checkpoints (default: the experiment's; results do "
        "not depend on it); a resumed sweep keeps its own",
    )
    return p


def finish_args(spec: Spec, args: argparse.Namespace) -> argparse.Namespace:
    """`args` with `--quick` applied and the default `--out` filled in."""
    if args.quick:
        args.seeds, args.steps = 2, args.steps // 5
    if args.out is None:
        args.out = "results/" + spec.name + ("" if args.demos == "scripted" else "_human")
        args.out += ("_expert_init" if args.expert_init else "") + ("_quick" if args.quick else "")
        if args.seed_offset is not None:
            args.out += f"_seeds{args.seed_offset}-{args.seed_offset + args.seeds - 1}"
    return args
