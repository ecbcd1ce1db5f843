"""Whole-training throughput: synjax PPO (1, 5, 32 seeds; 1 and N CPU devices) vs Stable-Baselines3.

For each hyperparameter setting, environment and seed count it measures

* synjax: `method=ppo`, `eval_interval=0` (pure PPO), `--steps` env steps per seed, all seeds
  trained as one program (`trainer.train`, seeds vmapped). The program is built with
  `jax.jit(...).lower(...).compile()` (reported as compile s) and the call is timed alone,
  ended by `block_until_ready`; steps/s counts the env steps of all seeds together.
* synjax on N XLA CPU devices (one per core; `--devices`, default: the cores this process may
  use), the seed axis sharded over them. The device count must be set before the JAX backend
  starts, so every synjax measurement runs in a child process (this file re-invoked with
  `--child synjax --devices D`), which prints its results as JSON. Seed counts that N does not
  divide are skipped for N devices (their largest divisor is the 1-device row).
* SB3: the same PPO (same hyperparameters, the same 2 x 64 tanh MLPs, same n_envs) through
  Stable-Baselines3 on a Gymnasium version of the env, one seed, `torch.set_num_threads(1)`,
  `DummyVecEnv`; `model.learn(--sb3-steps)` is timed. SB3 trains seeds one after another, so
  N seeds take N times as long: its steps/s is the same for any seed count, and the ratio
  column compares synjax's all-seeds rate with it. It runs in a child process too, with
  `--sb3-python` (a venv holding torch==2.13.0 CPU build, stable-baselines3 and gymnasium; no
  jax needed there). Without one, the SB3 columns are skipped with a message.

Settings (like with like on both sides):

* paper: 16 envs x 64 steps = 1024 steps per update, minibatch 64, 10 epochs;
* fast:  16 envs x 128 steps = 2048 steps per update, 4 minibatches of 512, 4 epochs.

    python benchmarks/train_throughput.py --sb3-python /work/venv-bench/bin/python
    python benchmarks/train_throughput.py --quick          # a smoke run (10k steps, seeds 1,4)
    python benchmarks/train_throughput.py --settings fast --envs CartPole-v1 --seeds 1,32

Each process's results are printed as Markdown tables (one per setting), after machine info.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULT_TAG = "@@RESULT@@ "

# PPO hyperparameters shared by both sides (SB3's defaults; synjax's TrainConfig defaults).
COMMON = dict(
    lr=3e-4, gamma=0.99, gae_lambda=0.95, clip_eps=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5
)


@dataclasses.dataclass(frozen=True)
class Setting:
    name: str
    n_envs: int
    rollout_steps: int  # per update, all envs together
    minibatch_size: int
    update_epochs: int

    @property
    def n_steps(self) -> int:  # per env per update (SB3's n_steps)
        return self.rollout_steps // self.n_envs

    def describe(self) -> str:
        return (
            f"{self.n_envs} envs x {self.n_steps} steps = {self.rollout_steps} per update, "
            f"minibatch {self.minibatch_size} ({self.rollout_steps // self.minibatch_size} per "
            f"epoch), {self.update_epochs} epochs"
        )


SETTINGS = {
    "paper": Setting("paper", n_envs=16, rollout_steps=1024, minibatch_size=64, update_epochs=10),
    "fast": Setting("fast", n_envs=16, rollout_steps=2048, minibatch_size=512, update_epochs=4),
}
ENVS = ("CliffCircular-v0", "CartPole-v1")


# ---------------------------------------------------------------------------------------------
# synjax side (child process: the device count is set before the JAX backend starts)
# ---------------------------------------------------------------------------------------------
def synjax_child(
    setting: Setting, env_id: str, seeds: Sequence[int], steps: int, devices: int, seed: int
) -> dict:
    import jax

    from synjax.runner import configure_cpu_devices

    if devices > 1:
        configure_cpu_devices(devices, devices)
    import numpy as np
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    import synjax
    from synjax.agents.config import TrainConfig, validate
    from synjax.agents.trainer import make_train
    from synjax.runner import lane_sharding, seed_keys
    from synjax.runner.lanes import _put

    if len(jax.devices()) != devices:
        raise RuntimeError(f"asked for {devices} devices, JAX has {jax.devices()} (XLA_FLAGS set?)")
    env, env_params = synjax.make(env_id)
    rows = []
    for n in seeds:
        if n % devices:
            rows.append(
                {"seeds": n, "skipped": f"{n} seed(s) do not split evenly over {devices} devices"}
            )
            continue
        config = TrainConfig(
            env_id=env_id,
            method="ppo",
            eval_interval=0,
            total_steps=steps,
            n_seeds=n,
            seed=seed,
            n_envs=setting.n_envs,
            rollout_steps=setting.rollout_steps,
            minibatch_size=setting.minibatch_size,
            update_epochs=setting.update_epochs,
            progress=False,
            checkpoint=False,
            **COMMON,
        )
        validate(config)
        trainer = make_train(config, env, env_params)
        sharding = lane_sharding(n)
        keys = _put(seed_keys(config), sharding)
        hp = _put(config.hyperparams().broadcast(n), sharding)
        out = None
        if sharding is not None:
            out = (sharding, NamedSharding(sharding.mesh, P(None, "seeds")))
        t0 = time.perf_counter()
        compiled = jax.jit(trainer.train, out_shardings=out).lower(keys, hp).compile()
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        carry, metrics = jax.block_until_ready(compiled(keys, hp))
        train_s = time.perf_counter() - t0
        total = config.n_updates * config.rollout_steps * n
        ret = np.asarray(metrics["mean_return"])[-1]  # (seeds,) mean of the last 100 episodes
        rows.append(
            {
                "seeds": n,
                "compile_s": compile_s,
                "train_s": train_s,
                "steps_total": total,
                "steps_per_s": total / train_s,
                "final_return": float(np.nanmean(ret)),
            }
        )
        del carry, metrics, compiled
    return {"devices": [str(d) for d in jax.devices()], "jax": jax.__version__, "rows": rows}


# ---------------------------------------------------------------------------------------------
# SB3 side (child process, in a venv with torch + stable-baselines3 + gymnasium)
# ---------------------------------------------------------------------------------------------
def make_gym_env(env_id: str):
    """A Gymnasium env: CartPole-v1 from Gymnasium, or CliffCircular wrapping the NumPy reference."""
    import gymnasium as gym

    if env_id == "CartPole-v1":
        return gym.make("CartPole-v1")
    if env_id != "CliffCircular-v0":
        raise ValueError(f"no Gymnasium version of {env_id}")
    from cliff_gymnasium_np import make_cliff_gym  # benchmarks/: this script's directory

    return make_cliff_gym()


def sb3_child(setting: Setting, env_id: str, steps: int, seed: int) -> dict:
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv
    except ImportError as e:
        return {"skipped": f"stable_baselines3/torch not importable in {sys.executable}: {e}"}
    import numpy as np

    torch.set_num_threads(1)
    vec_env = DummyVecEnv([lambda: Monitor(make_gym_env(env_id))] * setting.n_envs)
    t0 = time.perf_counter()
    model = PPO(
        "MlpPolicy",
        vec_env,
        n_steps=setting.n_steps,
        batch_size=setting.minibatch_size,
        n_epochs=setting.update_epochs,
        learning_rate=COMMON["lr"],
        gamma=COMMON["gamma"],
        gae_lambda=COMMON["gae_lambda"],
        clip_range=COMMON["clip_eps"],
        ent_coef=COMMON["ent_coef"],
        vf_coef=COMMON["vf_coef"],
        max_grad_norm=COMMON["max_grad_norm"],
        normalize_advantage=True,
        policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh),
        device="cpu",
        seed=seed,
        verbose=0,
    )
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, progress_bar=False)
    train_s = time.perf_counter() - t0
    done = int(model.num_timesteps)
    returns = [ep["r"] for ep in model.ep_info_buffer]  # the last 100 finished episodes
    return {
        "setup_s": setup_s,
        "train_s": train_s,
        "steps_total": done,
        "steps_per_s": done / train_s,
        "final_return": float(np.mean(returns)) if returns else None,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "sb3": importlib.import_module("stable_baselines3").__version__,
    }


# ---------------------------------------------------------------------------------------------
# parent: run the children side by side, print the tables
# ---------------------------------------------------------------------------------------------
def _child(python: str, args: list[str], timeout: float | None = None) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:  # the child sets the device count itself
        env["XLA_FLAGS"] = " ".join(f for f in flags.split() if "device_count" not in f)
    cmd = [python, str(Path(__file__).resolve()), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT)
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG) :])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-15:]
    raise RuntimeError(f"child {' '.join(args)} failed (rc {proc.returncode}):\n" + "\n".join(tail))


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _fmt(x, spec: str = ",.0f", none: str = "-") -> str:
    return none if x is None else format(x, spec)


def format_table(setting: Setting, results: list[dict], steps: int, sb3_note: str) -> str:
    lines = [
        f"**{setting.name}**: {setting.describe()}; synjax {steps:,} steps per seed; {sb3_note}",
        "",
        "| env | seeds | devices | synjax steps/s (all seeds) | vs 1 device | compile (s) | train (s) "
        "| final return | SB3 steps/s (1 seed) | SB3 final return | synjax / SB3 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        sb3 = r.get("sb3") or {}
        sb3_rate = sb3.get("steps_per_s")
        if "skipped" in r:
            lines.append(
                f"| {r['env']} | {r['seeds']} | {r['devices']} | skipped: {r['skipped']} "
                "| | | | | | | |"
            )
            continue
        ratio = None if not sb3_rate else r["steps_per_s"] / sb3_rate
        speedup = r.get("speedup")
        lines.append(
            f"| {r['env']} | {r['seeds']} | {r['devices']} | {r['steps_per_s']:,.0f} "
            f"| {_fmt(speedup, '.2f')}{'x' if speedup else ''} | {r['compile_s']:.1f} "
            f"| {r['train_s']:.1f} | {_fmt(r['final_return'], '.1f')} | {_fmt(sb3_rate)} "
            f"| {_fmt(sb3.get('final_return'), '.1f')} | {_fmt(ratio, ',.1f')}{'x' if ratio else ''} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ints = lambda s: [int(x) for x in s.split(",") if x]
    names = lambda s: [x for x in s.split(",") if x]
    p.add_argument("--steps", type=int, default=100_000, help="synjax env steps per seed")
    p.add_argument(
        "--sb3-steps", type=int, default=None, help="SB3 env steps (1 seed; default: --steps)"
    )
    p.add_argument("--seeds", type=ints, default=[1, 5, 32], help="comma-separated seed counts")
    p.add_argument("--settings", type=names, default=list(SETTINGS), help="paper,fast")
    p.add_argument("--envs", type=names, default=list(ENVS), help="comma-separated env ids")
    p.add_argument(
        "--devices",
        type=int,
        default=0,
        help="CPU devices of the split variant (0: the cores this process may use; "
        "1: no split variant)",
    )
    p.add_argument(
        "--sb3-python",
        default=None,
        help="Python with torch + stable-baselines3 + gymnasium (default: this one, "
        "if it has them)",
    )
    p.add_argument("--no-sb3", action="store_true", help="skip the SB3 comparison")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="also write all results to this JSON file")
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: 10k steps per seed, seeds 1,4, SB3 5k steps",
    )
    p.add_argument("--child", choices=["synjax", "sb3"], default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.child:  # internal: one measurement process, results as one JSON line
        setting, env_id = SETTINGS[args.settings[0]], args.envs[0]
        if args.child == "synjax":
            out = synjax_child(setting, env_id, args.seeds, args.steps, args.devices, args.seed)
        else:
            out = sb3_child(setting, env_id, args.steps, args.seed)
        print(RESULT_TAG + json.dumps(out), flush=True)
        return out

    if args.quick:
        args.steps, args.seeds = 10_000, [1, 4]
        args.sb3_steps = args.sb3_steps or 5_000
    sb3_steps = args.sb3_steps or args.steps
    n_dev = args.devices or _cores()
    device_counts = [1] if n_dev == 1 else [1, n_dev]

    sb3_python, sb3_skip = args.sb3_python, None
    if args.no_sb3:
        sb3_skip = "SB3 skipped (--no-sb3)"
    elif sb3_python is None:
        if importlib.util.find_spec("stable_baselines3") is not None:
            sb3_python = sys.executable
        else:
            sb3_skip = (
                f"SB3 skipped: stable_baselines3 is not importable in {sys.executable}; "
                "install torch==2.13.0 (CPU build), stable-baselines3 and gymnasium in a "
                "venv and pass --sb3-python"
            )
    if sb3_skip:
        print(sb3_skip, flush=True)

    from importlib.metadata import PackageNotFoundError, version

    try:  # the version only: the JAX backend is started by the children
        jax_version = version("jax")
    except PackageNotFoundError:
        jax_version = "not installed"
    load0 = os.getloadavg()
    print(
        f"machine: {_cpu_model()}, {os.cpu_count()} CPUs ({_cores()} usable), "
        f"{platform.python_version()}, jax {jax_version}; load average {load0[0]:.2f} "
        f"{load0[1]:.2f} {load0[2]:.2f}",
        flush=True,
    )
    t_start = time.perf_counter()
    all_results: dict = {
        "settings": {},
        "machine": {
            "cpu": _cpu_model(),
            "cores": _cores(),
            "jax": jax_version,
            "load_start": load0,
        },
    }
    device_lists: dict[int, list[str]] = {}
    sb3_info = None
    tables = []
    for sname in args.settings:
        setting = SETTINGS[sname]
        results = []
        for env_id in args.envs:
            base = ["--settings", sname, "--envs", env_id, "--seed", str(args.seed)]
            by_dev = {}
            for d in device_counts:  # the 1-device and the split runs, one after the other
                print(
                    f"  {sname} {env_id}: synjax on {d} device(s), seeds {args.seeds} ...",
                    flush=True,
                )
                out = _child(
                    sys.executable,
                    base
                    + [
                        "--child",
                        "synjax",
                        "--devices",
                        str(d),
                        "--steps",
                        str(args.steps),
                        "--seeds",
                        ",".join(map(str, args.seeds)),
                    ],
                )
                device_lists[d] = out["devices"]
                by_dev[d] = {r["seeds"]: r for r in out["rows"]}
            sb3 = None
            if sb3_skip is None:
                print(f"  {sname} {env_id}: SB3, 1 seed, {sb3_steps:,} steps ...", flush=True)
                try:
                    sb3 = _child(sb3_python, base + ["--child", "sb3", "--steps", str(sb3_steps)])
                except RuntimeError as e:
                    sb3 = {"skipped": str(e)}
                if "skipped" in sb3:
                    print(f"  SB3 skipped: {sb3['skipped']}", flush=True)
                    sb3 = None
                else:
                    sb3_info = sb3
            for n in args.seeds:
                for d in device_counts:
                    r = dict(by_dev[d][n], env=env_id, devices=d, sb3=sb3)
                    one = by_dev[1][n]
                    if d > 1 and "skipped" not in r and "skipped" not in one:
                        r["speedup"] = r["steps_per_s"] / one["steps_per_s"]
                    results.append(r)
        note = "SB3 columns: " + (
            f"1 seed, {sb3_steps:,} steps (SB3 trains seeds one after another: N seeds take N "
            f"times as long at the same steps/s)"
            if sb3_info
            else "not measured"
        )
        if sb3_skip is None and sb3_info is None:
            note += " (SB3 failed, see above)"
        tables.append(format_table(setting, results, args.steps, note))
        all_results["settings"][sname] = results
    load1 = os.getloadavg()
    print()
    for d, devs in device_lists.items():
        print(f"{d} device(s): {', '.join(devs)}")
    if sb3_info:
        print(
            f"SB3 {sb3_info['sb3']}, torch {sb3_info['torch']} ({sb3_info['torch_threads']} "
            f"thread), python {sb3_python}"
        )
    print(
        f"total {time.perf_counter() - t_start:.0f} s; load average at the end "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}\n"
    )
    print("\n\n".join(tables))
    all_results["machine"].update(load_end=load1, devices=device_lists, sb3=sb3_info)
    if args.json:
        Path(args.json).write_text(json.dumps(all_results, indent=2))
    return all_results


if __name__ == "__main__":
    main()
