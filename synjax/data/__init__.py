"""Demonstration data: the `.npz` format and loader, and the scripted CliffCircular demonstrator,
whose names load lazily (they import JAX), so that `from synjax.data import load_demonstrations`
stays light. Specification/details: docs/demonstrations.md
"""

import importlib

from synjax.data.demos import (
    REQUIRED_KEYS,
    DemoFormatError,
    Demonstrations,
    human_demonstration_ids,
    human_demonstrations_path,
    load_demonstrations,
    validate_arrays,
)

_DEMONSTRATOR_NAMES = (
    "DemonstratorConfig",
    "demonstrator_action",
    "generate_demonstrations",
    "cliff_episode_stats",
)

__all__ = [
    "human_demonstration_ids",
    "human_demonstrations_path",
    "REQUIRED_KEYS",
    "DemoFormatError",
    "Demonstrations",
    "load_demonstrations",
    "validate_arrays",
    *_DEMONSTRATOR_NAMES,
]


def __getattr__(name: str):
    if name in _DEMONSTRATOR_NAMES:
        return getattr(importlib.import_module("synjax.data.cliff_demonstrator"), name)
    raise AttributeError(f"module 'synjax.data' has no attribute {name!r}")
