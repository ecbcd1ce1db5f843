"""The few lines a person reads at the end of a run. `METHOD_NAMES` and `mean_se` serve the
experiments' tables too, so that they name and aggregate runs the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from synjax.registry import env_row
from synjax.runner.results import RunResult

METHOD_NAMES = {
    "ppo": "PPO",
    "static_bc": "BC (static expert)",
    "ppo_static_bc": "PPO+StaticBC",
    "ppo_dynamic_bc": "PPO+DynamicBC",
}


def mean_se(values: Any) -> tuple[float | None, float | None]:
    """Mean and standard error of the mean of the non-NaN `values` (0 for a single value;
    `(None, None)` when there are none)."""
    v = np.asarray(values, float)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def run_report(result: RunResult) -> str:
    """Returns per seed and mean ± standard error (rounded; `summary.json` keeps full precision),
    what a return is out of, wall time, throughput and where the curves are."""
    c, s = result.config, result.summary
    scale = env_row(c.env_id).return_scale
    demos = ""
    if c.uses_expert:
        path = c.demos_path()
        if path is None:
            demos = ", scripted demonstrations"
        elif c.demos in ("auto", "human"):  # the shipped file (TrainConfig.demos_path)
            demos = ", the paper's human demonstrations"
        else:
            demos = f", demonstrations {path}"
    steps = s["env_steps_per_seed"]
    lines = [
        f"{METHOD_NAMES.get(c.method, c.method)} on {c.env_id}: {c.n_seeds} seed(s) x "
        f"{steps:,} env steps{demos}"
    ]
    rows = [
        ("training return, last 100 episodes", "mean_return_last100"),
        (
            f"evaluation, final ({'greedy' if c.eval_greedy else 'sampled'}, {c.n_eval_episodes} episodes)",
            "final_eval_return",
        ),
        ("evaluation, best during training", "best_eval_return"),
        ("expert evaluation, final", "final_expert_eval_return"),
    ]
    width = max(len(r[0]) for r in rows)
    header = " " * width + "  " + "".join(f"{'seed ' + str(i):>8}" for i in range(c.n_seeds))
    lines.append(header + f"  {'mean ± s.e.':>14}")
    for label, key in rows:
        v = [x[key] for x in s["seeds"]]
        if all(x is None for x in v):
            continue
        vals = np.array([np.nan if x is None else x for x in v], float)
        cells = "".join(f"{'-':>8}" if np.isnan(x) else f"{x:>8.1f}" for x in vals)
        mean, se = mean_se(vals)
        lines.append(f"{label:<{width}}  {cells}  {f'{mean:.2f} ± {se:.2f}':>14}")
    if scale:
        lines.append(f"({scale})")
    wall = s.get("wall_time_total_s") or s.get("wall_time_s")
    timing = f"wall time {wall:.0f} s" if wall is not None else "wall time not recorded"
    if s.get("compile_s"):
        timing += f" (compile {s['compile_s']:.0f} s)"
    if s.get("steps_per_s"):
        timing += (
            f"; {s['steps_per_s']:,.0f} env steps/s over all seeds after compiling, "
            f"{len(s['devices'])} device(s)"
        )
    lines.append(timing)
    if result.run_dir is not None:
        lines.append(f"curves: {result.run_dir / 'curves.png'}")
    return "\n".join(lines)
