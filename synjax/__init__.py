"""synjax: pure-JAX synergistic reinforcement and imitation learning (PPO + DynamicBC)."""

from synjax import envs as envs  # registers the synjax environments
from synjax.registry import make, register, registered_ids

__all__ = ["make", "register", "registered_ids", "envs"]
__version__ = "0.1.0"
