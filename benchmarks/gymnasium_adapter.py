"""Env steps through Gymnasium: synjax's adapter (`synjax.gymnasium`) vs the NumPy reference.

Both sides are driven the way a Gymnasium user drives an env, side by side in one process:
a Python loop of `step` calls with random actions drawn in NumPy (`rng.integers(0, 5, n)` per
step, the same cost on both sides), numpy arrays out.

* adapter: `make_vec("CliffCircular-v0", num_envs=n)` (one jitted, vmapped call per step for the
  whole batch, SAME_STEP auto-reset here, as the reference's) and, for batch 1, also the single
  env `make(...)` (one jitted call per step, `reset()` by the loop when an episode ends).
* reference: the NumPy CliffCircular as a `gymnasium.Env` (`cliff_gymnasium_np.py`, under
  `TimeLimit`) in `gymnasium.vector.SyncVectorEnv` with the same SAME_STEP auto-reset, and,
  for batch 1, the plain env in the same loop as the single adapter env.
* Stable-Baselines3 (the `sb3` extra, when installed; `--sb3-steps 0` skips it): PPO with its
  defaults (`MlpPolicy`, one env, n_steps 2048, torch on the CPU with one thread) learning
  `--sb3-steps` steps on `make("CliffCircular-v0")` and on the reference env, end to end (the
  rollouts and the updates), the two sides alternating, each side's best of `--repeats`.
* `--compile-cache`: the first `reset` and `step` of `make("River-v0", obs_mode="rgb")` (the
  camera: the longest compile) in two fresh processes sharing a new persistent compilation
  cache (`synjax.runner.use_compilation_cache`): the first compiles and stores, the second loads.

Each rate is the best of `--repeats` runs of at least `--seconds` each, after a warm-up; the
adapter's compile time (its first reset and step) is reported apart.

    python benchmarks/gymnasium_adapter.py                         # batch 1, 64, 1024, and SB3
    python benchmarks/gymnasium_adapter.py --batch-sizes 1,16,256,4096 --seconds 1 --sb3-steps 0
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
from gymnasium.vector import AutoresetMode

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/, for the reference env
from cliff_gymnasium_np import make_cliff_gym  # noqa: E402

from synjax.gymnasium import make, make_vec  # noqa: E402

ENV_ID = "CliffCircular-v0"
N_ACTIONS = 5


@dataclasses.dataclass
class Row:
    kind: str  # "vector" or "single"
    batch: int
    adapter_rate: float  # env steps / s
    compile_s: float
    reference_rate: float  # env steps / s

    @property
    def ratio(self) -> float:
        return self.adapter_rate / self.reference_rate


def best_rate(run: Callable[[int], None], n_envs: int, seconds: float, repeats: int) -> float:
    """Env steps / s of `run(k)` (k steps of `n_envs` envs): the best of `repeats` timed runs,
    each of at least `seconds` (its step count found by doubling from one warm-up step)."""
    run(1)
    k = 1
    while True:
        t0 = time.perf_counter()
        run(k)
        dt = time.perf_counter() - t0
        if dt >= seconds:
            break
        k = max(2 * k, int(k * 1.2 * seconds / max(dt, 1e-6)))
    best = dt
    for _ in range(repeats - 1):
        t0 = time.perf_counter()
        run(k)
        best = min(best, time.perf_counter() - t0)
    return n_envs * k / best


def vector_loop(envs: gym.vector.VectorEnv, rng: np.random.Generator) -> Callable[[int], None]:
    """`k` steps of a vector env with NumPy random actions (it resets itself)."""
    n = envs.num_envs

    def run(k: int) -> None:
        for _ in range(k):
            envs.step(rng.integers(0, N_ACTIONS, n))

    return run


def single_loop(env: gym.Env, rng: np.random.Generator) -> Callable[[int], None]:
    """`k` steps of one env with NumPy random actions, `reset()` when an episode ends."""

    def run(k: int) -> None:
        for _ in range(k):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(N_ACTIONS)))
            if terminated or truncated:
                env.reset()

    return run


def measure(kind: str, batch: int, seconds: float, repeats: int) -> Row:
    """One row: the adapter and the reference at this batch size."""
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    if kind == "single":
        ours = make(ENV_ID)
        ours.reset(seed=0)
        ours.step(0)
    else:
        ours = make_vec(ENV_ID, num_envs=batch, autoreset_mode=AutoresetMode.SAME_STEP)
        ours.reset(seed=0)
        ours.step(np.zeros(batch, np.int64))
    compile_s = time.perf_counter() - t0
    if kind == "single":
        ref = make_cliff_gym()
        ref.reset(seed=0)
        run_ours, run_ref = single_loop(ours, rng), single_loop(ref, rng)
    else:
        ours.reset(seed=0)
        ref = gym.vector.SyncVectorEnv(
            [make_cliff_gym] * batch, autoreset_mode=AutoresetMode.SAME_STEP
        )
        ref.reset(seed=0)
        run_ours, run_ref = vector_loop(ours, rng), vector_loop(ref, rng)
    adapter = best_rate(run_ours, batch, seconds, repeats)
    reference = best_rate(run_ref, batch, seconds, repeats)
    return Row(kind, batch, adapter, compile_s, reference)


def sb3_rates(steps: int, repeats: int) -> tuple[float, float, str] | None:
    """(SB3 PPO steps/s on the adapter's env, on the reference env, versions) learning `steps`
    steps with SB3's defaults, each side's best of `repeats` runs, the sides alternating; None
    without stable-baselines3."""
    try:
        import stable_baselines3
        import torch
        from stable_baselines3 import PPO
    except ImportError:
        return None
    torch.set_num_threads(1)  # as benchmarks/train_throughput.py: the cores stay XLA's

    def rate(env: gym.Env) -> float:
        model = PPO("MlpPolicy", env, seed=0, device="cpu")
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps)
        return model.num_timesteps / (time.perf_counter() - t0)

    ours = make(ENV_ID)
    ours.reset(seed=0)
    ours.step(0)  # compiled before the timing, as the other rows
    best = {"adapter": 0.0, "reference": 0.0}
    for _ in range(repeats):
        best["adapter"] = max(best["adapter"], rate(ours))
        best["reference"] = max(best["reference"], rate(make_cliff_gym()))
    versions = f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}"
    return best["adapter"], best["reference"], versions


FIRST_STEP = """
import sys, time
t0 = time.perf_counter()
from synjax.runner import use_compilation_cache
use_compilation_cache(sys.argv[1])
from synjax.gymnasium import make
env = make("River-v0", obs_mode="rgb")
t1 = time.perf_counter()
env.reset(seed=0)
env.step(env.action_space.sample())
print(f"{t1 - t0:.2f} {time.perf_counter() - t1:.2f}")
"""


def compile_cache_times() -> list[tuple[float, float]]:
    """(import and make s, first reset and step s) of River rgb in two fresh processes that
    share a new persistent compilation cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        command = [sys.executable, "-c", FIRST_STEP, cache]
        runs = [
            subprocess.run(command, env=env, check=True, capture_output=True, text=True)
            for _ in range(2)
        ]
    return [tuple(float(x) for x in run.stdout.split()) for run in runs]


def format_table(rows: Sequence[Row]) -> str:
    """A Markdown table of the rows."""
    lines = [
        "| interface | batch | adapter steps/s | compile (s) | NumPy reference via Gymnasium "
        "steps/s | adapter / reference |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    names = {
        "single": "`make` vs the reference `gymnasium.Env`",
        "vector": "`make_vec` vs `SyncVectorEnv` of the reference",
    }
    for r in rows:
        ratio = f"{r.ratio:.2f}x" if r.ratio < 1 else f"{r.ratio:,.1f}x"
        lines.append(
            f"| {names[r.kind]} | {r.batch} | {r.adapter_rate:,.0f} | {r.compile_s:.2f} "
            f"| {r.reference_rate:,.0f} | {ratio} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[Row]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--batch-sizes",
        type=lambda s: [int(x) for x in s.split(",") if x],
        default=[1, 64, 1024],
        help="comma-separated numbers of parallel envs (batch 1 adds the single-env row; '' none)",
    )
    p.add_argument("--seconds", type=float, default=0.5, help="least duration of a timed run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the best is reported")
    p.add_argument(
        "--sb3-steps", type=int, default=8192, help="steps of each SB3 PPO run (0: no SB3 rows)"
    )
    p.add_argument(
        "--compile-cache", action="store_true", help="River rgb's first step, cold and cached"
    )
    args = p.parse_args(argv)
    print(
        f"jax {jax.__version__}, gymnasium {gym.__version__}, backend {jax.default_backend()} "
        f"({len(jax.devices())} device(s)), {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start",
        flush=True,
    )
    t0 = time.perf_counter()
    rows = []
    for b in args.batch_sizes:
        kinds = ["single", "vector"] if b == 1 else ["vector"]
        for kind in kinds:
            rows.append(measure(kind, b, args.seconds, args.repeats))
            print(f"  {kind} batch {b}: done", flush=True)
    print(format_table(rows))
    sb3 = sb3_rates(args.sb3_steps, args.repeats) if args.sb3_steps > 0 else None
    if sb3 is not None:
        ours, reference, versions = sb3
        print(f"\nSB3 PPO (defaults, 1 env, {args.sb3_steps} steps, {versions}):\n")
        print("| env | SB3 PPO steps/s | adapter / reference |\n|---|---:|---:|")
        print(f'| `make("{ENV_ID}")` | {ours:,.0f} | {ours / reference:.2f}x |')
        print(f"| the reference `gymnasium.Env` | {reference:,.0f} | - |")
    elif args.sb3_steps > 0:
        print("(no SB3 rows: stable-baselines3 is not installed; pip install 'synjax[sb3]')")
    if args.compile_cache:
        (make_cold, cold), (make_warm, warm) = compile_cache_times()
        print(
            f"\nRiver-v0 rgb, first reset and step in a fresh process: {cold:.2f} s compiling "
            f"into a new persistent cache, {warm:.2f} s loading from it (import and make: "
            f"{make_cold:.2f} s, {make_warm:.2f} s)"
        )
    print(
        f"{time.perf_counter() - t0:.0f} s in all; load average {os.getloadavg()[0]:.2f} at the end"
    )
    return rows


if __name__ == "__main__":
    main()
