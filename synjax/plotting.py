"""Figures: training curves (mean over seeds, standard error shaded) and violins."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def mean_and_stderr(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error over axis 0 (seeds), ignoring NaN."""
    n = np.sum(~np.isnan(values), axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(values, axis=0)
        se = (
            np.nanstd(values, axis=0, ddof=1) / np.sqrt(np.maximum(n, 1))
            if values.shape[0] > 1
            else np.zeros_like(mean)
        )
    return mean, np.nan_to_num(se)


def _eval_points(metrics, name):
    v = metrics[name]
    cols = ~np.all(np.isnan(v), axis=0)
    return metrics["env_steps"][0][cols], v[:, cols]


def plot_curves(
    ax, curves: dict[str, tuple[np.ndarray, np.ndarray]], hlines: dict[str, float] | None = None
):
    """Draw `{label: (x (n,), y (seeds, n))}` as mean lines with standard-error bands."""
    for label, (x, y) in curves.items():
        mean, se = mean_and_stderr(y)
        (line,) = ax.plot(x, mean, label=label, marker="o" if len(x) <= 30 else None, ms=3)
        ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25)
    for label, yv in (hlines or {}).items():
        ax.axhline(yv, ls="--", color="k", lw=1, label=label)
    ax.set_xlabel("environment steps")
    ax.grid(alpha=0.3)


def plot_training_curves(metrics: dict[str, np.ndarray], path: str | os.PathLike, title: str = ""):
    """curves.png of one run: training return (last-100 mean) and, if any, evaluation returns."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    x = metrics["env_steps"][0]
    curves = {}
    if not np.all(np.isnan(metrics["mean_return"])):
        curves["training return (last 100 episodes)"] = (x, metrics["mean_return"])
    for name, label in (
        ("eval_return", "agent evaluation"),
        ("expert_eval_return", "expert evaluation"),
    ):
        if name in metrics and not np.all(np.isnan(metrics[name])):
            curves[label] = _eval_points(metrics, name)
    plot_curves(ax, curves)
    n = metrics["mean_return"].shape[0]
    ax.set_ylabel("episodic return")
    ax.set_title(f"{title} (mean of {n} seed{'s' * (n > 1)}, standard error shaded)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
