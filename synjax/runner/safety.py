"""Run safety: refuse a program that cannot fit in memory or an expert whose fit collapsed, and
name a seed gone non-finite. The checks: docs/configuration.md (safety), docs/bad_inputs.md.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np

from synjax.agents.config import TrainConfig
from synjax.runner.lanes import _Lanes


def _available_memory() -> int | None:
    """The devices' memory limits in bytes where they report one, else the host's; or None."""
    limits = [(d.memory_stats() or {}).get("bytes_limit") for d in jax.local_devices()]
    if all(limits):
        return int(sum(limits))
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(config: TrainConfig, lanes: _Lanes, carry_shapes: Any) -> None:
    """Refuse, before compiling, a program whose training state and one rollout's batch (kept
    about three times over while the epochs shuffle it) exceed the memory there is."""
    nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))  # noqa: E731
    carry = nbytes(carry_shapes)
    obs_bytes = nbytes(carry_shapes.ppo.obs) // max(lanes.n_padded * config.n_envs, 1)
    batch = lanes.n_padded * config.rollout_steps * (obs_bytes + 4 * 8) * 3
    need, have = carry + batch, _available_memory()
    if have is not None and need > have:
        raise ValueError(
            f"config.n_envs = {config.n_envs}, rollout_steps = {config.rollout_steps} over "
            f"{lanes.n_padded} lanes: the training state ({carry / 2**30:.1f} GiB) and one "
            f"rollout's batch (about {batch / 2**30:.1f} GiB) need more than the "
            f"{have / 2**30:.1f} GiB of memory here; use fewer envs, a shorter rollout or fewer seeds"
        )


class NonFiniteRun(ValueError):
    """A seed's parameters stopped being finite (`TrainConfig.on_nonfinite`)."""


# In this order, to say what went non-finite first.
_LOSSES = ("policy_loss", "value_loss", "action_loss", "entropy", "approx_kl")


def _newly_nonfinite(
    m: dict[str, np.ndarray], lanes: _Lanes, first_update: int, reported: set[int]
) -> list[str]:
    """One line per lane not yet in `reported` (updated) whose parameters went non-finite in
    this chunk's metrics `m` ((lanes, n) arrays); updates 1-based, as in metrics.csv."""
    flag = m.get("params_finite")
    if flag is None:
        return []
    lines = []
    for lane in np.flatnonzero((flag == 0).any(axis=1)):
        if lane in reported:
            continue
        reported.add(int(lane))
        u = int(np.flatnonzero(flag[lane] == 0)[0])
        i = max(i for i, start in enumerate(lanes.starts) if start <= lane)
        name = f" of {lanes.names[i]}" if len(lanes.names) > 1 else ""
        losses = [k for k in _LOSSES if k in m and not np.isfinite(m[k][lane, u])]
        what = (
            f"{', '.join(losses)} non-finite, then the parameters" if losses else "the parameters"
        )
        lines.append(
            f"seed {lane - lanes.starts[i]}{name} went non-finite at update "
            f"{first_update + u + 1}: {what}"
        )
    return lines


class WeakExpert(ValueError):
    """An initial expert fits its demonstrations no better than their majority action."""


def majority_accuracy(act: np.ndarray) -> float:
    """Accuracy on actions `act` ((T,) or (T, branches)) of always answering the most frequent
    action or each branch's most frequent choice (what a collapsed fit answers), the better."""
    a = np.asarray(act).reshape(len(act), -1)
    per_branch = np.array([np.bincount(a[:, j]).argmax() for j in range(a.shape[1])])
    _, counts = np.unique(a, axis=0, return_counts=True)
    return float(max(np.all(a == per_branch, axis=1).mean(), counts.max() / len(a)))


def weak_experts(accuracy: np.ndarray, lanes: _Lanes, act: np.ndarray) -> str | None:
    """A line naming every lane whose expert `accuracy` (NaN: no expert) is neither perfect nor
    a row better than `majority_accuracy(act)`; None when there are none."""
    base, rows = majority_accuracy(act), len(act)
    right = np.where(np.isfinite(accuracy), accuracy, 1.0) * rows
    not_better = right < base * rows + 0.5  # not one row more than the majority action
    weak = [lane for lane in range(lanes.n_real) if not_better[lane] and right[lane] < rows - 0.5]
    if not weak:
        return None
    names = []
    for lane in weak:
        i = max(i for i, start in enumerate(lanes.starts) if start <= lane)
        name = f" of {lanes.names[i]}" if len(lanes.names) > 1 else ""
        names.append(f"seed {lane - lanes.starts[i]}{name} ({accuracy[lane]:.3f})")
    return (
        f"the initial BC expert of {', '.join(names)} fits its {rows} demonstration rows no "
        f"better than always answering their majority action ({base:.3f}): a fit that "
        "collapsed (or too little training), and such an expert guides PPO nowhere"
    )
