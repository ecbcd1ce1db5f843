"""The runner and CLI: chunking, resume (also after a kill), sharding, run directory, errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from small_run import cli_args, reference_config, small

from synjax.agents.config import TrainConfig
from synjax.runner import read_metrics_csv, run
from synjax.train import main as train_main

REPO = Path(__file__).resolve().parents[1]


def _cli(args: list[str], env: dict | None = None, **kw) -> subprocess.Popen:
    e = dict(os.environ)
    e.pop("XLA_FLAGS", None)
    e.update(env or {})
    return subprocess.Popen(
        [sys.executable, "-m", "synjax.train", *args],
        cwd=REPO,
        env=e,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted dynamic-BC run in 1 chunk per 2 updates (written to disk)."""
    d = tmp_path_factory.mktemp("ref") / "run"
    return run(reference_config(run_dir=str(d)))


def test_run_directory(reference):
    d = reference.run_dir
    for name in ("config.json", "metrics.csv", "summary.json", "curves.png", "checkpoints"):
        assert (d / name).exists(), name
    cfg = TrainConfig.from_json((d / "config.json").read_text())
    assert cfg == reference.config
    m = read_metrics_csv(d / "metrics.csv")
    assert m["mean_return"].shape == (2, 6)
    np.testing.assert_array_equal(m["env_steps"][0], 512 * np.arange(1, 7))
    s = json.loads((d / "summary.json").read_text())
    assert len(s["seeds"]) == 2 and s["env_steps_per_seed"] == 6 * 512
    assert s["seeds"][0]["mean_return_last100"] == pytest.approx(m["mean_return"][0, -1])
    assert s["wall_time_total_s"] == s["wall_time_s"] > 0  # one sitting
    # Evaluations at every 1024 steps: updates 2, 4, 6.
    ev = ~np.isnan(m["eval_return"][0])
    np.testing.assert_array_equal(np.flatnonzero(ev), [1, 3, 5])
    assert np.all(m["rows_added"][:, ev] > 0) and np.all(m["expert_retrained"][:, ev] == 1)


