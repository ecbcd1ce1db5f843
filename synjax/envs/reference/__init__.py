"""Plain NumPy reference implementations of the synjax environments (tests and benchmarks)."""

from synjax.envs.reference.cliff_circular_np import CliffCircularNP

__all__ = ["CliffCircularNP"]
