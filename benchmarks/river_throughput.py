"""River environment throughput: env steps/s inside jit + vmap + lax.scan with gymnax auto-reset.

    python benchmarks/river_throughput.py            # the full sweep (batch 1 .. 1024)
    python benchmarks/river_throughput.py --quick    # a smaller sweep

Observations: `state` (the privileged vector) and `rgb` at 64 x 64 (the CPU default) and
128 x 128 (the paper's preset). Random MultiDiscrete actions are drawn inside the scan; every
step runs `env.step` (gymnax's auto-reset, so a reset, and in `rgb` mode a second render, is
computed every step). Compile time is reported apart from the timed run (the best of `--repeats`
runs of the compiled function). The scan length per configuration is chosen so that each timed
run covers about `--work` env steps (fewer for images), at least 2 scan steps.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp

import synjax

MODES = {"state": dict(obs_mode="state"), "rgb64": dict(img_size=64), "rgb128": dict(img_size=128)}
WORK = {"state": 400_000, "rgb64": 1_500, "rgb128": 500}


def make_runner(env, params, n_envs, n_steps):
    space = env.action_space(params)

    def run(key):
        keys = jax.random.split(key, n_envs)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, k):
            states, total = carry
            k_act, k_step = jax.random.split(k)
            actions = jax.vmap(space.sample)(jax.random.split(k_act, n_envs))
            obs, states, reward, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, n_envs), states, actions, params
            )
            # Consume every observation value so no part of it is optimised away.
            checksum = jnp.mean(obs.astype(jnp.float32)) * 1e-9
            return (states, total + reward.sum() + checksum), None

        (states, total), _ = jax.lax.scan(body, (states, 0.0), jax.random.split(key, n_steps))
        return total

    return jax.jit(run)


def measure(mode, n_envs, work, repeats):
    env, params = synjax.make("River-v0", **MODES[mode])
    n_steps = max(2, int(round(work / n_envs)))
    run = make_runner(env, params, n_envs, n_steps)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    run = run.lower(key).compile()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        run(jax.random.PRNGKey(r + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return n_steps, compile_s, n_envs * n_steps / best


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="batches 1, 16, 256 (64 for images)")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--batches", nargs="+", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--work", type=float, default=1.0, help="scale the steps per timed run")
    args = ap.parse_args()
    # Warm the world raster once (rgb modes) so its NumPy build is not counted as compile time.
    env, _ = synjax.make("River-v0")
    if any(m.startswith("rgb") for m in args.modes):
        _ = env.renderer
    print(f"# River-v0 (default river, N = {env.n_segments}); jax {jax.__version__}, "
          f"{jax.devices()[0].platform}, {os.cpu_count()} CPUs, {platform.processor() or ''}")
    print(f"{'obs':>7} {'batch':>6} {'scan':>6} {'compile s':>10} {'steps/s':>12}")
    for mode in args.modes:
        if args.batches:
            batches = args.batches
        elif args.quick:
            batches = [1, 16, 256] if mode == "state" else [1, 16, 64]
        else:
            batches = [1, 4, 16, 64, 256, 1024]
        for b in batches:
            n_steps, c, sps = measure(mode, b, WORK[mode] * args.work, args.repeats)
            print(f"{mode:>7} {b:>6} {n_steps:>6} {c:>10.1f} {sps:>12,.0f}", flush=True)


if __name__ == "__main__":
    main()
