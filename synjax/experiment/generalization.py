"""The generalization experiment (`experiments/generalization.py` runs `main`): PPO,
PPO+StaticBC, PPO+DynamicBC and the next steps' "advantage + returns" trained as the lanes of
one program per count N of training rivers (River-procgen-v0), then each method's best and
final agent weights played with `synjax.evaluate` on rivers it never saw. docs/generalization.md
has the design, the command and the outputs."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synjax.experiment.next_steps import VARIANTS
from synjax.experiment.protocol import (
    base_config,
    interrupted_line,
    prepare_sweep,
    start_backend,
    train_program,
)
from synjax.experiment.report import fmt, summarise, w3_switched
from synjax.experiment.river import OBS_MODES
from synjax.experiment.river import spec_for as river_spec
from synjax.experiment.spec import Spec, add_compile_cache_arguments
from synjax.runner import sigterm_as_interrupt
from synjax.runner.run_dir import _write_atomic

# lane -> (label, the TrainConfig changes from the river experiment's base)
LANES: dict[str, tuple[str, dict]] = {
    "ppo": ("PPO", {"method": "ppo"}),
    "ppo_static_bc": ("PPO+StaticBC", {"method": "ppo_static_bc"}),
    "ppo_dynamic_bc": ("PPO+DynamicBC", {"method": "ppo_dynamic_bc"}),
    "ppo_dynamic_bc_advantage_returns": (
        "PPO+DynamicBC, advantage + returns",
        # half the expert's retraining window kept for the advantage rows, so that an
        # evaluation's trajectories do not push them out (docs/generalization.md)
        {
            "method": "ppo_dynamic_bc",
            **VARIANTS["ppo_dynamic_bc_advantage_returns"][1],
            "bc_retrain_advantage_share": 0.5,
        },
    ),
}
WEIGHTS = ("best", "final")
N_RIVERS = (1, 10, 100, 1000)
TEST_RIVERS = 100  # the test split's rivers (docs/environments.md)
TRAIN_SEEDS = 1_000_000  # the train split's seeds: 0 .. this - 1
DEFAULT_ENCODER = "synjax/vision/encoders/river-procgen-64-pose"
UNITY_RIVER = "../shared/data/river_spline_train.json"
# (full, --quick): the settings a flag left out takes
DEFAULTS = {
    "n_rivers": (N_RIVERS, (1, 10)),
    "seeds": (3, 1),
    "steps": (140_000, 10_240),
    "episodes": (100, 5),
}


@dataclass(frozen=True)
class EvalEnv:
    """Where every policy is played: `key` names its files and columns; `skipped` says why
    it is not played (None: it is)."""

    key: str
    label: str
    env_id: str
    env_kwargs: tuple[str, ...]
    skipped: str | None = None


def eval_envs(
    obs_kwargs: tuple[str, ...],
    n_rivers: int,
    episodes: int,
    unity_river: str,
    generator: str | None = None,
) -> list[EvalEnv]:
    """The evaluation envs of a program on `n_rivers` training rivers, in the table's order.
    A bank's `episodes` are spread over at most `episodes` of its rivers (its first ones):
    the training rivers' row plays the first `min(n_rivers, episodes)` of them. With a
    `generator` family the training rivers are its own, and its test rivers are one more env
    (the test rivers of the goals stay the default family's)."""
    camera = not any(k == "obs_mode=state" for k in obs_kwargs)
    test = (*obs_kwargs, f"n_rivers={min(TEST_RIVERS, episodes)}", "split=test")
    family = () if generator is None else (f"generator={generator}",)
    n_train = min(n_rivers, episodes)
    envs = [
        EvalEnv("test", "test rivers, canonical look", "River-procgen-v0", test),
        EvalEnv(
            "test_randomized",
            "test rivers, randomized looks",
            "River-procgen-v0",
            (*test, "randomize=true"),
            None if camera else "state observations have no camera, so no look to randomize",
        ),
        EvalEnv("heldout", "River-heldout-v0", "River-heldout-v0", obs_kwargs),
        EvalEnv("river_v0", "River-v0", "River-v0", obs_kwargs),
        EvalEnv(
            "unity",
            "Unity training river (River-file-v0)",
            "River-file-v0",
            (*obs_kwargs, f"river_path={unity_river}"),
            None if Path(unity_river).is_file() else f"{unity_river} not found",
        ),
        EvalEnv(
            "train",
            f"training rivers ({n_train} of {n_rivers})",
            "River-procgen-v0",
            (*obs_kwargs, f"n_rivers={n_train}", "split=train", *family),
        ),
    ]
    if generator is not None:
        own = (*test, *family)
        envs.append(
            EvalEnv("test_family", "test rivers of the training family", envs[0].env_id, own)
        )
    return envs


def generator_option(text: str) -> str:
    """`--generator`'s JSON object of `GeneratorConfig` fields, checked and written compactly
    (the `generator=` env option); ValueError naming a bad value. Call it after
    `start_backend`: reading a river configuration imports the envs, and gymnax starts JAX's
    backend at import."""
    from synjax.envs.river.bank import generator_config  # after start_backend (above)

    try:
        fields = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--generator {text}: not JSON ({e.msg})") from None
    if not isinstance(fields, dict):
        raise ValueError(f"--generator {text}: expected a JSON object of GeneratorConfig fields")
    try:
        generator_config(fields)
    except ValueError as e:
        raise ValueError(f"--generator: {e}") from None
    return json.dumps(fields, sort_keys=True, separators=(",", ":"))


def spec_for(obs: str, encoder: str, n_rivers: int, generator: str | None = None) -> Spec:
    """The river experiment's spec on a bank of the first `n_rivers` training rivers (of the
    `generator` family, a `generator_option`; None: the default one), with randomized looks
    where the observations come from the camera."""
    river = river_spec(obs, encoder)
    looks = () if obs == "state" else ("randomize=true",)
    family = () if generator is None else (f"generator={generator}",)
    return dataclasses.replace(
        river,
        name=f"generalization_{obs}_n{n_rivers}",
        title=f"{n_rivers} training river{'s' if n_rivers > 1 else ''} ({obs})",
        env_id="River-procgen-v0",
        env_kwargs=(*river.env_kwargs, f"n_rivers={n_rivers}", "split=train", *family, *looks),
        heldout_env_id=None,
        trajectory_methods=(),
    )


def parse(argv: list[str]) -> argparse.Namespace:
    """The command line with the defaults of `--quick` or of the full run filled in;
    ValueError naming a bad value."""
    p = argparse.ArgumentParser(
        description="Generalization: every method x N training rivers, evaluated on rivers "
        "it never saw (docs/generalization.md)"
    )
    p.add_argument("--obs", choices=OBS_MODES, default="latent")
    p.add_argument("--encoder", default=DEFAULT_ENCODER, help="VAE encoder (latent obs)")
    p.add_argument(
        "--n-rivers",
        type=int,
        nargs="+",
        default=None,
        metavar="N",
        help=f"training rivers per program (default {' '.join(map(str, N_RIVERS))}; QUICK 1 10)",
    )
    p.add_argument("--seeds", type=int, default=None, help="default 3 (QUICK 1)")
    p.add_argument("--steps", type=int, default=None, help="env steps per lane (default 140k)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per policy and env (default 100, QUICK 5; a bank spreads them over at "
        "most as many of its rivers)",
    )
    p.add_argument(
        "--generator",
        default=None,
        metavar="JSON",
        help="the training rivers' family: a JSON object of GeneratorConfig fields (default: "
        "the default family); the goals' test rivers stay the default family's",
    )
    p.add_argument("--unity-river", default=UNITY_RIVER, help="the Unity export (River-file-v0)")
    p.add_argument(
        "--quick", action="store_true", help="N 1 and 10, 1 seed, 10,240 steps (labelled QUICK)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue each program from its latest checkpoint, keep the evaluations done "
        "and the results of the N in --out that this command does not run",
    )
    p.add_argument("--out", default=None, help="default results/generalization[_OBS][_quick]")
    add_compile_cache_arguments(p)
    args = p.parse_args(argv)
    for name, (full, quick) in DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else full)
    args.n_rivers = tuple(args.n_rivers)
    bad = [n for n in args.n_rivers if not 1 <= n <= TRAIN_SEEDS]
    if bad or len(set(args.n_rivers)) != len(args.n_rivers):
        raise ValueError(
            f"--n-rivers {' '.join(map(str, args.n_rivers))}: expected distinct counts "
            f"from 1 to {TRAIN_SEEDS:,} (the training rivers)"
        )
    args.n_rivers = tuple(sorted(args.n_rivers))
    for name in ("seeds", "steps", "episodes"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} {getattr(args, name)}: expected at least 1")
    if args.obs == "latent" and not Path(args.encoder).is_dir():
        raise ValueError(
            f"--encoder {args.encoder}: no such encoder folder (train one on the training "
            "rivers with python -m synjax.vision.train_vae, or pass --encoder)"
        )
    if args.out is None:
        args.out = "results/generalization" + ("" if args.obs == "latent" else f"_{args.obs}")
        args.out += "_quick" if args.quick else ""
    args.demos, args.expert_init = "scripted", None  # the pilot on the training rivers
    return args


