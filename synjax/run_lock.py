"""Claiming a run directory (`RUN_DIR/.lock`, atomic), so that two runs never write into one;
a killed run's stale lock is taken over. The rules: docs/security.md ("Run directories").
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
    process_start: str | None  # as /proc gives it (None elsewhere)
    claimed_at: float  # time.time()

    def describe(self) -> str:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.claimed_at))
        return f"pid {self.pid} on {self.host}, since {when}"


def _stat_fields(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields from field 3 on, or None when unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()


def _process_start(pid: int) -> str | None:
    """Process `pid`'s start time (clock ticks since boot), or None when unknown."""
    fields = _stat_fields(pid)
    return None if fields is None else fields[19]  # field 22 of stat


def _ended(pid: int) -> bool:
    """Whether process `pid` is a zombie (`kill(pid, 0)` still finds it)."""
    fields = _stat_fields(pid)
    return fields is not None and fields[0] in ("Z", "X")  # field 3: the state


def _alive(owner: Owner) -> bool:
    """Whether the owner may still be running (True unless ruled out)."""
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
