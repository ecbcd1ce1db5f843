"""Demonstration data: the `.npz` format and loader, and the scripted CliffCircular demonstrator.

See `synjax.data.demos` for the file format and `synjax.data.cliff_demonstrator` for the
scripted expert.
"""

from synjax.data.demos import (
    REQUIRED_KEYS,
    DemoFormatError,
    Demonstrations,
    load_demonstrations,
    validate_arrays,
)

__all__ = [
    "REQUIRED_KEYS",
    "DemoFormatError",
    "Demonstrations",
    "load_demonstrations",
    "validate_arrays",
]
