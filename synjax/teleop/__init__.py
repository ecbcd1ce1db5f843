"""`python -m synjax.teleop`: record human demonstrations at the keyboard in a local web page
(`--env River-v0 --out demos.npz`); `TeleopEngine` and `TeleopSession` do it without HTTP.

Specification/details: docs/demonstrations.md#recording-your-own-demonstrations
"""

from synjax.teleop.session import (
    CLIFF_KEYS,
    RIVER_BRANCHES,
    ActionError,
    TeleopEngine,
    TeleopError,
    TeleopSession,
    parse_action,
)

__all__ = [
    "CLIFF_KEYS",
    "RIVER_BRANCHES",
    "ActionError",
    "TeleopEngine",
    "TeleopError",
    "TeleopSession",
    "main",
    "parse_action",
]


def main(argv: list[str] | None = None) -> int:
    """The command line (`synjax.teleop.cli`); returns the exit status."""
    from synjax.teleop.cli import main as cli_main

    return cli_main(argv)
