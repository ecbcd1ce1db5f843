"""Agents: networks, PPO, the BC expert and the PPO+BC synergy trainer."""

from synjax.agents.config import (
    PRESETS,
    AlgorithmConfig,
    ClusterConfig,
    Hyperparams,
    RunConfig,
    TrainConfig,
    validate,
)
from synjax.agents.lanes import stack_hyperparams
from synjax.agents.trainer import Trainer, make_train

__all__ = [
    "PRESETS",
    "AlgorithmConfig",
    "ClusterConfig",
    "Hyperparams",
    "RunConfig",
    "TrainConfig",
    "Trainer",
    "make_train",
    "stack_hyperparams",
    "validate",
]