def train(spec: Spec, args: argparse.Namespace, folder: Path):
    """The program of `spec` in `folder` (resumed where `--resume` finds it): its sweep and
    runs by lane. A fresh program clears the evaluations of an earlier one."""
    # A seed's initial expert may fit many rivers' demonstrations no better than their majority
    # action: one such lane warns (in the runs' output) instead of stopping every method's run.
    base = base_config(spec, args, checkpoint=True).replace(on_weak_expert="warn")
    configs = {n: base.replace(run_dir=str(folder / n), **c) for n, (_, c) in LANES.items()}
    folder.mkdir(parents=True, exist_ok=True)
    resumed = args.resume and (folder / "sweep.json").exists()
    prepare_sweep(folder, configs, resumed)
    if not resumed:
        shutil.rmtree(folder / "evaluations", ignore_errors=True)
    return train_program(configs, folder, resume=resumed)


def _reusable(path: Path, saved, env: EvalEnv, args: argparse.Namespace) -> dict | None:
    """The report in `path` if it played `saved` on `env` as asked now, else None."""
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    asked = {
        "env": [env.env_id, list(env.env_kwargs)],
        "play": [args.episodes, args.seed, "greedy"],
        "policy": [saved.seed, saved.updates],
    }
    found = {
        "env": [report["env"]["env_id"], report["env"]["env_kwargs"]],
        "play": [report["episodes"], report["seed"], report["mode"]],
        "policy": [report["policy"]["seed_index"], report["policy"]["updates"]],
    }
    return report if found == asked else None


