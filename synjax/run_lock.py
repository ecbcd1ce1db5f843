"""Claiming a run directory, so that two runs never write into one.

A run claims its directory when it starts by creating `RUN_DIR/.lock` atomically: the owner's
record (pid, host, the process's start time, when it claimed) is written to a private file
first and then hard-linked to `.lock`, which fails if the name exists, so the lock file is
always whole and exactly one claimant wins. A second run, or a `--resume` of the same
directory, finds the lock and stops at once with an error naming the directory and the owner.
The owner removes the lock when it ends, however it ends short of being killed.

A lock left by a killed run is *stale*, and is recognised and taken over: on the same host,
when no process has the recorded pid, it has ended but its parent has not reaped it yet (a
zombie), or another process has it (started at another time: the pid was reused). A lock from
another host cannot be checked from here and is treated as live; the message says to delete
the `.lock` file if that run is gone.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path

LOCK_NAME = ".lock"


class RunDirBusy(ValueError):
    """The run directory is claimed by a live run."""


@dataclass(frozen=True)
class Owner:
    """Who holds a run directory."""

    pid: int
    host: str
    process_start: str | None  # the process's start time as /proc gives it (None elsewhere)
    claimed_at: float  # time.time() of the claim

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.claimed_at))
        return f"pid {self.pid} on {self.host}, since {when}"


def _stat_fields(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields after the process name (field 3 on), or None when unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()


def _process_start(pid: int) -> str | None:
    """The kernel's start time of process `pid` (clock ticks since boot), or None when
    unknown (no /proc, or no such process)."""
    fields = _stat_fields(pid)
    return None if fields is None else fields[19]  # field 22 of stat


def _ended(pid: int) -> bool:
    """Whether process `pid` has ended but is not yet reaped (a zombie: it runs nothing, and
    `kill(pid, 0)` still finds it until its parent waits for it)."""
    fields = _stat_fields(pid)
    return fields is not None and fields[0] in ("Z", "X")  # field 3: the state


def _alive(owner: Owner) -> bool:
    """Whether the lock's owner may still be running (True whenever that cannot be ruled out)."""
    if owner.host != socket.gethostname():
        return True
    try:
        os.kill(owner.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of another user has that pid
        pass
    if _ended(owner.pid):
        return False
    start = _process_start(owner.pid)
    return owner.process_start is None or start is None or start == owner.process_start


def read_owner(run_dir: str | os.PathLike) -> Owner | None:
    """The recorded owner of `run_dir` (live or stale), or None when it is not claimed."""
    try:
        return Owner(**json.loads((Path(run_dir) / LOCK_NAME).read_text()))
    except FileNotFoundError:
        return None
    except (ValueError, TypeError) as e:  # not written by this module
        raise RunDirBusy(
            f"{Path(run_dir) / LOCK_NAME}: unreadable lock file ({e}); delete it "
            "if no run is using this directory"
        ) from e


def live_owner(run_dir: str | os.PathLike) -> Owner | None:
    """The owner of `run_dir` if it may still be running, else None."""
    owner = read_owner(run_dir)
    return owner if owner is not None and _alive(owner) else None


def require_free(run_dir: str | os.PathLike) -> None:
    """RunDirBusy when a live run holds `run_dir` (e.g. before deleting what is in it)."""
    owner = live_owner(run_dir)
    if owner is not None:
        raise _busy(Path(run_dir), owner)


def _busy(run_dir: Path, owner: Owner) -> RunDirBusy:
    return RunDirBusy(
        f"run directory {run_dir} is in use by another run ({owner.describe()}); wait for it to "
        f"end or stop it (if that run is gone, delete {run_dir / LOCK_NAME})"
    )


class RunDirLock:
    """`with RunDirLock(run_dir):` claims `run_dir` (made if missing) for the block."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        pid = os.getpid()
        self.owner = Owner(pid, socket.gethostname(), _process_start(pid), time.time())
        self.held = False

    def acquire(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.run_dir / f"{LOCK_NAME}.{self.owner.host}.{self.owner.pid}.tmp"
        tmp.write_text(json.dumps(asdict(self.owner)))
        try:
            for _ in range(3):  # a stale lock is removed, then the claim tried again
                try:
                    os.link(tmp, self.path)
                    self.held = True
                    return
                except FileExistsError:
                    owner = read_owner(self.run_dir)
                    if owner is not None and _alive(owner):
                        raise _busy(self.run_dir, owner) from None
                    if owner is not None:  # stale: its run was killed
                        self.path.unlink(missing_ok=True)
            raise RunDirBusy(f"run directory {self.run_dir}: could not claim {self.path}")
        finally:
            tmp.unlink(missing_ok=True)

    def release(self) -> None:
        if self.held:
            if read_owner(self.run_dir) == self.owner:
                self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunDirLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
