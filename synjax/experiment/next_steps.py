"""The paper's three next steps as variants of PPO+DynamicBC, measured beside PPO+DynamicBC
and PPO+StaticBC with the experiments' protocol (`experiments/next_steps.py` runs `main`;
docs/next_steps.md). Adds only the variants, their columns, table and figures."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from synjax.experiment.cliff_circular import SPEC as CLIFF_SPEC
from synjax.experiment.protocol import (
    EvalEnvs,
    base_config,
    best_weights_evaluations,
    start_backend,
    train_program,
)
from synjax.experiment.report import eval_modes, fmt, summarise, w3_switched
from synjax.experiment.river import DEFAULT_ENCODER
from synjax.experiment.river import spec_for as river_spec
from synjax.experiment.spec import N_FINAL_EVAL, add_compile_cache_arguments
from synjax.runner import mean_se

# name -> (label, the TrainConfig changes from PPO+DynamicBC)
VARIANTS: dict[str, tuple[str, dict]] = {
    "ppo_static_bc": ("PPO+StaticBC", {"method": "ppo_static_bc"}),
    "ppo_dynamic_bc": ("PPO+DynamicBC (paper)", {}),
    "ppo_dynamic_bc_advantage": ("1. dataset by advantage", {"dataset_selection": "advantage"}),
    "ppo_dynamic_bc_advantage_returns": (
        "1. dataset by advantage and returns",
        {"dataset_selection": "both"},
    ),
    "ppo_dynamic_bc_w3_follow": ("2. w3 both ways", {"w3_switch": "follow"}),
    "ppo_dynamic_bc_q_filter": ("2. action loss Q-filtered", {"action_filter": "advantage"}),
    "ppo_dynamic_bc_history_2": ("3. history k=2", {"obs_history": 2, "action_history": 1}),
    "ppo_dynamic_bc_history_4": ("3. history k=4", {"obs_history": 4, "action_history": 3}),
}
HOPES = {
    "1": ("ppo_dynamic_bc_advantage", "ppo_dynamic_bc_advantage_returns"),
    "2": ("ppo_dynamic_bc_w3_follow", "ppo_dynamic_bc_q_filter"),
    "3": ("ppo_dynamic_bc_history_2", "ppo_dynamic_bc_history_4"),
}


def parse(argv: list[str]) -> argparse.Namespace:
    """The command line, with the defaults of `--env` filled in (demonstrations, steps, out)."""
    p = argparse.ArgumentParser(description="The paper's next steps, measured")
    p.add_argument("--env", choices=("cliff", "river"), default="cliff")
    p.add_argument("--obs", choices=("state", "latent", "rgb"), default="state", help="river only")
    p.add_argument("--encoder", default=DEFAULT_ENCODER, help="VAE encoder (latent obs)")
    p.add_argument(
        "--demos",
        default=None,
        metavar="{scripted,human,PATH}",
        help="default: human on CliffCircular, scripted on the river",
    )
    p.add_argument(
        "--expert-init",
        default=None,
        metavar="PATH",
        help="start every expert from these weights (history variants are skipped)",
    )
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument(
        "--steps", type=int, default=None, help="default: 100k CliffCircular, 140k river"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="2 seeds, a fifth of the steps (QUICK)")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=None)
    p.add_argument("--out", default=None)
    add_compile_cache_arguments(p)
    p.add_argument(
        "--replot",
        action="store_true",
        help="redraw the figures and results.md of --out from its saved files; no training",
    )
    args = p.parse_args(argv)
    river = args.env == "river"
    args.demos = args.demos or ("scripted" if river else "human")
    args.steps = args.steps or (140_000 if river else 100_000)
    if args.quick:
        args.seeds, args.steps = 2, args.steps // 5
    if args.out is None:
        name = "next_steps_" + ("river_" + args.obs if river else "cliff_circular")
        name += "_" + args.demos if args.demos in ("human", "scripted") else "_file"
        args.out = "results/" + name + ("_expert_init" if args.expert_init else "")
        args.out += "_quick" if args.quick else ""
    return args


def threshold_steps(metrics: dict, threshold: float) -> list[float | None]:
    """Per seed: the env steps of the first update whose last-100-episode training return
    reaches `threshold` (None where it never does)."""
    steps, ret = metrics["env_steps"][0], metrics["mean_return"]
    out = []
    for row in ret:
        hit = np.flatnonzero(np.nan_to_num(row, nan=-np.inf) >= threshold)
        out.append(float(steps[hit[0]]) if hit.size else None)
    return out


def main(argv: list[str] | None = None) -> int:
    """The next steps with the command line `argv` (default: `sys.argv[1:]`): 0, or 2."""
    args = parse(sys.argv[1:] if argv is None else argv)
    spec = river_spec(args.obs, args.encoder) if args.env == "river" else CLIFF_SPEC
    # The paper's T_reward, read off the last-100-episode mean (docs/next_steps.md, "Threshold")
    threshold = 4.0 if args.env == "river" else 18.0
    names = [n for n in VARIANTS if args.variants is None or n in args.variants]
    if args.expert_init:
        names = [n for n in names if "history" not in n]
    if args.replot:
        return replot(spec, args, names)
    start_backend(args.seeds * len(names), args)
    t_start = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = base_config(spec, args, method="ppo_dynamic_bc", checkpoint=False)
    configs = {n: base.replace(run_dir=str(out / n), **VARIANTS[n][1]) for n in names}
    programs: dict[tuple[int, int], dict] = {}  # one per observation shape
    for n, c in configs.items():
        programs.setdefault((c.obs_history, c.action_history), {})[n] = c
    results, final, timing = {}, {}, {}
    for shape, group in programs.items():
        t = time.time()
        run_dir = out / f"program_obs{shape[0]}_act{shape[1]}"
        sweep, runs = train_program(group, run_dir, balance=False)  # the variants' order
        results.update(runs)
        where = EvalEnvs.of(spec, next(iter(group.values())))
        final.update(best_weights_evaluations(runs, where, args.seed)[0])
        timing[f"obs {shape[0]}, actions {shape[1]}"] = {
            "variants": list(group),
            "wall_s": time.time() - t,
            "compile_s": sweep.summary["compile_s"],
            "steps_per_s": sweep.summary["steps_per_s"],
        }
        print(f"program {shape}: {time.time() - t:.1f} s", flush=True)
        # Written after every program, so a long run that stops keeps what it has measured.
        done = [n for n in names if n in results]
        write_results(
            spec, args, base, out, results, final, timing, done, threshold, time.time() - t_start
        )
    print((out / "results.md").read_text())
    return 0


def write_results(spec, args, base, out, results, final, timing, names, threshold, wall) -> None:
    """results.json, results.md and the figures for the variants `names` trained so far."""
    done = {n: results[n] for n in names}
    summary = summarise(spec, done, final, w3_switched(done))
    for n in names:
        row = summary["rows"][n]
        m = results[n].metrics
        row["steps_to_threshold"] = threshold_steps(m, threshold)
        cols = ~np.all(np.isnan(m["dataset_size"]), 0)
        added = mean_se(np.nansum(m["rows_added"], axis=1)) if cols.any() else None
        row["dataset_rows_added"] = added
    summary.update(
        timing=timing,
        total_wall_time_s=wall,
        threshold=threshold,
        quick=args.quick,
        config=json.loads(base.to_json()),
        command="python experiments/next_steps.py " + " ".join(sys.argv[1:]),
    )
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    figures(spec, {n: results[n].metrics for n in names}, final, out, names)
    (out / "results.md").write_text(markdown(spec, summary, args, names))


def replot(spec, args, names) -> int:
    """The figures and results.md of `args.out` again, from its results.json and each
    variant's metrics.csv."""
    from synjax.runner import read_metrics_csv

    out = Path(args.out)
    if not (out / "results.json").is_file():
        print(
            f"error: --replot: no results.json in {out} (run the experiment there first)",
            file=sys.stderr,
        )
        return 2
    summary = json.loads((out / "results.json").read_text())
    names = [n for n in names if n in summary["rows"]]  # a run that stopped early has fewer
    metrics = {n: read_metrics_csv(next(out.glob(f"program_*/{n}/metrics.csv"))) for n in names}
    figures(spec, metrics, summary["final_eval"], out, names)
    (out / "results.md").write_text(markdown(spec, summary, args, names))
    print((out / "results.md").read_text())
    return 0


