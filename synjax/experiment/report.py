"""An experiment's numbers (`summarise`) and its results.md (`markdown`)."""

from __future__ import annotations

import numpy as np

from synjax.experiment.spec import LABELS, N_FINAL_EVAL
from synjax.runner import mean_se


def value_at(metrics: dict, name: str, steps: int) -> np.ndarray:
    """Per-seed value of `name` at the last update at or before `steps` env steps."""
    x = metrics["env_steps"][0]
    i = int(np.searchsorted(x, steps, side="right")) - 1
    return metrics[name][:, max(i, 0)]


def w3_switched(results) -> dict[str, list[bool]]:
    """ppo_dynamic_bc run name -> per seed, whether its w3 switched (read off the final carry)."""
    return {
        n: np.asarray(r.carry.synergy.switched).tolist()
        for n, r in results.items()
        if r.config.grows_dataset
    }


def summarise(spec, results, final, switched):
    """The rows of results.md (method -> figure -> (mean, standard error) or count) and the
    final evaluations. `switched`: ppo_dynamic_bc run name -> per seed, whether w3 switched."""
    rows = {}
    for name, res in results.items():
        m = res.metrics
        row = {}
        if res.config.uses_ppo:
            for c in spec.checkpoints:
                row[f"return_{c // 1000}k"] = mean_se(value_at(m, "mean_return", c))
            row["return_final"] = mean_se(m["mean_return"][:, -1])
            after = m["env_steps"][0] > 10_000
            row["length_after_10k"] = mean_se(np.nanmean(m["mean_length"][:, after], axis=1))
            ev = m["eval_return"]
            ev = ev[:, ~np.all(np.isnan(ev), 0)]
            row["eval_during_training_final"] = mean_se(ev[:, -1]) if ev.shape[1] else None
        if res.config.uses_expert:
            ee = m["expert_eval_return"]
            cols = ~np.all(np.isnan(ee), 0)
            if not cols.any():  # no evaluation fell inside the run
                rows[name] = row
                continue
            row["expert_eval_first"] = mean_se(ee[:, cols][:, 0])
            row["expert_eval_final"] = mean_se(ee[:, cols][:, -1])
            acc = m["expert_accuracy"][:, cols]
            row["expert_accuracy_first"] = mean_se(acc[:, 0])
            row["expert_accuracy_final"] = mean_se(acc[:, -1])
            if res.config.grows_dataset:
                row["dataset_final"] = mean_se(m["dataset_size"][:, cols][:, -1])
                row["w3_switched_seeds"] = int(np.sum(switched[name]))
        rows[name] = row
    for label, f in final.items():
        for mode in [k for k in f if k.endswith(("sampled", "greedy"))]:
            rows.setdefault(label, {})[f"best_weights_{mode}"] = mean_se(f[mode])
            if spec.full_return is not None:
                full = np.asarray(f[mode]) >= spec.full_return - 1e-4
                rows[label][f"best_weights_{mode}_full"] = int(np.sum(full))
    return {"rows": rows, "final_eval": final}


def fmt(ms) -> str:
    """A (mean, standard error) pair as 'm ± se'; '-' for none."""
    if ms is None or ms[0] is None:
        return "-"
    m, se = ms
    return f"{m:.2f} ± {se:.2f}"


def eval_modes(spec) -> list[str]:
    """The best-weights evaluations a spec reports: sampled, greedy, and held-out where named."""
    held = ["heldout_sampled", "heldout_greedy"] if spec.heldout_env_id else []
    return ["sampled", "greedy", *held]


def _secs(v) -> str:
    return "not recorded" if v is None else f"{v:,.0f} s"


def _program_line(program: dict | None) -> str:
    """One sentence on the training program: lanes, devices, compile, throughput, wall."""
    if not program:
        return ""
    rate = program.get("steps_per_s")
    cache = program.get("compile_cache")
    return (
        f"Training: every method as lanes of one program ({program['lanes']} lanes on "
        f"{len(program['devices'])} device(s)), {_secs(program.get('wall_time_total_s'))} over "
        f"all sittings; compile {_secs(program.get('compile_s'))}"
        f"{' (compilation cache: ' + cache + ')' if cache else ''}; "
        f"{'-' if rate is None else f'{rate:,.0f}'} env steps/s over all lanes after compiling."
    )


