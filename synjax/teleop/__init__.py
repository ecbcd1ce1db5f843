"""`python -m synjax.teleop`: record human demonstrations at the keyboard, in a local web page.

    python -m synjax.teleop --env River-v0 --out demos.npz            # [--river-path F] [--img-size 128]
    python -m synjax.teleop --env CliffCircular-v0 --out cliff.npz
    python -m synjax.train --env-id River-v0 --demos demos.npz        # train on them, any obs mode

The server (127.0.0.1, `--port`, default 8765; `--port 0` picks a free one) prints its address,
`http://127.0.0.1:PORT/?token=...`: the token is this run's secret, without which the API
refuses every request (as it refuses other Hosts and origins: docs/security.md). The page
shows what the agent sees (the camera frame; CliffCircular's 5 x 5 window and its grid), a map
with the drone's position and heading, the step's reward, the episode's return, the visited
share of the track, why the last episode ended, and the recording's counters.

Keys: River, the reference's four pairs, one per action branch: W/S altitude (up/down),
A/D yaw (left/right), I/K forward/back, J/L left/right; keys held together form one
MultiDiscrete action. CliffCircular: the arrow keys, space for no move. One step per key press;
auto-repeat of a held key is ignored (the page says so). R: a new start.

Recording (the reference's protocol, `synjax.teleop.session`): trajectories of `--traj-len`
steps (50 for River; whole episodes for CliffCircular) from random resets, idle steps not
saved, failed trajectories discarded unless `--keep-failed` (or the page's box); the file is
written in the project's demonstration format, with the env states, atomically after every
trajectory. Python API without HTTP: `TeleopEngine`, `TeleopSession`.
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
    """The command line (see the module docstring); returns the exit status."""
    from synjax.teleop.cli import main as cli_main

    return cli_main(argv)