def _steps(values: list) -> str:
    hit = [v for v in values if v is not None]
    if not hit:
        return f"never (0/{len(values)})"
    return f"{np.mean(hit) / 1000:.0f}k ({len(hit)}/{len(values)} seeds)"


def _row(cells) -> str:
    """One Markdown table row of `cells`."""
    return "| " + " | ".join(cells) + " |"


def markdown(spec, summary, args, names) -> str:
    """results.md: one row per variant, then the programs it ran in."""
    rows, final = summary["rows"], summary["final_eval"]
    cfg = summary["config"]  # the run's own (a --replot's flags may differ)
    # the checkpoints the run reached (a QUICK run ends before them)
    ck = [f"return_{c // 1000}k" for c in spec.checkpoints if c <= cfg["total_steps"]]
    modes = eval_modes(spec)
    expert = f"; experts start from {cfg['expert_init']}" if cfg.get("expert_init") else ""
    quick = " (QUICK)" if summary.get("quick") else ""
    command = summary.get("command", "python experiments/next_steps.py")
    header = [
        "variant",
        *(f"return at {c[7:]}" for c in ck),
        "final return",
        f"steps to {summary['threshold']:g}",
        *(f"best weights, {m.replace('_', ' ')}" for m in modes),
        "expert, best weights greedy",
        "expert eval, final",
        "expert accuracy, final",
        "dataset rows, final",
        "rows added",
    ]
    lines = [
        f"# The paper's next steps on {spec.title}: {cfg['n_seeds']} seeds x "
        f"{cfg['total_steps']:,} steps{quick}",
        "",
        f"total wall time: {summary['total_wall_time_s']:.0f} s",
        "",
        f"Demonstrations: {cfg['demos']}{expert} (`{command}`). Returns: mean ± "
        "standard error over seeds of the last-100-episode training return; threshold steps: "
        f"the mean over the seeds that reach a training return of {summary['threshold']:g}; best "
        f"weights: {N_FINAL_EVAL} fresh episodes of the best (seed, evaluation) weights, mean ± "
        "standard error over episodes.",
        "",
        _row(header),
        "|" + "---|" * (len(ck) + len(modes) + 8),
    ]
    for n in names:
        r = rows.get(n, {})
        expert_label = n.replace("ppo_", "", 1) if n != "ppo_static_bc" else None
        e = final.get(expert_label, {}) if expert_label else {}
        expert_greedy = fmt(mean_se(e["greedy"])) if "greedy" in e else "-"
        cells = [
            VARIANTS[n][0],
            *(fmt(r.get(k)) for k in ck),
            fmt(r.get("return_final")),
            _steps(r["steps_to_threshold"]),
            *(fmt(r.get(f"best_weights_{m}")) for m in modes),
            expert_greedy,
            fmt(r.get("expert_eval_final")),
            fmt(r.get("expert_accuracy_final")),
            fmt(r.get("dataset_final")),
            fmt(r.get("dataset_rows_added")),
        ]
        lines.append(_row(cells))
    lines += ["", "Programs:", ""]
    for shape, t in summary["timing"].items():
        lines.append(
            f"- {shape}: {', '.join(t['variants'])}: {t['wall_s']:.0f} s wall "
            f"(compile {t['compile_s'] or 0:.0f} s, {t['steps_per_s'] or 0:,.0f} env steps/s)"
        )
    lines += ["", "![curves](curves.png)", "", "![violins](violins.png)", ""]
    return "\n".join(lines)


