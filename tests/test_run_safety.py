"""Nothing lost, nothing silent: run-directory claims, what a resume may change, and falling
back past a checkpoint that does not restore."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from small_run import LONGER_UPDATES, STEP, TINY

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

# tests/small_run.py's TINY: PPO alone, 4 updates of 256 steps (STEP), 2 seeds, checkpoints
# after updates 2 and 4.
CLI_ARGS = [
    "--no-progress",
    "--method",
    "ppo",
    "--n-seeds",
    "2",
    "--total-steps",
    "1024",
    "--n-envs",
    "8",
    "--rollout-steps",
    "256",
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
        with pytest.raises(
            RunDirBusy,
            match=rf"run directory .*run is in use by another run \(pid {os.getpid()} on ",
        ):
            RunDirLock(tmp_path / "run").acquire()
        with pytest.raises(RunDirBusy):
            require_free(tmp_path / "run")
        assert read_owner(tmp_path / "run") == first.owner
    assert not (tmp_path / "run" / LOCK_NAME).exists()  # released
    require_free(tmp_path / "run")


def _write_lock(run_dir: Path, **owner) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    base = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "process_start": _process_start(os.getpid()),
        "claimed_at": time.time(),
    }
    (run_dir / LOCK_NAME).write_text(json.dumps({**base, **owner}))


def test_stale_locks_are_taken_over_and_foreign_ones_are_not(tmp_path):
    ended = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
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
    first = subprocess.Popen(
        [*CLI, "--total-steps", str(1600 * STEP), "--run-dir", str(run_dir)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"},
    )
    try:
        deadline = time.time() + 180
        while not ((run_dir / LOCK_NAME).exists() and (run_dir / "config.json").exists()):
            assert first.poll() is None and time.time() < deadline, (
                tmp_path / "first.log"
            ).read_text()
            time.sleep(0.1)
        second = cli("--seed", "1", "--run-dir", str(run_dir))
        resumed = cli("--resume", str(run_dir))
        assert first.poll() is None, "the first run ended before the check"
        for out in (second, resumed):
            assert out.returncode == 2, out.stderr
            assert (
                f"run directory {run_dir} is in use by another run (pid {first.pid} on "
                in out.stderr
            )
    finally:
        first.kill()
        first.wait(timeout=60)
        log.close()
    config = json.loads((run_dir / "config.json").read_text())
    assert config["seed"] == 0 and config["total_steps"] == 1600 * STEP  # the first run's
    if (run_dir / "metrics.csv").exists():  # each (seed, update) once: nothing mixed in
        rows = [
            tuple(r.split(",")[:2]) for r in (run_dir / "metrics.csv").read_text().splitlines()[1:]
        ]
        assert len(rows) == len(set(rows))
    assert read_owner(run_dir).pid == first.pid  # left behind by the kill: stale
    with RunDirLock(run_dir) as lock:
        assert read_owner(run_dir) == lock.owner


# --- resume: what may change -----------------------------------------------------------------
@pytest.fixture(scope="module")
def four_updates(tmp_path_factory):
    """A finished 4-update run and an uninterrupted longer one of the same config (the
    program of tests/test_interrupts.py's run: the session compiles it once)."""
    root = tmp_path_factory.mktemp("resume")
    config = TrainConfig(**TINY)
    four = run(config.replace(run_dir=str(root / "four")))
    shutil.copytree(root / "four", root / "pristine")  # never changed: tests copy it
    longer = config.replace(total_steps=LONGER_UPDATES * STEP, run_dir=str(root / "longer"))
    return root, four, run(longer, write=False)


def test_resume_rejects_changed_flags_naming_them(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    for flags, name in (
        (["--lr", "0.01"], "--lr"),
        (["--run-dir", str(tmp_path / "elsewhere")], "--run-dir"),
        (["--no-dedup"], "--dedup"),
    ):
        out = cli("--resume", str(root / "four"), *flags)
        assert out.returncode == 2, out.stderr
        assert (
            f"error: {name} " in out.stderr
            and "a resumed run keeps its configuration" in out.stderr
        )
        assert out.stderr.count("\n") == 1  # one line, no traceback
    assert not (tmp_path / "elsewhere").exists()


def test_extending_a_finished_run_equals_the_longer_run(four_updates):
    root, four, uninterrupted = four_updates
    steps = LONGER_UPDATES * STEP
    longer = run(resume=root / "four", changes={"total_steps": steps})
    assert json.loads((root / "four" / "config.json").read_text())["total_steps"] == steps
    for k, v in uninterrupted.metrics.items():
        np.testing.assert_array_equal(longer.metrics[k], v, err_msg=k)
    np.testing.assert_array_equal(
        four.metrics["mean_return"], uninterrupted.metrics["mean_return"][:, :4]
    )


def test_resume_revalidates_a_hand_edited_config(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    broken = tmp_path / "broken"
    broken.mkdir()
    config = json.loads((root / "four" / "config.json").read_text())
    (broken / "config.json").write_text(json.dumps({**config, "minibatch_size": 100}))
    out = cli("--resume", str(broken))
    assert out.returncode == 2
    assert (
        "config.json: config.minibatch_size = 100: expected a divisor of rollout_steps"
        in out.stderr
    )
    out = cli("--resume", str(tmp_path / "nothing-here"))
    assert out.returncode == 2 and out.stderr.strip().endswith(
        "not a run directory to resume (no config.json)"
    )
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
    """The finished 4-update run (the fixture's program: nothing new to compile), its latest
    checkpoint corrupt: the resume trains updates 3 and 4 again from the checkpoint at 2."""
    root, four, _ = four_updates
    run_dir = tmp_path / "run"
    shutil.copytree(root / "pristine", run_dir)  # checkpoints after 2 and 4
    _corrupt(run_dir / "checkpoints" / "4")
    out = cli("--resume", str(run_dir))
    assert out.returncode == 0, out.stderr
    warning = [x for x in out.stderr.splitlines() if "does not restore" in x]
    assert len(warning) == 1 and "the checkpoint after 4 updates does not restore" in warning[0]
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
    assert (
        "no checkpoint restores (after 4 updates: " in out.stderr
        and "after 2 updates: " in out.stderr
    )
    assert "Traceback" not in out.stderr


# --- non-finite values --------------------------------------------------------------------
def test_non_finite_hyperparameters_are_rejected():
    from synjax.agents.config import validate

    for name in ("lr", "gamma", "t_reward", "bc_lr"):
        with pytest.raises(
            ValueError, match=rf"config.{name} = (inf|nan): expected a finite number"
        ):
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

    with pytest.raises(
        ValueError, match=r"config.eval_interval = 200000: expected at most total_steps=100000"
    ):
        validate(TrainConfig(eval_interval=200_000))
    out = cli("--demos", "human", "--run-dir", "/nonexistent/never-made")
    assert out.returncode == 2
    assert (
        out.stderr.strip() == "error: --demos human: unused by --method ppo, which trains no expert"
    )


def test_a_program_too_big_for_the_memory_is_refused_before_compiling(tmp_path, cli):
    huge = [
        "--n-envs",
        str(2**20),
        "--rollout-steps",
        str(2**28),
        "--minibatch-size",
        str(2**20),
        "--total-steps",
        str(2**28),
        "--eval-interval",
        str(2**28),
    ]
    t0 = time.time()
    out = cli(*huge, "--run-dir", str(tmp_path / "huge"))
    assert out.returncode == 2
    assert out.stderr.startswith(
        "error: config.n_envs = 1048576, rollout_steps = 268435456 over 2 lanes: "
    )
    assert "GiB of memory here" in out.stderr and time.time() - t0 < 120
    assert not (tmp_path / "huge" / "checkpoints").exists()


# --- runs inside runs ---------------------------------------------------------------------
def test_a_run_inside_another_run_is_refused_either_way_round(four_updates, tmp_path, cli):
    """A run directory in another run's (its checkpoints/999 would be checkpoint step 999 to
    orbax) is refused before anything is written, and so is one that holds another run."""
    root, _, _ = four_updates
    outer = tmp_path / "outer"
    shutil.copytree(root / "pristine", outer)
    before = sorted(p.relative_to(outer) for p in outer.rglob("*"))
    for inner in (outer / "checkpoints" / "999", outer / "sub"):
        out = cli("--run-dir", str(inner))
        assert out.returncode == 2, out.stderr
        assert out.stderr == (
            f"error: run directory {inner} is inside the run directory {outer} (it holds "
            "config.json and metrics.csv): its files would be taken for that run's; choose a directory outside it\n"
        )
        assert not inner.exists()
    out = cli("--run-dir", str(tmp_path))
    assert out.returncode == 2
    assert f"error: run directory {tmp_path} holds another run's directory {outer}" in out.stderr
    assert sorted(p.relative_to(outer) for p in outer.rglob("*")) == before


def test_a_foreign_folder_among_the_checkpoints_is_never_deleted(four_updates, tmp_path, cli):
    """A finished run, or any folder orbax did not write, among another run's checkpoints (put
    there by hand, or by an older synjax) stops the resume with one line; the resume used to
    restore it as a checkpoint, fail, and delete it."""
    root, _, _ = four_updates
    outer = tmp_path / "outer"
    shutil.copytree(root / "pristine", outer)
    foreign = outer / "checkpoints" / "999"
    shutil.copytree(root / "pristine", foreign)
    out = cli("--resume", str(outer), "--total-steps", str(8 * STEP))
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith(
        f"error: run directory {outer} holds another run's directory {foreign}"
    )
    shutil.rmtree(foreign)
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    out = cli("--resume", str(outer), "--total-steps", str(8 * STEP))
    assert out.returncode == 2, out.stderr
    assert out.stderr == (
        f"error: {foreign} is not a checkpoint synjax wrote (it holds notes.txt): move it out "
        f"of {outer / 'checkpoints'}; nothing was changed\n"
    )
    assert (foreign / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (outer / "checkpoints").iterdir()) == ["2", "4", "999"]


def test_an_experiment_never_clears_a_training_run(four_updates, tmp_path, capsys):
    """`--out` of an experiment that is a `synjax.train` run directory is refused, nothing
    removed; the experiment's own results folder is cleared, saying what."""
    from synjax.experiment import cliff_circular

    root, _, _ = four_updates
    victim = tmp_path / "victim"
    shutil.copytree(root / "pristine", victim)
    before = sorted(p.relative_to(victim) for p in victim.rglob("*"))
    args = [
        "--methods",
        "ppo",
        "--seeds",
        "1",
        "--steps",
        "1024",
        "--train-only",
        "--no-compile-cache",
    ]
    capsys.readouterr()
    assert cliff_circular.main([*args, "--out", str(victim)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        f"error: --out {victim}: not a results folder of an experiment (it holds "
    )
    assert err.count("\n") == 1
    assert sorted(p.relative_to(victim) for p in victim.rglob("*")) == before
    own = tmp_path / "own"
    assert cliff_circular.main([*args, "--out", str(own)]) == 0
    capsys.readouterr()
    assert cliff_circular.main([*args, "--out", str(own)]) == 0
    assert (
        f"clearing the earlier sweep in {own}: ppo, sweep.json, summary.json, timing.json, checkpoints"
        in capsys.readouterr().out
    )


# --- resume: the run's own settings win ------------------------------------------------------
def _edited_copy(src: Path, dst: Path, **edits) -> Path:
    shutil.copytree(src, dst)
    config = json.loads((dst / "config.json").read_text())
    for k, v in edits.items():
        if v is None:
            del config[k]
        else:
            config[k] = v
    (dst / "config.json").write_text(json.dumps(config, indent=2))
    return dst


def test_a_hand_edited_setting_is_refused_against_the_checkpoint(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    for field, value in (("lr", 0.001), ("seed", 7), ("hidden", [32, 64, 64])):
        d = _edited_copy(root / "pristine", tmp_path / field, **{field: value})
        before = (d / "config.json").read_text()
        out = cli("--resume", str(d), "--total-steps", str(8 * STEP))
        assert out.returncode == 2, out.stderr
        then = {"lr": 0.0003, "seed": 0, "hidden": [64, 64]}[field]
        assert out.stderr == (
            f"error: {d / 'config.json'}: {field} = {value!r}, but the checkpoint after 2 updates "
            f"was trained with {then!r}; a resumed run keeps its settings: put {then!r} back, or "
            "start a new run\n"
        )
        assert (d / "config.json").read_text() == before  # nothing rewritten
        assert sorted(p.name for p in (d / "checkpoints").iterdir()) == ["2", "4"]


def test_a_missing_setting_is_an_error_or_a_warning_saying_what_it_means(
    four_updates, tmp_path, cli
):
    root, _, _ = four_updates
    d = _edited_copy(root / "pristine", tmp_path / "no-lr", lr=None)
    out = cli("--resume", str(d))
    assert out.returncode == 2
    assert out.stderr.startswith(
        f"error: {d / 'config.json'}: no lr: a resumed run keeps the settings"
    )
    d = _edited_copy(root / "pristine", tmp_path / "old", seed_offset=None)
    out = cli("--resume", str(d))
    assert out.returncode == 0, out.stderr
    assert (
        f"warning: {d / 'config.json'}: no seed_offset (written before synjax had it): taking its default, 0"
        in out.stderr
    )


def test_flags_a_resume_or_a_method_would_ignore_are_refused(four_updates, tmp_path, cli):
    root, _, _ = four_updates
    out = cli("--resume", str(root / "pristine"), "--preset", "fast")
    assert out.returncode == 2
    assert out.stderr == (
        f"error: --preset fast: a resumed run keeps its own configuration "
        f"({root / 'pristine' / 'config.json'}); drop --preset\n"
    )
    out = cli("--expert-init", __file__, "--run-dir", str(tmp_path / "never"))
    assert out.returncode == 2
    assert (
        out.stderr
        == f"error: --expert-init {__file__}: unused by --method ppo, which trains no expert\n"
    )
    assert not (tmp_path / "never").exists()


def test_more_devices_than_lanes_say_so():
    """`--devices 3` over one lane trains two padding lanes: said in one line (a fresh process:
    the split is made before the backend starts)."""
    code = "from synjax.runner import configure_cpu_devices; print(configure_cpu_devices(1, 3))"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout == "3\n"
    assert out.stderr == (
        "warning: devices = 3 for 1 lane(s): 2 padding lane(s), copies of lane 0, are trained "
        "and dropped; at most one device per lane wastes nothing\n"
    )


# --- a full disk ------------------------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A folder on a tmpfs of a given size, resizable (`resize(bytes)`), when this machine
    lets the tests mount one (root); else None."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    mounted = []

    def make(size: int) -> Path | None:
        opts = ("remount," if mounted else "") + f"size={size}"
        ok = (
            subprocess.run(
                ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True
            ).returncode
            == 0
        )
        if ok and not mounted:
            mounted.append(mnt)
        return mnt if ok else None

    yield make
    for m in mounted:
        subprocess.run(["umount", str(m)], check=False)


# After a failed write, orbax's background event loops are collected with work pending
# ("Event loop is closed", unraisable: nothing the run reads or prints).
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_full_disk_stops_in_one_line_and_the_resume_is_exact(
    four_updates, small_disk, monkeypatch, tmp_path, cli
):
    """The disk fills while a checkpoint is written: one line says what could not be written,
    and the run directory is left as at its last whole checkpoint (metrics.csv cut back in place,
    orbax's unfinished folder gone); with space again, --resume gives the uninterrupted run's
    metrics.csv. On a real tmpfs where the machine allows, else orbax's write fails as a full
    disk fails (ENOSPC)."""
    root, four, _ = four_updates
    one = sum(
        p.stat().st_size
        for p in (root / "pristine" / "checkpoints" / "2").rglob("*")
        if p.is_file()
    )
    disk = small_disk(4096 * 16 + int(1.5 * one))  # the files and one checkpoint, not two
    if disk is None:
        import orbax.checkpoint as ocp

        real = ocp.CheckpointManager.save

        def fill_at_4(self, step, *args, **kwargs):
            if step == 4:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(self, step, *args, **kwargs)

        monkeypatch.setattr(ocp.CheckpointManager, "save", fill_at_4)
        disk = tmp_path
    run_dir = disk / "run"
    out = cli("--run-dir", str(run_dir))
    assert out.returncode == 2, out.stderr
    m = re.fullmatch(
        rf"error: {run_dir}: cannot write the checkpoint after (\d+) updates \(about [\d.]+ MiB\): "
        rf"no space left on device(, [\d.]+ MiB free)?; the run directory is as it was at its "
        rf"checkpoint after (\d+) updates: free space \(or fix the cause\), then --resume {run_dir}\n",
        out.stderr,
    )
    assert m, out.stderr
    failed, kept = int(m.group(1)), int(m.group(3))
    assert kept == failed - 2
    steps = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert steps == [str(kept)]  # no unfinished folder left
    rows = (run_dir / "metrics.csv").read_text().splitlines()[1:]
    assert sorted({int(r.split(",")[1]) for r in rows}) == list(range(1, kept + 1))
    assert not list(run_dir.glob("*.tmp")) and not (run_dir / LOCK_NAME).exists()
    monkeypatch.undo()
    small_disk(64 * 2**20)  # space again (a no-op without a mount)
    out = cli("--resume", str(run_dir))
    assert out.returncode == 0, out.stderr
    assert (run_dir / "metrics.csv").read_text() == (root / "pristine" / "metrics.csv").read_text()


# --- run-directory paths and hand-edited run files -------------------------------------------
def test_run_directory_paths_that_cannot_be_one_are_one_line(four_updates, tmp_path, cli):
    a_file = tmp_path / "a-file"
    a_file.write_text("mine")
    for run_dir, line in (
        (
            a_file,
            f"error: run directory {a_file} is a file: expected a directory, or a path where one can be made\n",
        ),
        (
            a_file / "run",
            f"error: run directory {a_file / 'run'}: {a_file} is a file, not a directory\n",
        ),
    ):
        out = cli("--run-dir", str(run_dir))
        assert (out.returncode, out.stderr) == (2, line)
    assert a_file.read_text() == "mine"
    ro = tmp_path / "ro"
    ro.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4M", "tmpfs", str(ro)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip("no read-only mount here (the tests are not root)")
    try:
        shutil.copytree(root_run := four_updates[0] / "pristine", ro / "run")
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        out = cli("--run-dir", str(ro / "new"))
        assert (out.returncode, out.stderr) == (
            2,
            f"error: run directory {ro / 'new'} cannot be made: read-only file system\n",
        )
        out = cli("--resume", str(ro / "run"))
        assert out.returncode == 2
        assert out.stderr == (
            f"error: run directory {ro / 'run'} is not writable (read-only file system): a resumed "
            "run writes its checkpoints and metrics there: make it writable\n"
        )
        assert (ro / "run" / "metrics.csv").read_text() == (root_run / "metrics.csv").read_text()
    finally:
        subprocess.run(["umount", str(ro)], check=False)


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda lines: lines[:3] + lines[5:],
            r"metrics.csv: 2 row\(s\) missing, the first seed 0, update 2",
        ),
        (lambda lines: [], r"metrics.csv: empty, expected its header and rows"),
        (
            lambda lines: [lines[0].replace("mean_return", "mean_retrun"), *lines[1:]],
            r"metrics.csv: the header lacks mean_return; has mean_retrun \(expected the program's metrics\)",
        ),
        (
            lambda lines: [*lines, lines[1]],
            r"metrics.csv: seed 0, update 1 is there twice \(line 10\)",
        ),
        (
            lambda lines: [*lines[:2], "0,x", *lines[3:]],
            r"metrics.csv: line 3 does not parse \('0,x'\)",
        ),
    ],
)
def test_a_hand_edited_metrics_csv_is_refused_on_resume(four_updates, tmp_path, cli, edit, message):
    root, _, _ = four_updates
    d = tmp_path / "run"
    shutil.copytree(root / "pristine", d)
    lines = (d / "metrics.csv").read_text().splitlines()
    (d / "metrics.csv").write_text("".join(x + "\n" for x in edit(lines)))
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    out = cli("--resume", str(d), "--total-steps", str(8 * STEP))
    assert out.returncode == 2, out.stderr
    assert re.fullmatch(
        rf"error: {re.escape(str(d))}/{message}; it must match the checkpoint after 4 updates: "
        r"restore it \(nothing was changed\)\n",
        out.stderr,
    ), out.stderr
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before


def test_a_bad_episode_length_is_one_line(cli, tmp_path):
    for value, expected in (("-5", "expected a positive int"), ("5.5", "expected an int")):
        out = cli("--env-kwargs", f"max_steps_in_episode={value}", "--run-dir", str(tmp_path / "r"))
        assert out.returncode == 2
        assert out.stderr.startswith(
            f"error: config.env_kwargs = ('max_steps_in_episode={value}',): "
        )
        assert expected in out.stderr and out.stderr.count("\n") == 1
    assert not (tmp_path / "r").exists()


# --- an expert whose fit collapsed ----------------------------------------------------------
def test_the_majority_baseline_is_what_a_collapsed_fit_scores():
    from synjax.runner.safety import majority_accuracy

    act = np.array([[0, 1], [0, 1], [0, 2], [1, 1], [2, 0]])
    assert majority_accuracy(act) == pytest.approx(2 / 5)  # (0, 1): each branch's majority
    assert majority_accuracy(np.array([3, 3, 1, 0])) == pytest.approx(0.5)
    # The most frequent joint action can beat the per-branch majorities' combination.
    act = np.array([[0, 0], [0, 0], [1, 1], [1, 1], [1, 1], [0, 2], [0, 2], [2, 1]])
    assert majority_accuracy(act) == pytest.approx(3 / 8)


def test_only_a_fit_at_most_the_majority_and_not_perfect_is_weak():
    from synjax.runner.lanes import _Lanes
    from synjax.runner.safety import weak_experts

    lanes = _Lanes(names=["a"], configs=[None], starts=[0], n_real=4, n_padded=4)
    act = np.array([0] * 7 + [1] * 3)  # majority 0.7
    line = weak_experts(np.array([0.7, 0.8, np.nan, 0.6]), lanes, act)
    assert line.startswith("the initial BC expert of seed 0 (0.700), seed 3 (0.600) fits its 10 ")
    assert weak_experts(np.array([0.8, 0.8, 0.8, 0.8]), lanes, act) is None
    # Demonstrations of one action: a perfect fit is the majority, and is not weak.
    assert weak_experts(np.array([1.0, 1.0, 1.0, 0.9]), lanes, np.ones(10, int)).startswith(
        "the initial BC expert of seed 3 (0.900)"
    )


def test_an_expert_no_better_than_the_majority_action_stops_the_run(tmp_path, cli):
    """An untrained expert (0 epochs) does not beat the majority action of the paper's human
    demonstrations: the run stops before training, one line naming the seed and the accuracies; with
    --on-weak-expert warn it goes on, saying so."""
    weak = ["--method", "ppo_static_bc", "--bc-init-epochs", "0"]  # seed 0's beats it by chance
    out = cli(*weak, "--run-dir", str(tmp_path / "stop"))
    assert out.returncode == 2, out.stderr
    assert re.fullmatch(
        r"error: the initial BC expert of seed 1 \(0\.\d{3}\) fits its 3017 demonstration rows "
        r"no better than always answering their majority action \(0\.270\): a fit that "
        r"collapsed \(or too little training\), and such an expert guides PPO nowhere; the run "
        r"stops before training \(--on-weak-expert warn goes on\)\n",
        out.stderr,
    ), out.stderr
    assert not (tmp_path / "stop" / "metrics.csv").exists()
    out = cli(*weak, "--on-weak-expert", "warn", "--run-dir", str(tmp_path / "warn"))
    assert out.returncode == 0, out.stderr
    assert out.stderr.startswith("warning: the initial BC expert of seed 1 (")
    assert (tmp_path / "warn" / "metrics.csv").exists()


def test_ctrl_c_while_writing_the_results_says_the_training_is_checkpointed(
    tmp_path, monkeypatch, capsys
):
    """An interrupt after the last chunk (the summary and figures being written) is the line of
    an interrupted run at its last checkpoint, not "before training started"; the resume
    writes the results."""
    from synjax.runner import loop

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    d = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(loop, "_finish", interrupted)
        assert train_main([*CLI_ARGS, "--run-dir", str(d)]) == 130
    assert capsys.readouterr().err == (
        f"interrupted: {d} is as at its checkpoint after 4 of 4 updates; "
        f"--resume {d} continues it exactly\n"
    )
    assert train_main(["--resume", str(d)]) == 0
    assert (d / "summary.json").exists() and (d / "curves.png").exists()


def test_a_checkpoint_of_another_carry_layout_is_refused_in_one_line(tmp_path):
    """A checkpoint without the dataset's river column (written before it) cannot be continued:
    one line names the missing leaf; settings added since read as their defaults."""
    import jax

    from synjax.runner.checkpoints import _Checkpointer, _recorded, check_carry_layout

    ckpt = _Checkpointer(tmp_path / "checkpoints")
    ckpt.save(2, {"synergy": {"dataset": {"obs": np.zeros((2, 3)), "valid": np.ones(2, bool)}}})
    ckpt.wait()
    leaf = lambda shape, dtype: jax.ShapeDtypeStruct(shape, dtype)  # noqa: E731
    old = {"synergy": {"dataset": {"obs": leaf((2, 3), np.float64), "valid": leaf((2,), bool)}}}
    check_carry_layout(ckpt, 2, old, tmp_path)  # the same layout: nothing to say
    new = {"synergy": {"dataset": {**old["synergy"]["dataset"], "river": leaf((2,), np.int32)}}}
    with pytest.raises(ValueError) as e:
        check_carry_layout(ckpt, 2, new, tmp_path)
    assert str(e.value) == (
        f"{tmp_path}: the checkpoint after 2 updates holds the training carry of another synjax "
        "version (no synergy.dataset.river), which this one cannot continue: resume it with the "
        "synjax that wrote it, or start the run again"
    )
    ckpt.close()
    assert _recorded({}, "bc_river_balance") is False and _recorded({}, "lr") is None
    assert _recorded({"bc_river_balance": True}, "bc_river_balance") is True
    assert _recorded({}, "bc_retrain_advantage_share") == 0.0
