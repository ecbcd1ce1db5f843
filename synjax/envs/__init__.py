"""synjax environments (gymnax 1.0 API); `synjax.make` builds them by id (`synjax.registry`)."""

from synjax.envs import cliff_circular as cliff_circular
from synjax.envs import river as river
from synjax.envs.spaces import MultiDiscrete

__all__ = ["MultiDiscrete", "cliff_circular", "river"]