def test_load_checkpoint(reference, tmp_path):
    import jax

    from synjax.runner import load_checkpoint

    cfg, carry, updates = load_checkpoint(reference.run_dir)
    assert cfg == reference.config and updates == 6
    for a, b in zip(jax.tree.leaves(carry), jax.tree.leaves(reference.carry), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(load_checkpoint(reference.run_dir, 4)[1].update[0]) == 4  # max_to_keep=2: 4 and 6
    with pytest.raises(ValueError, match="no checkpoint after 2 updates"):
        load_checkpoint(reference.run_dir, 2)
    (tmp_path / "config.json").write_text(reference.config.to_json())
    with pytest.raises(ValueError, match="no checkpoints/ directory"):
        load_checkpoint(tmp_path)


@pytest.mark.slow  # the trainer's own test: tests/agents/test_ppo.py::test_chunked_run_equals_whole_program
def test_chunked_equals_unchunked(reference):
    one = run(small(chunk_updates=6), write=False)
    many = run(small(chunk_updates=4), write=False)  # 4 + 2 (padded)
    for k, v in reference.metrics.items():
        np.testing.assert_array_equal(one.metrics[k], v, err_msg=k)
        np.testing.assert_array_equal(many.metrics[k], v, err_msg=k)
    import jax

    for a, b in zip(jax.tree.leaves(one.carry), jax.tree.leaves(reference.carry), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_resume_after_kill_equals_uninterrupted(tmp_path, reference, capsys):
    """Kill the CLI (a process of its own) after its first checkpoints, resume it (the CLI's
    `main` in this process, sparing a second interpreter's imports), and compare with the
    reference run."""
    d = tmp_path / "killed"
    cfg = reference.config.replace(run_dir=str(d), devices=1)
    proc = _cli(cli_args(cfg))
    ckpts = d / "checkpoints"
    deadline = time.time() + 240
    while time.time() < deadline:
        steps = [p for p in ckpts.iterdir() if p.name.isdigit()] if ckpts.exists() else []
        if any(int(p.name) >= 2 for p in steps) or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed: " + proc.stderr.read()
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    capsys.readouterr()
    assert train_main(["--resume", str(d)]) == 0, capsys.readouterr().err
    a = (d / "metrics.csv").read_text()
    b = (reference.run_dir / "metrics.csv").read_text()
    assert a == b
    # The total wall time counts the killed sitting up to the checkpoint resumed from.
    s = json.loads((d / "summary.json").read_text())
    assert s["wall_time_total_s"] > s["wall_time_s"] > 0
    assert set(json.loads((d / "timing.json").read_text())) <= {"2", "4", "6"}
    import orbax.checkpoint as ocp

    with (
        ocp.CheckpointManager(ckpts.resolve()) as m1,
        ocp.CheckpointManager((reference.run_dir / "checkpoints").resolve()) as m2,
    ):
        assert m1.latest_step() == m2.latest_step() == 6
        p1 = m1.restore(6, args=ocp.args.StandardRestore())["ppo"]["params"]
        p2 = m2.restore(6, args=ocp.args.StandardRestore())["ppo"]["params"]
    import jax

    for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(p2), strict=True):
        np.testing.assert_array_equal(x, y)


def test_importing_the_trainer_leaves_the_backend_unstarted():
    """The CLI and the experiments pick the CPU device count after parsing their flags, so
    nothing they import before that may start the JAX backend (gymnax does, on import:
    synjax.envs must load lazily)."""
    code = (
        "import synjax, synjax.train, synjax.runner, synjax.agents.ppo, synjax.agents.config\n"
        "import synjax.experiment.generalization, synjax.experiment.river\n"
        "import synjax.experiment.cliff_circular, synjax.experiment.next_steps\n"
        "from jax._src import xla_bridge\nprint('STARTED', xla_bridge.backends_are_initialized())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert "STARTED False" in out.stdout, out.stdout + out.stderr


# Sharding with padding lanes, a checkpoint gathered from 4 devices, and its resume on one are
# also what tests/test_distributed.py checks (2 processes of 2 devices); this is the one-process
# `--devices 4` path.
@pytest.mark.slow
def test_sharded_and_padded_equals_unsharded(tmp_path, reference):
    """The CLI's `--devices 4` with 2 seeds (a subprocess, no device count in XLA_FLAGS: two
    padding lanes) against this process's single device; its checkpoint loads and resumes here."""
    d = tmp_path / "sharded"
    proc = _cli(cli_args(reference.config.replace(run_dir=str(d), devices=4)))
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    s = json.loads((d / "summary.json").read_text())
    assert len(s["devices"]) == 4 and len(s["seeds"]) == 2
    there = read_metrics_csv(d / "metrics.csv")
    for k, v in reference.metrics.items():
        assert there[k].shape == (2, 6), k
        np.testing.assert_allclose(there[k], v, rtol=1e-5, atol=1e-6, err_msg=k)
    # Its checkpoint, written over 4 devices with 4 lanes, loads on this process's one.
    import shutil

    import jax

    from synjax.runner import load_checkpoint

    _, carry, _ = load_checkpoint(d)
    for a, b in zip(
        jax.tree.leaves(carry.ppo.params), jax.tree.leaves(reference.carry.ppo.params), strict=True
    ):
        assert a.shape[0] == 2
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # And resumes here, on 2 lanes, from the checkpoint after 4 updates.
    shutil.rmtree(d / "checkpoints" / "6")
    resumed = run(resume=d)
    for k, v in reference.metrics.items():
        np.testing.assert_allclose(resumed.metrics[k], v, rtol=1e-5, atol=1e-6, err_msg=k)


@pytest.mark.parametrize(
    "args, field",
    [
        (["--minibatch-size", "100"], "minibatch_size"),
        (["--total-steps", "-5"], "total_steps"),
        (["--env-id", "NoSuchEnv-v0"], "env_id"),
        (["--n-envs", "3"], "rollout_steps"),
        (["--env-kwargs", "no_such_option=1"], "env_kwargs"),
    ],
)
def test_cli_rejects_bad_values_before_compiling(args, field, tmp_path, capsys):
    """The CLI's `main` in this process (one device, as `--devices 1` asks): exit code 2, the
    field named, nothing written."""
    assert train_main([*args, "--devices", "1", "--run-dir", str(tmp_path / "r")]) == 2
    assert f"config.{field}" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_cli_help_lists_fields(capsys):
    with pytest.raises(SystemExit) as exit_:
        train_main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--env-id", "--method", "--n-seeds", "--minibatch-size", "--w3-final", "--preset"):
        assert flag in out


def test_device_count_after_the_backend_started_is_refused_or_warned():
    code = (
        "import warnings, jax; jax.numpy.zeros(1)\n"
        "from synjax.runner import configure_cpu_devices\n"
        "try:\n    configure_cpu_devices(4, 4)\nexcept RuntimeError as e:\n    print('ERR', e)\n"
        "with warnings.catch_warnings(record=True) as w:\n    warnings.simplefilter('always')\n"
        "    print('AUTO', configure_cpu_devices(4), [str(x.message) for x in w])\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env
    )
    assert "ERR devices = 4 requested" in out.stdout and "started with 1 device(s)" in out.stdout, (
        out.stderr
    )
    cores = len(os.sched_getaffinity(0))
    if cores > 1:  # 4 lanes split over 2 (or 4) cores, which the started backend can no longer do
        assert "AUTO 1 ['4 lanes could use" in out.stdout, out.stdout


def test_cpu_split_makes_collectives_patient_and_keeps_the_users_values():
    """Before the backend starts, configure_cpu_devices adds the collective timeouts to
    XLA_FLAGS, except one the user set; XLA accepts them (the split runs)."""
    code = (
        "import os, jax\n"
        "from synjax.runner import configure_cpu_devices\n"
        "print('N', configure_cpu_devices(2, 2), len(jax.devices()), jax.numpy.ones(2).sum())\n"
        "print('FLAGS', os.environ['XLA_FLAGS'])\n"
    )
    mine = "--xla_cpu_collective_call_terminate_timeout_seconds=7"
    env = {**{k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, "XLA_FLAGS": mine}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=env
    )
    assert "N 2 2 2.0" in out.stdout, out.stderr
    flags = out.stdout.split("FLAGS ", 1)[1].split()
    assert mine in flags and "--xla_cpu_collective_call_warn_stuck_timeout_seconds=600" in flags
    assert sum("terminate_timeout" in f for f in flags) == 1


LAGGING_DEVICE = """
import sys, time
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, PartitionSpec as P
from synjax.runner import configure_cpu_devices
configure_cpu_devices(2, 2)
mesh = Mesh(np.array(jax.devices()), ("d",))
def make(n):  # device 0 runs n matmuls, device 1 none, then both meet in an all-gather
    def body(x):
        def heavy(x):
            m = jax.lax.fori_loop(0, n, lambda i, m: jnp.tanh(m @ m), jnp.full((256, 256), 1e-3) + x[0])
            return x + jnp.where(m[0, 0] > 1e30, 1, 0).astype(x.dtype)
        y = jax.lax.cond(jax.lax.axis_index("d") == 0, heavy, lambda x: x, x)
        return jax.lax.all_gather(y, "d", tiled=True)
    return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=P("d"), out_specs=P(), check_vma=False))
x = jnp.arange(2, dtype=jnp.int32)
f = make(200); f(x).block_until_ready(); t = time.time(); f(x).block_until_ready()
g = make(int(70 * 200 / (time.time() - t)))  # about 70 s on device 0
t = time.time(); out = g(x).block_until_ready()
print("waited", round(time.time() - t), "s", out)
"""


@pytest.mark.slow
def test_a_device_that_lags_a_minute_behind_does_not_end_the_run():
    """XLA:CPU's default ends the process when a device reaches a collective 40 s after the
    other; with configure_cpu_devices' timeouts the other device waits."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", LAGGING_DEVICE],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=900,
    )
    assert out.returncode == 0 and "waited" in out.stdout, out.stderr[-2000:]
    assert int(out.stdout.split("waited ")[1].split()[0]) > 40


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    """A write that dies before its rename leaves the previous contents whole."""
    from synjax.runner import run_dir

    p = tmp_path / "summary.json"
    run_dir._write_atomic(p, "old\r\n")
    assert p.read_bytes() == b"old\r\n"  # no newline translation (csv rows end in \r\n)

    def die(*_):
        raise OSError("killed")

    monkeypatch.setattr(run_dir.os, "replace", die)
    with pytest.raises(OSError, match="killed"):
        run_dir._write_atomic(p, "new")
    assert p.read_bytes() == b"old\r\n"


def test_use_compilation_cache_keeps_programs_on_disk(tmp_path):
    """A fresh process with the cache on writes its compiled program into the directory; with a
    cache already chosen through JAX_COMPILATION_CACHE_DIR, that one is left in charge."""
    code = (
        "import sys, jax; from synjax.runner import use_compilation_cache; "
        "use_compilation_cache(sys.argv[1]); "
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0); "
        "print(jax.jit(lambda x: x * 2 + 1)(jax.numpy.arange(3.0)).sum())"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    ours = tmp_path / "ours"
    out = subprocess.run(
        [sys.executable, "-c", code, str(ours)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "9.0"
    assert any(ours.iterdir()), "nothing written to the compilation cache"
    theirs, mine = tmp_path / "theirs", tmp_path / "mine"
    env["JAX_COMPILATION_CACHE_DIR"] = str(theirs)
    out = subprocess.run(
        [sys.executable, "-c", code, str(mine)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert not mine.exists() and any(theirs.iterdir())


def test_run_report_is_rounded_with_mean_and_standard_error(tmp_path):
    """The end-of-run lines: per-seed values to 0.1, mean ± standard error over seeds, what a
    return is out of, wall time and throughput, the curves' path; rows without values left out."""
    from synjax.runner import RunResult, run_report

    seeds = [
        {
            "mean_return_last100": r,
            "final_eval_return": e,
            "best_eval_return": e,
            "final_expert_eval_return": None,
        }
        for r, e in ((17.25, 19.0), (15.0, None), (16.0, 18.0))
    ]
    summary = {
        "env_steps_per_seed": 99_328,
        "seeds": seeds,
        "wall_time_s": 61.4,
        "wall_time_total_s": 61.4,
        "compile_s": 9.6,
        "steps_per_s": 36_123.4,
        "devices": ["cpu:0", "cpu:1"],
    }
    config = TrainConfig(n_seeds=3)
    text = run_report(RunResult(tmp_path, config, {}, None, summary))
    lines = text.splitlines()
    assert lines[0] == (
        "PPO+DynamicBC on CliffCircular-v0: 3 seed(s) x 99,328 env steps, the paper's "
        "human demonstrations"
    )
    train = next(x for x in lines if x.startswith("training return"))
    mean, se = np.mean([17.25, 15.0, 16.0]), np.std([17.25, 15.0, 16.0], ddof=1) / np.sqrt(3)
    assert "17.2" in train and "15.0" in train and f"{mean:.2f} ± {se:.2f}" in train
    final = next(x for x in lines if x.startswith("evaluation, final (greedy, 20 episodes)"))
    assert final.split()[-5] == "-" and "18.50 ± 0.50" in final  # a seed without one: left out
    assert not any(x.startswith("expert evaluation") for x in lines)
    assert "(a return of 20 is a full lap, every track cell credited)" in lines
    assert (
        "wall time 61 s (compile 10 s); 36,123 env steps/s over all seeds after compiling, 2 device(s)"
        in lines
    )
    assert lines[-1] == f"curves: {tmp_path / 'curves.png'}"
    scripted = run_report(RunResult(None, config.replace(demos="scripted"), {}, None, summary))
    assert scripted.splitlines()[0].endswith("scripted demonstrations") and "curves" not in scripted
