"""The NumPy reference CliffCircular (`synjax/envs/reference/cliff_circular_np.py`) as a
`gymnasium.Env`: the Gymnasium side of `train_throughput.py` (SB3) and `gymnasium_adapter.py`.

The reference is loaded from its file, so importing this module imports no jax (the SB3 venv of
`train_throughput.py` has none).

    env = make_cliff_gym()      # Discrete(5) actions, Box(0, 1, (25,), float32), TimeLimit 128
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ROOT = Path(__file__).resolve().parents[1]


def load_cliff_np() -> ModuleType:
    """The NumPy reference CliffCircular module, loaded from its file (no jax import)."""
    path = ROOT / "synjax" / "envs" / "reference" / "cliff_circular_np.py"
    spec = importlib.util.spec_from_file_location("_cliff_circular_np", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_REF = load_cliff_np()


class CliffCircularGym(gym.Env):
    """CliffCircular (NumPy reference): Discrete(5) actions, the 5 x 5 cliff window as float32
    (25,); one Python env stepped at a time."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.env = _REF.CliffCircularNP()
        self.action_space = spaces.Discrete(5)
        self.observation_space = spaces.Box(0.0, 1.0, (25,), np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return self.env.reset(self.np_random).astype(np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        return obs.astype(np.float32), reward, terminated, truncated, info


def make_cliff_gym() -> gym.Env:
    """`CliffCircularGym` under Gymnasium's `TimeLimit` (the reference's 128 steps)."""
    return gym.wrappers.TimeLimit(CliffCircularGym(), max_episode_steps=_REF.MAX_STEPS)
