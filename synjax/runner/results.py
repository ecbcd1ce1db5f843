"""What a run and a sweep return: host numpy metrics, the final carry and the summary; apart from
the loop, so that readers of results need nothing of the training machinery.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from synjax.agents.config import TrainConfig
from synjax.agents.trainer import TrainCarry


@dataclass
class RunResult:
    """What a finished run returns (host numpy arrays)."""

    run_dir: Path | None
    config: TrainConfig
    metrics: dict[str, np.ndarray]  # (n_seeds, n_updates) per metric
    carry: TrainCarry  # leading seed axis
    summary: dict[str, Any]


@dataclass
class SweepResult:
    """One `RunResult` per configuration, and the program's summary (times, throughput, devices)."""

    run_dir: Path | None
    runs: dict[str, RunResult]
    summary: dict[str, Any]
