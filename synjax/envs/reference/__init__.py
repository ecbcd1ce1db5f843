"""Plain NumPy reference implementations of the synjax environments (tests and benchmarks)."""

from synjax.envs.reference.cliff_circular_np import CliffCircularNP
from synjax.envs.reference.river_np import RiverNP

__all__ = ["CliffCircularNP", "RiverNP"]
