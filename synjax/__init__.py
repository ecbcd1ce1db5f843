"""synjax: pure-JAX synergistic reinforcement and imitation learning (PPO + DynamicBC).

Importing `synjax` is light: the environments (and gymnax, which initialises the JAX backend)
load on first use of `synjax.make` or `synjax.envs`, so the CLI can pick the CPU device count.
`synjax.load_policy` (a trained policy as a jitted obs -> action function) is the runner's,
`synjax.runner.policies.load_policy`, loaded when first used: this facade sits below the
runner's layer, so it names it without importing it.
"""

import importlib

from synjax.registry import known_ids, make, register, registered_ids

__all__ = ["make", "register", "registered_ids", "known_ids"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name == "load_policy":
        return importlib.import_module("synjax.runner.policies").load_policy
    if name in ("envs", "agents", "data", "vision", "gymnasium"):
        return importlib.import_module(f"synjax.{name}")
    raise AttributeError(f"module 'synjax' has no attribute {name!r}")
