"""Nothing lost, nothing silent: run-directory claims, what a resume may change, and falling
back past a checkpoint that does not restore."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from synjax.agents.config import TrainConfig
from synjax.run_lock import (
    LOCK_NAME,
    RunDirBusy,
    RunDirLock,
    _process_start,
    read_owner,
    require_free,
)
from synjax.runner import run
from synjax.train import main as train_main

# PPO alone (the smallest program: run-directory mechanics do not depend on the method), 4
# updates of 256 steps, 2 seeds, checkpoints after updates 2 and 4.
TINY = dict(method="ppo", total_steps=1024, n_seeds=2, n_envs=8, rollout_steps=256,
            minibatch_size=128, update_epochs=2, eval_interval=0, chunk_updates=2, progress=False,
            devices=1)  # fmt: skip
STEP = 256  # env steps per update
CLI_ARGS = ["--no-progress", "--method", "ppo", "--n-seeds", "2", "--total-steps", "1024",
            "--n-envs", "8", "--rollout-steps", "256", "--minibatch-size", "128",
            "--update-epochs", "2", "--eval-interval", "0", "--chunk-updates", "2",
            "--devices", "1"]  # fmt: skip
CLI = [sys.executable, "-m", "synjax.train", *CLI_ARGS]


@pytest.fixture
def cli(capsys):
    """The CLI's `main` in this process (one CPU device, as `--devices 1` asks): its exit code
    and stderr, without a new interpreter's imports (seconds per call)."""

    def call(*args: str) -> subprocess.CompletedProcess:
        capsys.readouterr()
        rc = train_main([*CLI_ARGS, *args])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)

    return call


# --- the lock ------------------------------------------------------------------------------
def test_a_live_claim_stops_a_second_one_naming_the_owner(tmp_path):
    with RunDirLock(tmp_path / "run") as first:
        with pytest.raises(RunDirBusy, match=rf"run directory .*run is in use by another run \(pid {os.getpid()} on "):
            RunDirLock(tmp_path / "run").acquire()
        with pytest.raises(RunDirBusy):
            require_free(tmp_path / "run")
        assert read_owner(tmp_path / "run") == first.owner
    assert not (tmp_path / "run" / LOCK_NAME).exists()  # released
    require_free(tmp_path / "run")


def _write_lock(run_dir: Path, **owner) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    base = {"pid": os.getpid(), "host": socket.gethostname(), "process_start": _process_start(os.getpid()),
            "claimed_at": time.time()}  # fmt: skip
    (run_dir / LOCK_NAME).write_text(json.dumps({**base, **owner}))


def test_stale_locks_are_taken_over_and_foreign_ones_are_not(tmp_path):
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)  # fmt: skip
    _write_lock(tmp_path / "dead", pid=int(ended.stdout))  # a run that was killed
    with RunDirLock(tmp_path / "dead") as lock:
        assert read_owner(tmp_path / "dead") == lock.owner
    if _process_start(os.getpid()) is not None:  # this pid, but another process's start: reused
        _write_lock(tmp_path / "reused", process_start="1")
        with RunDirLock(tmp_path / "reused"):
            pass
    _write_lock(tmp_path / "remote", host="some-other-host")  # cannot be checked from here
    with pytest.raises(RunDirBusy, match=r"some-other-host.*delete .*\.lock"):
        RunDirLock(tmp_path / "remote").acquire()


