"""What randomized looks cost: River-v0 `step_lazy` rgb in the canonical look and with
`randomize=True`, side by side in one process (each compiled once, then timed in turns).
Besides wall-clock steps/s, steps per second of the process's CPU time (both threads): on a
shared machine the other jobs move the wall clock more than the CPU time.

    python benchmarks/river_looks.py                       # 16 envs x 200 steps, 9 runs each
    python benchmarks/river_looks.py --steps 20 --repeats 2   # a smoke run
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

import synjax


def program(env, n_envs: int, n_steps: int, with_states: bool = False):
    """A jitted `(params, key) -> checksum` of `n_steps` random-action steps of `n_envs` envs
    (`with_states`: `(checksum, the last states)`); any observation shape."""

    def go(params, key):
        keys = jax.random.split(key, n_envs)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(states, k):
            k_act, k_step = jax.random.split(k)
            actions = jax.random.randint(k_act, (n_envs, 4), 0, 3)
            step = jax.vmap(env.step_lazy, in_axes=(0, 0, 0, None))
            obs, states, *_ = step(jax.random.split(k_step, n_envs), states, actions, params)
            return states, obs.reshape(n_envs, -1)[:, 0].astype(np.int32).sum()

        states, sums = jax.lax.scan(body, states, jax.random.split(key, n_steps))
        return (sums.sum(), states) if with_states else sums.sum()

    return jax.jit(go)


def timed_in_turns(cases: dict, n_env_steps: int, repeats: int):
    """`(compile_s, rates, cpu_rates)` of `cases` (`name -> (jitted fn, params)`, each called
    `fn(params, key)`): each compiled and run once, then `repeats` timed runs in turns; the
    rates are env steps per second of wall clock and of this process's CPU time."""
    compile_s = {}
    for name, (fn, params) in cases.items():
        t = time.perf_counter()
        jax.block_until_ready(fn(params, jax.random.PRNGKey(0)))
        compile_s[name] = time.perf_counter() - t
    rates = {name: [] for name in cases}
    cpu_rates = {name: [] for name in cases}
    for rep in range(repeats):
        for name, (fn, params) in cases.items():
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn(params, jax.random.PRNGKey(rep + 1)))
            rates[name].append(n_env_steps / (time.perf_counter() - t))
            cpu_rates[name].append(n_env_steps / (time.process_time() - c))
    return compile_s, rates, cpu_rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=16, help="envs stepped together (vmap)")
    ap.add_argument("--steps", type=int, default=200, help="steps a timed run scans")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--img-size", type=int, default=64)
    a = ap.parse_args()
    env, canonical = synjax.make("River-v0", img_size=a.img_size)
    _, randomized = synjax.make("River-v0", img_size=a.img_size, randomize=True)
    fn = program(env, a.envs, a.steps)
    cases = {"canonical": (fn, canonical), "randomize=True": (fn, randomized)}
    load = os.getloadavg()
    compile_s, rates, cpu_rates = timed_in_turns(cases, a.envs * a.steps, a.repeats)
    print(
        f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; after: "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    size = f"{a.img_size} x {a.img_size}"
    print(f"\nRiver-v0 step_lazy, rgb {size}, {a.envs} envs x {a.steps} steps, {a.repeats} runs:")
    print("| look | compile (s) | best steps/s | median steps/s | median steps per CPU s |")
    print("|---|---:|---:|---:|---:|")
    med = {n: sorted(r)[len(r) // 2] for n, r in rates.items()}
    cpu = {n: sorted(r)[len(r) // 2] for n, r in cpu_rates.items()}
    for name, r in rates.items():
        print(
            f"| {name} | {compile_s[name]:.1f} | {max(r):,.0f} | {med[name]:,.0f} | "
            f"{cpu[name]:,.0f} |"
        )
    best = {n: max(r) for n, r in rates.items()}
    ratio_best = best["randomize=True"] / best["canonical"]
    ratio_med = med["randomize=True"] / med["canonical"]
    ratio_cpu = cpu["randomize=True"] / cpu["canonical"]
    print(
        f"\nrandomized / canonical: best {ratio_best:.2f}x, median {ratio_med:.2f}x, "
        f"CPU time {ratio_cpu:.2f}x"
    )


if __name__ == "__main__":
    main()