def evaluate(folder: Path, envs: list[EvalEnv], args: argparse.Namespace) -> dict:
    """lane -> weights -> env key -> the report's row over the env (or the bank), each
    policy's report kept in `folder/evaluations/` (and reused by `--resume`)."""
    # Imported here: synjax.evaluate starts the JAX backend, which `start_backend` splits.
    from synjax.evaluate import evaluate_saved
    from synjax.runner.policies import read_policy, save_policy

    (folder / "evaluations").mkdir(exist_ok=True)
    table: dict = {}
    for lane in LANES:
        for weights in WEIGHTS:
            saved = read_policy(folder, weights=weights, policy="agent", config=lane)
            save_policy(saved, folder / "policies" / f"{lane}.{weights}")  # to share
            for env in envs:
                if env.skipped:
                    continue
                path = folder / "evaluations" / f"{lane}.{weights}.{env.key}.json"
                report = _reusable(path, saved, env, args) if args.resume else None
                if report is None:
                    t = time.time()
                    report = evaluate_saved(
                        saved,
                        env.env_id,
                        list(env.env_kwargs),
                        n_episodes=args.episodes,
                        seed=args.seed,
                    )
                    report["wall_s"] = time.time() - t
                    _write_atomic(path, json.dumps(report, indent=1))
                row = report["rows"][-1]  # the env's, or the bank's over its rivers
                cell = {k: row[k] for k in ("mean", "median", "p20", "lap_rate", "mean_length")}
                cell.update(seed=saved.seed, wall_s=report.get("wall_s"))
                table.setdefault(lane, {}).setdefault(weights, {})[env.key] = cell
                print(
                    f"  {lane} {weights} on {env.label}: mean {row['mean']:.2f}, laps "
                    f"{100 * row['lap_rate']:.0f}%",
                    flush=True,
                )
    return table


