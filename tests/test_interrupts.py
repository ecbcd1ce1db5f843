"""Interrupted runs resume as if never interrupted: Ctrl-C and SIGTERM stop at a checkpoint in
one line, SIGKILL at any moment leaves what a resume continues exactly, and a killed run's lock
is taken over at once (its process may not be reaped yet)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from small_run import LONGER_UPDATES, STEP

from synjax.run_lock import LOCK_NAME, RunDirLock, _process_start, read_owner

# tests/small_run.py's TINY run, longer: the program of test_run_safety.py's longer run.
UPDATES = LONGER_UPDATES
ARGS = [
    "--no-progress",
    "--method",
    "ppo",
    "--n-seeds",
    "2",
    "--total-steps",
    str(UPDATES * STEP),
    "--n-envs",
    "8",
    "--rollout-steps",
    str(STEP),
    "--minibatch-size",
    "128",
    "--update-epochs",
    "2",
    "--eval-interval",
    "0",
    "--chunk-updates",
    "2",
    "--devices",
    "1",
]
ROWS = 2 * UPDATES  # metrics.csv rows of the whole run (2 seeds)


def _cli(*args: str) -> subprocess.Popen:
    """The CLI in a new process (the test session's compilation cache and XLA flags: it loads
    the programs this process compiled)."""
    return subprocess.Popen(
        [sys.executable, "-m", "synjax.train", *args],
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _rows(path: Path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 1)
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    """The run the CLI's flags give, trained here without a stop."""
    from synjax.train import main

    d = tmp_path_factory.mktemp("interrupts") / "whole"
    assert main([*ARGS, "--run-dir", str(d)]) == 0
    return d


def _interrupt_and_resume(run_dir: Path, sig: int, at_rows: int, whole: Path) -> str:
    """Start the run, send `sig` once metrics.csv has `at_rows` rows, resume it at once (the
    CLI's `main` in this process, sparing a second interpreter's imports); the resumed
    metrics.csv must be the uninterrupted run's. Returns the stopped run's stderr."""
    from synjax.train import main

    proc = _cli(*ARGS, "--run-dir", str(run_dir))
    deadline = time.time() + 300
    while _rows(run_dir / "metrics.csv") < at_rows and proc.poll() is None:
        assert time.time() < deadline, "the run never reached the row count"
        time.sleep(0.002)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert main(["--resume", str(run_dir)]) == 0, f"signal {sig} at {at_rows} rows: {err}"
    assert (run_dir / "metrics.csv").read_text() == (whole / "metrics.csv").read_text(), (
        sig,
        at_rows,
    )
    assert not (run_dir / LOCK_NAME).exists()
    return err


def test_ctrl_c_stops_at_a_checkpoint_in_one_line(uninterrupted, tmp_path):
    # On a loaded machine the run may finish before the signal lands (empty stderr): then try
    # again earlier in the run (still after its first checkpoint, at 4 rows).
    for at_rows in (9, 6, 5):
        run_dir = tmp_path / f"run{at_rows}"
        err = _interrupt_and_resume(run_dir, signal.SIGINT, at_rows, uninterrupted)
        if err:
            break
    else:
        pytest.skip("the run finished before each signal landed (a loaded machine)")
    assert "checkpoint after " in err, err
    kept = int(err.split("checkpoint after ")[1].split(" ")[0])
    assert err == (
        f"interrupted: {run_dir} is as at its checkpoint after {kept} of {UPDATES} updates; "
        f"--resume {run_dir} continues it exactly\n"
    )


@pytest.mark.slow  # the random moments below start at the end too; the zombie lock test is fast
def test_sigkill_as_the_run_finishes_leaves_nothing_in_the_way(uninterrupted, tmp_path):
    """Killed as its last rows are written (its lock not yet released), the run resumes at once."""
    _interrupt_and_resume(tmp_path / "run", signal.SIGKILL, ROWS, uninterrupted)


@pytest.mark.slow  # 15 runs and their resumes, about 5 minutes
@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=lambda s: s.name
)
def test_interrupted_at_random_moments_the_resume_is_exact(uninterrupted, tmp_path, sig):
    rng = random.Random(sig)
    for k in range(5):
        at = ROWS if k == 0 else rng.randint(1, ROWS)  # the end, then anywhere (mid-checkpoint too)
        _interrupt_and_resume(tmp_path / f"run{k}", sig, at, uninterrupted)


def test_a_run_stopped_before_its_first_checkpoint_resumes_from_the_start(
    uninterrupted, tmp_path, capsys
):
    """No checkpoint yet (killed mid-way through its first chunk, a metrics.csv line cut short):
    --resume trains it from the start, saying so."""
    from synjax.train import main

    d = tmp_path / "run"
    d.mkdir()
    shutil.copy(uninterrupted / "config.json", d / "config.json")
    lines = (uninterrupted / "metrics.csv").read_text().splitlines(keepends=True)
    (d / "metrics.csv").write_text("".join(lines[:2]) + lines[2][:7])
    capsys.readouterr()
    assert main(["--resume", str(d)]) == 0
    err = capsys.readouterr().err
    assert (
        f"warning: {d}: no checkpoint yet (the run stopped before its first); training it from the start"
        in err
    )
    assert (d / "metrics.csv").read_text() == (uninterrupted / "metrics.csv").read_text()


def test_the_lock_of_a_killed_run_not_yet_reaped_is_stale(tmp_path):
    """A killed process stays a zombie until its parent waits for it; kill(pid, 0) still finds
    it, but it runs nothing: its lock is taken over."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    start = _process_start(child.pid)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / LOCK_NAME).write_text(
        json.dumps(
            {
                "pid": child.pid,
                "host": socket.gethostname(),
                "process_start": start,
                "claimed_at": time.time(),
            }
        )
    )
    child.kill()
    deadline = time.time() + 10
    while Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
        assert time.time() < deadline
        time.sleep(0.01)
    os.kill(child.pid, 0)  # still there, as a zombie
    with RunDirLock(run_dir) as lock:
        assert read_owner(run_dir) == lock.owner
    child.wait()