def test_two_runs_on_one_directory_the_second_stops_at_once(tmp_path, cli):
    """A long first run (a process beside this one) claims the directory; a second run and a
    --resume of it (here, in this process) stop at once, naming the owner; the first run's files
    stay its own. Killed (SIGKILL: no cleanup), it leaves a stale lock that the next claim takes
    over."""
    run_dir = tmp_path / "twin"
    log = open(tmp_path / "first.log", "w")  # noqa: SIM115 (closed below)
    first = subprocess.Popen([*CLI, "--total-steps", str(1600 * STEP), "--run-dir", str(run_dir)],
                             stdout=log, stderr=subprocess.STDOUT,
                             env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"})  # fmt: skip
    try:
        deadline = time.time() + 180
        while not ((run_dir / LOCK_NAME).exists() and (run_dir / "config.json").exists()):
            assert first.poll() is None and time.time() < deadline, (tmp_path / "first.log").read_text()
            time.sleep(0.1)
        second = cli("--seed", "1", "--run-dir", str(run_dir))
        resumed = cli("--resume", str(run_dir))
        assert first.poll() is None, "the first run ended before the check"
        for out in (second, resumed):
            assert out.returncode == 2, out.stderr
            assert f"run directory {run_dir} is in use by another run (pid {first.pid} on " in out.stderr
    finally:
        first.kill()
        first.wait(timeout=60)
        log.close()
    config = json.loads((run_dir / "config.json").read_text())
    assert config["seed"] == 0 and config["total_steps"] == 1600 * STEP  # the first run's
    if (run_dir / "metrics.csv").exists():  # each (seed, update) once: nothing mixed in
        rows = [tuple(r.split(",")[:2]) for r in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
        assert len(rows) == len(set(rows))
    assert read_owner(run_dir).pid == first.pid  # left behind by the kill: stale
    with RunDirLock(run_dir) as lock:
        assert read_owner(run_dir) == lock.owner


# --- resume: what may change -----------------------------------------------------------------
@pytest.fixture(scope="module")
def four_updates(tmp_path_factory):
    """A finished 4-update run and an uninterrupted 8-update one of the same config."""
    root = tmp_path_factory.mktemp("resume")
    config = TrainConfig(**TINY)
    four = run(config.replace(run_dir=str(root / "four")))
    eight = run(config.replace(total_steps=8 * STEP, run_dir=str(root / "eight")), write=False)
    return root, four, eight


def test_resume_rejects_changed_flags_naming_them(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    for flags, name in ((["--lr", "0.01"], "--lr"), (["--run-dir", str(tmp_path / "elsewhere")], "--run-dir"),
                        (["--no-dedup"], "--dedup")):  # fmt: skip
        out = cli("--resume", str(root / "four"), *flags)
        assert out.returncode == 2, out.stderr
        assert f"error: {name} " in out.stderr and "a resumed run keeps its configuration" in out.stderr
        assert out.stderr.count("\n") == 1  # one line, no traceback
    assert not (tmp_path / "elsewhere").exists()


def test_extending_a_finished_run_equals_the_longer_run(four_updates):
    root, four, eight = four_updates
    longer = run(resume=root / "four", changes={"total_steps": 8 * STEP})
    assert json.loads((root / "four" / "config.json").read_text())["total_steps"] == 8 * STEP
    for k, v in eight.metrics.items():
        np.testing.assert_array_equal(longer.metrics[k], v, err_msg=k)
    np.testing.assert_array_equal(four.metrics["mean_return"], eight.metrics["mean_return"][:, :4])


def test_resume_revalidates_a_hand_edited_config(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    broken = tmp_path / "broken"
    broken.mkdir()
    config = json.loads((root / "four" / "config.json").read_text())
    (broken / "config.json").write_text(json.dumps({**config, "minibatch_size": 100}))
    out = cli("--resume", str(broken))
    assert out.returncode == 2
    assert "config.json: config.minibatch_size = 100: expected a divisor of rollout_steps" in out.stderr
    out = cli("--resume", str(tmp_path / "nothing-here"))
    assert out.returncode == 2 and out.stderr.strip().endswith("not a run directory to resume (no config.json)")
    assert out.stderr.count("\n") == 1


# --- a checkpoint that does not restore -----------------------------------------------------
def _corrupt(step_dir: Path) -> None:
    """Truncate every data file of a checkpoint to nothing (metadata files stay readable)."""
    hit = 0
    for p in step_dir.rglob("*"):
        if p.is_file() and "metadata" not in p.name and p.stat().st_size > 0:
            p.write_bytes(b"")
            hit += 1
    assert hit, f"nothing to corrupt in {step_dir}"


def test_resume_falls_back_past_a_corrupt_latest_checkpoint(four_updates, tmp_path, cli):
    root, four, _ = four_updates
    config = TrainConfig(**TINY)
    run_dir = tmp_path / "run"
    run(config.replace(total_steps=3 * STEP, run_dir=str(run_dir)))  # checkpoints after 2 and 3
    _corrupt(run_dir / "checkpoints" / "3")
    out = cli("--resume", str(run_dir), "--total-steps", str(4 * STEP))
    assert out.returncode == 0, out.stderr
    warning = [x for x in out.stderr.splitlines() if "does not restore" in x]
    assert len(warning) == 1 and "the checkpoint after 3 updates does not restore" in warning[0]
    from synjax.runner import read_metrics_csv

    got = read_metrics_csv(run_dir / "metrics.csv")
    for k, v in four.metrics.items():  # updates 3 and 4 trained again from the checkpoint at 2
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    kept = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert kept == [2, 4]  # the corrupt one deleted, then one chunk of 2 updates
    for step in kept:
        _corrupt(run_dir / "checkpoints" / str(step))
    out = cli("--resume", str(run_dir))
    assert out.returncode == 2
    assert "no checkpoint restores (after 4 updates: " in out.stderr and "after 2 updates: " in out.stderr
    assert "Traceback" not in out.stderr


# --- non-finite values --------------------------------------------------------------------
def test_non_finite_hyperparameters_are_rejected():
    from synjax.agents.config import validate

    for name in ("lr", "gamma", "t_reward", "bc_lr"):
        with pytest.raises(ValueError, match=rf"config.{name} = (inf|nan): expected a finite number"):
            validate(TrainConfig(**{name: float("inf") if name != "gamma" else float("nan")}))


def test_a_diverging_run_stops_naming_seed_update_and_quantity(tmp_path, cli):
    out = cli("--lr", "1e30", "--run-dir", str(tmp_path / "nan"))
    assert out.returncode == 2, out.stderr
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith("error: seed 0 went non-finite at update 1: ")
    assert "the parameters" in line and "--on-nonfinite warn" in line
    assert "with no finite checkpoint" in line or "last finite checkpoint" in line
    from synjax.runner import read_metrics_csv

    m = read_metrics_csv(tmp_path / "nan" / "metrics.csv")
    assert (m["params_finite"][:, :2] == 0).all()  # reported per seed in the metrics
    assert not (tmp_path / "nan" / "checkpoints" / "2").exists()  # nothing non-finite kept


def test_a_diverging_run_only_warns_when_asked(tmp_path, cli):
    warned = cli("--lr", "1e30", "--on-nonfinite", "warn", "--run-dir", str(tmp_path / "warn"))
    assert warned.returncode == 0, warned.stderr
    lines = [x for x in warned.stderr.splitlines() if "went non-finite" in x]
    assert [x.split(" went")[0] for x in lines] == ["warning: seed 0", "warning: seed 1"]


def test_a_healthy_run_reports_finite_parameters(four_updates):
    _, four, _ = four_updates
    assert (four.metrics["params_finite"] == 1).all()


def test_settings_that_would_do_nothing_are_errors(cli):
    from synjax.agents.config import validate

    with pytest.raises(ValueError, match=r"config.eval_interval = 200000: expected at most total_steps=100000"):
        validate(TrainConfig(eval_interval=200_000))
    out = cli("--demos", "human", "--run-dir", "/nonexistent/never-made")
    assert out.returncode == 2
    assert out.stderr.strip() == "error: --demos human: unused by --method ppo, which trains no expert"


def test_a_program_too_big_for_the_memory_is_refused_before_compiling(tmp_path, cli):
    huge = ["--n-envs", str(2**20), "--rollout-steps", str(2**28), "--minibatch-size", str(2**20),
            "--total-steps", str(2**28), "--eval-interval", str(2**28)]  # fmt: skip
    t0 = time.time()
    out = cli(*huge, "--run-dir", str(tmp_path / "huge"))
    assert out.returncode == 2
    assert out.stderr.startswith("error: config.n_envs = 1048576, rollout_steps = 268435456 over 2 lanes: ")
    assert "GiB of memory here" in out.stderr and time.time() - t0 < 120
    assert not (tmp_path / "huge" / "checkpoints").exists()
