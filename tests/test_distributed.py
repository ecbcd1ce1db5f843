"""`python -m synjax.train --distributed` for real: 2 processes on one machine over loopback (CPU,
two XLA devices each, gloo collectives), against a single-process run of the same seeds."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from small_run import cli_args, reference_config

from synjax.runner import load_checkpoint, read_metrics_csv, run
from synjax.train import main as train_main

REPO = Path(__file__).resolve().parents[1]

# The suite's reference run (tests/small_run.py; 6 updates in 3 chunks, checkpoints after 4
# and 6 kept, evaluations after 2, 4 and 6 growing the dataset and retraining the expert): its
# single-process side here loads its programs from the test session's compilation cache when
# tests/test_runner.py compiled them first.
TIMEOUT_S = 180


def _env() -> dict[str, str]:
    """The children's environment, explicit: no JAX_*/XLA_FLAGS or cluster variables from the
    caller (which jax.distributed would auto-detect), CPU only, this checkout first on the path.
    XLA_FLAGS gives each child two CPU devices (4 in all, for 2 seeds: two lanes are padding)
    and lowers the LLVM optimisation level, which halves the compile time that dominates these
    tiny runs."""
    cluster = ("JAX_", "XLA_", "SLURM_", "OMPI_", "PMI_", "TPU_", "CLOUD_TPU")
    env = {k: v for k, v in os.environ.items() if not k.startswith(cluster)}
    env["JAX_PLATFORMS"] = "cpu"
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_all(
    jobs: dict[str, tuple[list[str], Path]], logs: Path
) -> dict[str, tuple[int, str, str]]:
    """Start every job (`python -m synjax.train ARGS` in its own working directory) at once, wait
    for all of them up to TIMEOUT_S, and always end them: (returncode, stdout, stderr) per job.
    SIGKILL, since a process in jax.distributed catches SIGTERM (jax's preemption notifier)."""
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, (args, cwd) in jobs.items():
            cwd.mkdir(parents=True, exist_ok=True)
            with open(logs / f"{name}.out", "w") as out, open(logs / f"{name}.err", "w") as err:
                procs[name] = subprocess.Popen(
                    [sys.executable, "-m", "synjax.train", *args],
                    cwd=cwd,
                    env=_env(),
                    stdout=out,
                    stderr=err,
                    stdin=subprocess.DEVNULL,
                )
        deadline = time.monotonic() + TIMEOUT_S
        for p in procs.values():
            try:
                p.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                break
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()
    return {
        name: (p.returncode, (logs / f"{name}.out").read_text(), (logs / f"{name}.err").read_text())
        for name, p in procs.items()
    }


# Two CLI processes compiling a sharded program (about 70 s of the CI's 10 minutes, the suite's
# longest test): slow; its refusal below stays in the default run.
@pytest.mark.slow
def test_two_processes_equal_one(tmp_path):
    """Seeds 0 and 1 sharded over 2 processes of 2 devices each (two padding lanes): process 0
    alone writes the run directory; its metrics.csv and checkpoint equal those of the same run
    in this process (one device), and its checkpoint resumes here, on one device."""
    logs = tmp_path / "logs"
    logs.mkdir()
    port = _free_port()
    jobs = {
        f"p{i}": (
            cli_args(
                reference_config(
                    distributed=True,
                    coordinator_address=f"127.0.0.1:{port}",
                    num_processes=2,
                    process_id=i,
                    run_dir="run",
                )
            ),
            tmp_path / f"p{i}",
        )
        for i in (0, 1)
    }
    res = _run_all(jobs, logs)
    for name, (rc, out, err) in res.items():
        why = f" (killed: not done after {TIMEOUT_S} s)" if rc == -9 else ""
        assert rc == 0, f"{name}: exit code {rc}{why}\n{out}\n{err[-3000:]}"
    one = tmp_path / "one" / "run"
    assert train_main(cli_args(reference_config(devices=1, run_dir=str(one)))) == 0
    assert "run directory: run" in res["p0"][1]
    assert "process 1 of 2: process 0 writes the run directory" in res["p1"][1]
    assert list((tmp_path / "p1").iterdir()) == [], "process 1 wrote files"
    d = tmp_path / "p0" / "run"
    for name in ("config.json", "metrics.csv", "summary.json", "curves.png", "timing.json"):
        assert (d / name).exists(), name
    assert sorted(p.name for p in (d / "checkpoints").iterdir()) == ["4", "6"]
    s = json.loads((d / "summary.json").read_text())
    assert len(s["devices"]) == 4 and len(s["seeds"]) == 2

    there = read_metrics_csv(d / "metrics.csv")
    here = read_metrics_csv(one / "metrics.csv")
    assert sorted(there) == sorted(here) and there["mean_return"].shape == (2, 6)
    assert not np.array_equal(there["mean_return"][0], there["mean_return"][1])  # 2 seeds, not 1
    for k, v in here.items():
        np.testing.assert_allclose(there[k], v, rtol=1e-5, atol=1e-6, err_msg=k)

    _, a, n = load_checkpoint(d)  # saved from the carry gathered to process 0, 2 lanes of 4
    _, b, _ = load_checkpoint(one)
    assert n == 6
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.shape == y.shape
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    # It resumes in this process, on one device, from the checkpoint after 4 updates.
    shutil.rmtree(d / "checkpoints" / "6")
    resumed = run(resume=d)
    for k, v in here.items():
        np.testing.assert_allclose(resumed.metrics[k], v, rtol=1e-5, atol=1e-6, err_msg=k)


def test_distributed_without_a_cluster_is_one_error_line(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "synjax.train", "--distributed", "--run-dir", str(tmp_path / "r")],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error: --distributed: "), p.stderr
    assert "coordinator_address" in lines[0] and "--coordinator-address HOST:PORT" in lines[0]
    assert not (tmp_path / "r").exists()