def train_test_gap(evaluations: dict) -> dict:
    """N -> lane -> weights -> {"mean", "lap_rate"}: training rivers less test rivers
    (canonical look); None where either is missing."""
    gap: dict = {}
    for n, lanes in evaluations.items():
        for lane, by_weights in lanes.items():
            for weights, envs in by_weights.items():
                train, test = envs.get("train"), envs.get("test")
                cell = None
                if train and test:
                    cell = {k: train[k] - test[k] for k in ("mean", "lap_rate")}
                gap.setdefault(n, {}).setdefault(lane, {})[weights] = cell
    return gap


def main(argv: list[str] | None = None) -> int:
    """The experiment with the command line `argv` (default: `sys.argv[1:]`): 0; 2 with one
    line on stderr for a mistake in it; 130 with one line when Ctrl-C or SIGTERM stops it."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        with sigterm_as_interrupt():
            return _main(parse(argv), argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: training stops as at a checkpoint
        print(interrupted_line(e), file=sys.stderr)
        return 130


def _earlier_results(out: Path) -> dict:
    """The results.json in `out` (empty where it cannot be read)."""
    try:
        earlier = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        return {}
    return earlier if isinstance(earlier, dict) and "programs" in earlier else {}


# The settings every program of one results.json shares.
SHARED_SETTINGS = ("obs", "encoder", "generator", "seeds", "steps", "episodes", "quick", "seed")


def carry_programs(earlier: dict, summary: dict, out: Path) -> None:
    """Copies into `summary` the programs of `earlier` (a results.json) whose N this sitting
    does not run, so that `--resume` with some N keeps the rest of the table and curve;
    ValueError naming a setting where `earlier` was run otherwise."""
    kept = [n for n in earlier.get("programs", {}) if int(n) not in summary["n_rivers"]]
    if not kept:
        return
    for key in SHARED_SETTINGS:
        if key in earlier and earlier[key] != summary[key]:
            raise ValueError(
                f"--resume: {out / 'results.json'} holds N = {', '.join(kept)} with {key} "
                f"{earlier[key]!r}, not {summary[key]!r}; give another --out"
            )
    for n in kept:
        for part in ("envs", "evaluations"):
            summary[part][n] = earlier[part][n]
        # the command that trained it (older results.json name it once, for every program)
        summary["programs"][n] = {"command": earlier.get("command"), **earlier["programs"][n]}
    summary["n_rivers"] = sorted({*summary["n_rivers"], *map(int, kept)})


def _main(args: argparse.Namespace, argv: list[str]) -> int:
    t_start = time.time()
    start_backend(args.seeds * len(LANES), args)
    if args.generator is not None:  # checked once the CPU is split (`generator_option`)
        args.generator = generator_option(args.generator)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    earlier = _earlier_results(out) if args.resume else {}
    obs_kwargs = river_spec(args.obs, args.encoder).env_kwargs
    summary: dict = {
        "obs": args.obs,
        "encoder": args.encoder if args.obs == "latent" else None,
        "n_rivers": list(args.n_rivers),
        "generator": None if args.generator is None else json.loads(args.generator),
        "seeds": args.seeds,
        "steps": args.steps,
        "episodes": args.episodes,
        "quick": args.quick,
        "seed": args.seed,
        "lanes": {lane: label for lane, (label, _) in LANES.items()},
        "command": "python experiments/generalization.py " + " ".join(argv),
        "envs": {},
        "programs": {},
        "evaluations": {},
    }
    carry_programs(earlier, summary, out)
    for n in args.n_rivers:
        folder = out / f"n{n}"
        spec = spec_for(args.obs, args.encoder, n, args.generator)
        t = time.time()
        sweep, runs = train(spec, args, folder)
        s = sweep.summary
        print(f"N = {n}: training {time.time() - t:.0f} s", flush=True)
        t_eval = time.time()
        envs = eval_envs(obs_kwargs, n, args.episodes, args.unity_river, args.generator)
        summary["envs"][str(n)] = [dataclasses.asdict(e) for e in envs]
        summary["evaluations"][str(n)] = evaluate(folder, envs, args)
        rows = summarise(spec, runs, {}, w3_switched(runs))["rows"]
        timing = {k: s[k] for k in ("compile_s", "steps_per_s")}
        if timing["steps_per_s"] is None:  # a finished program, only reloaded: as it trained
            timing = {k: earlier.get("programs", {}).get(str(n), {}).get(k) for k in timing}
        summary["programs"][str(n)] = {
            "folder": str(folder),
            "command": summary["command"],
            "config": json.loads(runs["ppo"].config.replace(run_dir=None).to_json()),
            "lanes": s["lanes"],
            "train_wall_s": s["wall_time_total_s"],
            **timing,
            "evaluation_s": time.time() - t_eval,  # this sitting's
            # when each was played (a resumed run reuses them)
            "evaluation_play_s": sum(
                c["wall_s"] or 0.0
                for by_weights in summary["evaluations"][str(n)].values()
                for by_env in by_weights.values()
                for c in by_env.values()
            ),
            "training": {lane: rows[lane] for lane in LANES},
        }
        summary["gap"] = train_test_gap(summary["evaluations"])
        summary["wall_time_s"] = time.time() - t_start  # this sitting
        write_results(summary, out)  # after every program: a stop keeps what it measured
    print((out / "results.md").read_text())
    return 0


def write_results(summary: dict, out: Path) -> None:
    """results.json, results.md and lap_rate.png of `summary` in `out`."""
    _write_atomic(out / "results.json", json.dumps(summary, indent=1))
    lap_rate_figure(summary, out / "lap_rate.png")
    _write_atomic(out / "results.md", markdown(summary))


def _cell(stats: dict | None) -> str:
    if stats is None:
        return "-"
    laps = "-" if stats["lap_rate"] is None else f"{100 * stats['lap_rate']:.0f}%"
    return f"{stats['mean']:.2f} / {stats['median']:.2f} / {stats['p20']:.2f} / {laps}"


def _row(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def markdown(summary: dict) -> str:
    """results.md: per evaluation env a table of method x weights x N (mean / median / p20 /
    lap rate), then the train - test gap, the training figures and the programs."""
    ns = [n for n in map(str, summary["n_rivers"]) if n in summary["evaluations"]]
    ev, programs = summary["evaluations"], summary["programs"]
    quick = " (QUICK)" if summary["quick"] else ""
    encoder = f", encoder {summary['encoder']}" if summary.get("encoder") else ""
    generator = summary.get("generator")
    family = (
        "the default generator"
        if generator is None
        else f"the generator `{json.dumps(generator, sort_keys=True)}`"
    )
    head = ["method", "weights", *(f"N = {n}" for n in ns)]
    lines = [
        f"# Generalization ({summary['obs']} observations{encoder}): {len(LANES)} methods x "
        f"N in {{{', '.join(ns)}}} training rivers x {summary['seeds']} "
        f"seed{'s' if summary['seeds'] > 1 else ''} x "
        f"{summary['steps']:,} env steps{quick}",
        "",
        f"wall time: {summary['wall_time_s']:,.0f} s this sitting; over all sittings, "
        f"training {sum(programs[n]['train_wall_s'] or 0 for n in ns):,.0f} s and "
        f"evaluations {sum(programs[n]['evaluation_play_s'] for n in ns):,.0f} s "
        f"(`{summary['command']}`)",
        "",
        "Each program: the methods as lanes of one program on River-procgen-v0 with N training "
        "rivers (seeds 0 .. N-1; randomized looks where the observations come from the camera; "
        f"{family}), "
        "the scripted pilot's demonstrations on them. Each method's agent, best and final "
        f"weights of the seed whose evaluation during training peaked, plays {summary['episodes']} "
        "greedy episodes per env with `synjax.evaluate` (canonical look unless randomized). "
        "Cells: mean / median / 20th percentile return / lap rate.",
        "",
    ]
    first_envs = summary["envs"][ns[0]] if ns else []
    for env in first_envs:
        key = env["key"]
        label = env["label"] if key != "train" else "training rivers (the first min(N, episodes))"
        lines += [f"## {label}", ""]
        if env["skipped"]:  # the same for every N
            lines += [f"Not evaluated: {env['skipped']}.", ""]
            continue
        lines += [_row(head), "|" + "---|" * len(head)]
        for lane, (label, _) in LANES.items():
            for w in WEIGHTS:
                cells = [_cell(ev[n].get(lane, {}).get(w, {}).get(key)) for n in ns]
                lines.append(_row([label, w, *cells]))
        lines.append("")
    gap = summary.get("gap", {})
    lines += [
        "## Train - test gap",
        "",
        "Training rivers less test rivers (canonical look): mean return, and lap rate in points.",
        "",
        _row(head),
        "|" + "---|" * len(head),
    ]
    for lane, (label, _) in LANES.items():
        for w in WEIGHTS:
            cells = []
            for n in ns:
                g = gap.get(n, {}).get(lane, {}).get(w)
                cells.append("-" if g is None else f"{g['mean']:+.2f} ({100 * g['lap_rate']:+.0f})")
            lines.append(_row([label, w, *cells]))
    lines += [
        "",
        "![test rivers' lap rate against N](lap_rate.png)",
        "",
        "## Training",
        "",
        "Last-100-episode training return at the end, and the expert's final evaluation, mean "
        "± standard error over seeds.",
        "",
        _row(["method", *(f"N = {n}: return, expert" for n in ns)]),
        "|" + "---|" * (len(ns) + 1),
    ]
    for lane, (label, _) in LANES.items():
        cells = []
        for n in ns:
            r = programs[n]["training"].get(lane, {})
            cells.append(f"{fmt(r.get('return_final'))}, {fmt(r.get('expert_eval_final'))}")
        lines.append(_row([label, *cells]))
    lines += ["", "Programs:", ""]
    for n in ns:
        p = programs[n]
        wall, compile_s, rate = (
            "-" if p[k] is None else f"{p[k]:,.0f}"
            for k in ("train_wall_s", "compile_s", "steps_per_s")
        )
        command = p.get("command", summary["command"])
        lines.append(
            f"- N = {n} (`{p['folder']}`): {p['lanes']} lanes, training {wall} s (compile "
            f"{compile_s} s, {rate} env steps/s), evaluations {p['evaluation_play_s']:,.0f} s"
            + ("" if command == summary["command"] else f"; trained by `{command}`")
        )
    return "\n".join(lines) + "\n"


def lap_rate_figure(summary: dict, path: Path) -> None:
    """The test rivers' (canonical look) lap rate against N, log x, a line per method: best
    weights solid, final dashed."""
    import matplotlib.pyplot as plt

    ns = [n for n in summary["n_rivers"] if str(n) in summary["evaluations"]]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, (lane, (label, _)) in enumerate(LANES.items()):
        for w, style in zip(WEIGHTS, ("-", "--"), strict=True):
            cells = [
                summary["evaluations"][str(n)].get(lane, {}).get(w, {}).get("test") for n in ns
            ]
            y = [np.nan if c is None else 100 * c["lap_rate"] for c in cells]
            ax.plot(ns, y, style, marker="o", color=f"C{i}", label=f"{label}, {w}")
    ax.set_xscale("log")
    ax.set_xlabel("training rivers N")
    ax.set_ylabel("test rivers' lap rate (%), canonical look")
    ax.set_ylim(-3, 103)
    quick = " (QUICK)" if summary["quick"] else ""
    ax.set_title(f"Generalization, {summary['obs']} observations{quick}", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