def _pieces_line(summary: dict) -> str:
    """One sentence on the pieces a merged experiment was trained in ('' for one run)."""
    pieces = summary.get("pieces")
    if not pieces:
        return ""
    parts = [
        f"seeds {p['seeds']['offset']}-{p['seeds']['offset'] + p['seeds']['count'] - 1} "
        f"{_secs(p['total_wall_time_s'])}"
        for p in pieces
    ]
    return (
        f"Trained in {len(pieces)} pieces (`--seed-offset`, each one program of every method, "
        f"joined with `--merge`): {', '.join(parts)}."
    )


def _seeds_text(config) -> str:
    """'5 seeds', or for a piece of a sweep 'seeds 2-3 (2 seeds)'."""
    n = f"{config.n_seeds} seed{'s' if config.n_seeds > 1 else ''}"
    if not config.seed_offset:
        return n
    return f"seeds {config.seed_offset}-{config.seed_offset + config.n_seeds - 1} ({n})"


def markdown(spec, summary, base, args) -> str:
    """results.md: the methods' table and the experts' table of `summary` (`summarise`)."""
    rows = summary["rows"]
    demos = {
        "scripted": "scripted demonstrator",
        "human": "the paper's human demonstrations (shipped with synjax)",
    }.get(args.demos, args.demos)
    expert = (
        f" The expert starts from the weights in {args.expert_init} (not trained on the "
        "demonstrations, which still fill its dataset)."
        if args.expert_init
        else ""
    )
    ck = [f"return_{c // 1000}k" for c in spec.checkpoints]
    modes = eval_modes(spec)
    full = f"; full = return {spec.full_return:g}" if spec.full_return is not None else ""
    heldout = (
        f"; held-out: the same weights on {spec.heldout_env_id}." if spec.heldout_env_id else "."
    )
    lines = [
        f"# {spec.title}: {_seeds_text(base)} x {args.steps:,} steps{' (QUICK)' if args.quick else ''}",
        "",
        f"total wall time: {_secs(summary.get('total_wall_time_s'))}",
        "",
        f"Demonstrations: {demos}.{expert} {_program_line(summary.get('program'))}"
        f"{_pieces_line(summary)} Returns: mean ± standard error over seeds of the "
        f"last-100-episode training return. Best weights: the single best (seed, evaluation) "
        f"weights by their evaluation during training ({'greedy' if base.eval_greedy else 'sampled'}"
        f" actions, {base.n_eval_episodes} episodes), then {N_FINAL_EVAL} fresh episodes with "
        f"sampled and with greedy actions (mean ± standard error over episodes{full})" + heldout,
        "",
        "| method | "
        + " | ".join(f"return at {c // 1000}k" for c in spec.checkpoints)
        + " | final return | "
        + " | ".join(f"best weights, {m.replace('_', ' ')}" for m in modes)
        + " | mean length after 10k | paper |",
        "|" + "---|" * (len(ck) + len(modes) + 4),
    ]
    for name in LABELS:
        if name not in rows:
            continue
        r = rows[name]
        paper = spec.paper.get(name, {})
        ptxt = ", ".join(f"{k}: {v}" for k, v in paper.items()) or "-"
        ev = [
            f"{fmt(r.get(f'best_weights_{m}'))}"
            + (f" ({r[f'best_weights_{m}_full']} full)" if f"best_weights_{m}_full" in r else "")
            for m in modes
        ]
        lines.append(
            f"| {LABELS[name]} | "
            + " | ".join(fmt(r.get(k)) for k in ck)
            + f" | {fmt(r.get('return_final'))} | "
            + " | ".join(ev)
            + f" | {fmt(r.get('length_after_10k'))} | {ptxt} |"
        )
    lines += [
        "",
        "Expert (BC) figures:",
        "",
        "| run | expert eval, first | expert eval, final | accuracy first -> final | "
        "dataset rows (final) | seeds where w3 switched |",
        "|---|---|---|---|---|---|",
    ]
    for name in LABELS:
        r = rows.get(name, {})
        if "expert_eval_first" not in r:
            continue
        acc = f"{fmt(r['expert_accuracy_first'])} -> {fmt(r['expert_accuracy_final'])}"
        lines.append(
            f"| {LABELS[name]} | {fmt(r['expert_eval_first'])} | {fmt(r['expert_eval_final'])} | "
            f"{acc} | {fmt(r.get('dataset_final'))} | {r.get('w3_switched_seeds', '-')} |"
        )
    lines += ["", "![curves](curves.png)", "", "![violins](violins.png)", ""]
    return "\n".join(lines)
