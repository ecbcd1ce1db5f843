"""The command line of `python -m synjax.teleop`. Every bad input is one line and exit 2
before anything is recorded: the options, the env (a broken `--river-path`), the port, then the
slow part (the compile), the output file; only then is the address, with its token, printed.

Specification/details: docs/demonstrations.md#recording-your-own-demonstrations
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import signal
import sys
from collections.abc import Iterable
from pathlib import Path

from synjax.registry import parse_env_options

HOST = "127.0.0.1"
DEFAULT_PORT = 8765
RIVER_TRAJ_LEN = 50  # the paper's river demonstrations: 50 trajectories of 50 steps
# The page shows the camera frame at 400 x 400 CSS pixels, so a larger frame adds little to see,
# while the render's memory grows with the side's square (100000 would take about 75 GiB).
MAX_IMG_SIZE = 512


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m synjax.teleop",
        description="Record demonstrations at the keyboard in a local web page (127.0.0.1).",
    )
    ap.add_argument(
        "--env",
        default="River-v0",
        help="River-v0, River-heldout-v0, River-file-v0, River-procgen-v0 or CliffCircular-v0",
    )
    ap.add_argument("--river-path", default=None, help="a river file (our JSON or a Unity export)")
    ap.add_argument(
        "--river",
        default=None,
        metavar="I",
        help="River-procgen-v0: fly river I of the bank (0 .. n_rivers - 1), alone",
    )
    ap.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="options for synjax.make (VALUE read as JSON), e.g. River-procgen-v0's "
        "river_seed=S split=test n_rivers=N",
    )
    ap.add_argument(
        "--img-size",
        type=int,
        default=128,
        help=f"camera frame side (River), 8 to {MAX_IMG_SIZE} pixels",
    )
    ap.add_argument(
        "--out",
        required=True,
        help="the demonstration .npz written after every trajectory (continued if it "
        "holds a recording of the same env)",
    )
    ap.add_argument(
        "--traj-len",
        type=int,
        default=None,
        help=f"recorded steps per trajectory (default {RIVER_TRAJ_LEN} for River; "
        "0 = whole episodes, the default for CliffCircular)",
    )
    ap.add_argument(
        "--keep-failed",
        action="store_true",
        help="keep trajectories a failure ended (default: discard them; the page "
        "has a box for it too)",
    )
    ap.add_argument("--seed", type=int, default=None, help="seed of the random resets")
    ap.add_argument("--max-steps", type=int, default=None, help="the env's time limit")
    ap.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"port on {HOST} (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    ap.add_argument("--verbose", action="store_true", help="log every request")
    return ap


def read_address(lines: Iterable[str]) -> str | None:
    """The page's address with its token from the server's output (e.g. a subprocess's stdout),
    read up to the line that announces it; None when the output ends first."""
    for line in lines:
        m = re.search(rf"http://{re.escape(HOST)}:\d+/\?token=[A-Za-z0-9_-]+", line)
        if m:
            return m.group(0)
    return None


def _out_problem(out: Path) -> str | None:
    """Why the recording (and its lock file beside it) cannot be written at `out`, or None."""
    folder = out.parent
    if out.is_dir():
        return "is a directory: expected the path of a .npz file"
    if not folder.exists():
        return f"the directory {folder} does not exist: create it first, or choose another --out"
    if not folder.is_dir():
        return f"{folder} is not a directory: expected the path of a .npz file in one"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"cannot write in the directory {folder} (permission denied): choose another --out"
    return None


def _stop(signum: int, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM ends the server as Ctrl-C does


def main(argv: list[str] | None = None) -> int:
    """Run the teleop server until Ctrl-C or SIGTERM; 0, or 2 with one line on stderr."""
    a = _parser().parse_args(argv)

    def fail(message: str) -> int:
        print(f"error: {message}", file=sys.stderr)
        return 2

    if not 0 <= a.port <= 65535:
        return fail(f"--port {a.port}: expected 0 to 65535")
    if not 8 <= a.img_size <= MAX_IMG_SIZE:
        return fail(
            f"--img-size {a.img_size}: expected 8 to {MAX_IMG_SIZE} pixels (the page shows the "
            "frame at 400 x 400; the render's memory grows with the square of the side)"
        )
    if a.traj_len is not None and a.traj_len < 0:
        return fail(f"--traj-len {a.traj_len}: expected a number of steps (0 = whole episodes)")
    problem = _out_problem(Path(a.out))
    if problem:
        return fail(f"--out {a.out}: {problem}")
    from synjax.teleop.server import TeleopServer
    from synjax.teleop.session import TeleopEngine, TeleopSession, make_teleop_env

    try:
        options = dict(
            river_path=a.river_path,
            img_size=a.img_size,
            max_steps=a.max_steps,
            env_kwargs=parse_env_options(a.env_kwargs, "--env-kwargs item"),
            river=a.river,
        )
        kind, _ = make_teleop_env(a.env, **options)
    except ValueError as e:  # RiverFileError, TeleopError, bad env parameters
        return fail(str(e))
    traj_len = a.traj_len if a.traj_len is not None else (RIVER_TRAJ_LEN if kind == "river" else 0)
    try:
        server = TeleopServer(a.port, HOST, verbose=a.verbose)
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            return fail(
                f"port {a.port} on {HOST} is in use (another teleop server?); nothing "
                "was recorded or changed: choose another --port, or --port 0 for a free one"
            )
        return fail(f"cannot listen on {HOST}:{a.port}: {e}")
    session = None
    try:
        print(f"teleop: preparing {a.env} (the env and its compiled programs) ...", flush=True)
        engine = TeleopEngine(a.env, **options)
        try:
            session = TeleopSession(
                engine, a.out, traj_len=traj_len or None, keep_failed=a.keep_failed, seed=a.seed
            )
        except ValueError as e:  # TeleopError, DemoFormatError of an existing --out
            return fail(str(e))
        server.session = session
        signal.signal(signal.SIGTERM, _stop)
        what = f"trajectories of {traj_len} steps" if traj_len else "whole episodes"
        print(
            f"teleop: {engine.title} at {server.url} ({what}, recording to {a.out}, seed "
            f"{session.seed}; Ctrl-C to stop)",
            flush=True,
        )
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        if session is not None:
            session.close()
            total = session.base_trajectories + session.recorded
            print(
                f"teleop: stopped; trajectories recorded in this session: {session.recorded}, "
                f"in {a.out}: {total}",
                flush=True,
            )
    return 0