def figures(spec, metrics, final, out, names) -> None:
    """curves.png (the paper's methods, then each next step beside PPO+DynamicBC; on
    CliffCircular a second row zooms on the returns near a full lap) and violins.png."""
    import matplotlib.pyplot as plt

    from synjax.plotting import plot_curves

    groups = [("the paper's methods", ("ppo_static_bc", "ppo_dynamic_bc"))] + [
        (f"next step {k}", ("ppo_dynamic_bc",) + v) for k, v in HOPES.items()
    ]
    zoom = (0.0, 21.0) if spec.env_id.startswith("CliffCircular") else None
    rows = 2 if zoom else 1
    size = (5 * len(groups), 4.2 * rows)
    fig, axes = plt.subplots(rows, len(groups), figsize=size, squeeze=False)
    for col, (title, members) in enumerate(groups):
        curves = {
            VARIANTS[n][0]: (metrics[n]["env_steps"][0], metrics[n]["mean_return"])
            for n in members
            if n in metrics
        }
        for row in range(rows):
            ax = axes[row][col]
            plot_curves(ax, curves, {})
            ylim = zoom if row == 1 else spec.ylim
            if ylim:
                ax.set_ylim(*ylim)
            ax.set_title(f"{spec.title}: {title}" + (" (zoom)" if row == 1 else ""), fontsize=9)
            ax.legend(fontsize=7, loc="lower right")
    for row in range(rows):
        axes[row][0].set_ylabel("mean episodic return (last 100 episodes)")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    labels = [n for n in names if n in final]
    fig, axes = plt.subplots(2, 1, figsize=(max(7, 1.4 * len(labels)), 7.5), sharex=True)
    for ax, mode in zip(axes, ("sampled", "greedy"), strict=True):
        ax.violinplot([final[n][mode] for n in labels], showmeans=True)
        ax.set_ylabel("episodic return")
        ax.set_title(f"best weights, {N_FINAL_EVAL} episodes, {mode} actions", fontsize=10)
    ticks = [VARIANTS[n][0] for n in labels]
    axes[1].set_xticks(range(1, len(labels) + 1), ticks, rotation=20, fontsize=7, ha="right")
    fig.tight_layout()
    fig.savefig(out / "violins.png", dpi=110)
    plt.close(fig)
