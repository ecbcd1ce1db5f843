"""Environment throughput: JAX (jit + vmap + lax.scan, gymnax auto-reset) vs a NumPy reference.

For each environment case and batch size it measures

* JAX: `n_envs` environments under `vmap`, `--steps` steps inside one jitted `lax.scan`, with
  random actions drawn inside the scan and gymnax's auto-reset; the compile time is reported
  apart; the run time is the best of `--repeats` (3) runs, each ended by `block_until_ready`.
* NumPy: the same work done the way a reference gym env runs: a Python loop over steps and
  environments, one `step(action)` at a time, random actions, `reset` on done. Its rate does
  not depend on the batch size, so it runs at most `--numpy-budget` env steps per measurement.

and prints env steps per second side by side with the ratio (JAX / NumPy).

    python benchmarks/env_throughput.py                    # batch 1 .. 4096, 1000 steps
    python benchmarks/env_throughput.py --quick            # a smoke run
    python benchmarks/env_throughput.py --steps 500 --batch-sizes 1,64,4096

Adding an environment: write a `Case` (a name plus a function returning the JAX step rate and
compile time for a batch size, and optionally a NumPy-reference rate function) and append it
to `CASES`.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnax.environments import spaces as gymnax_spaces

import synjax
from synjax.envs import cliff_circular
from synjax.envs.reference import CliffCircularNP


class RankResetCliffCircular(cliff_circular.CliffCircular):
    """CliffCircular with the earlier reset, kept for the side-by-side comparison: extra cliffs
    by the ranks of 60 uniform floats (a 60 x 60 comparison), the start by the argmax of 60 more,
    and gymnax's own `step` (which splits the key into a step key and a reset key). Its state
    is today's (the extra cliffs as cell indices; the earlier one carried the whole map)."""

    def reset_env(self, key, params):
        key_cliff, key_start = jax.random.split(key)
        u = jax.random.uniform(key_cliff, (cliff_circular.N_WALKABLE,))
        idx = jnp.arange(cliff_circular.N_WALKABLE)
        before = (u[None, :] < u[:, None]) | (
            (u[None, :] == u[:, None]) & (idx[None] < idx[:, None])
        )
        extra = before.sum(axis=1) < params.n_extra_cliffs
        walk = jnp.asarray(cliff_circular.WALKABLE_FLAT)
        cells = walk[jnp.nonzero(extra, size=params.n_extra_cliffs)[0]]
        g = jax.random.uniform(key_start, (cliff_circular.N_WALKABLE,))
        start = walk[jnp.argmax(jnp.where(extra, -1.0, g))]
        grid = cliff_circular.GRID
        state = cliff_circular.EnvState(
            pos=jnp.stack([start // grid, start % grid]).astype(jnp.int32),
            extra=cells,
            visited=jnp.zeros((cliff_circular.N_TRACK,), bool),
            time=jnp.int32(0),
        )
        return self.get_obs(state, params), state

    step = cliff_circular.environment.Environment.step


class CellByCellWindowCliffCircular(cliff_circular.CliffCircular):
    """CliffCircular with the previous observation, kept for the side-by-side comparison: the
    window's cells looked up one by one in the base-cliff map (today: one precomputed row)."""

    def get_obs(self, state, params=None, key=None):
        side = (params or self.default_params).obs_side
        cell = state.pos[0] * cliff_circular.GRID + state.pos[1]
        index = jnp.asarray(cliff_circular._window_index(side))[cell]
        return cliff_circular._is_cliff(index, state.extra).astype(jnp.float32)


@dataclasses.dataclass
class Result:
    case: str
    batch: int
    jax_rate: float  # env steps / s
    compile_s: float
    numpy_rate: float | None  # env steps / s, None if the case has no reference
    steps: int = 0  # scan length of the JAX run

    @property
    def ratio(self) -> float | None:
        return None if self.numpy_rate is None else self.jax_rate / self.numpy_rate


def batch_actions(space: Any, key: jax.Array, batch: int) -> jax.Array:
    """`batch` uniform random actions of `space` from one key: one draw for the whole batch
    where the space is `Discrete` (a vmap of `space.sample` over `batch` split keys hashes
    twice per env, as much as some envs' whole step), `space.sample` per env otherwise."""
    if isinstance(space, gymnax_spaces.Discrete):
        return jax.random.randint(key, (batch,), 0, space.n).astype(space.dtype)
    return jax.vmap(space.sample)(jax.random.split(key, batch))


def gymnax_rate(
    env_id: str,
    batch: int,
    steps: int,
    repeats: int = 3,
    auto_reset: bool = True,
    lazy: bool = False,
    env: Any = None,
    **make_kwargs,
) -> tuple[float, float]:
    """Env steps/s of `synjax.make(env_id, **make_kwargs)` under jit + vmap + scan, and compile s.

    `env` replaces the made env (its params are still `synjax.make`'s).
    `auto_reset=False` times `step_env` alone (no reset computed or selected each step;
    finished episodes just keep stepping): the cost of the dynamics without gymnax's reset.
    `lazy=True` times `step_lazy` (auto-reset with one observation per step, what the trainer
    uses; `synjax.envs.state_obs`) instead of gymnax's `step`.
    """
    made, params = synjax.make(env_id, **make_kwargs)
    env = made if env is None else env
    space = env.action_space(params)
    step = (env.step_lazy if lazy else env.step) if auto_reset else env.step_env

    def run(key):
        k_reset, k_run = jax.random.split(key)
        obs, states = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_reset, batch), params
        )

        def body(carry, k):
            states, total = carry
            k_act, k_step = jax.random.split(k)
            actions = batch_actions(space, k_act, batch)
            out = jax.vmap(step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, batch), states, actions, params
            )
            obs, states, reward = out[0], out[1], out[2]
            # Consume every observation value, so that XLA cannot drop the rendering as dead code.
            checksum = jnp.mean(obs.astype(jnp.float32)) * 1e-9
            return (states, total + reward.sum() + checksum), None

        (states, total), _ = jax.lax.scan(
            body, (states, jnp.float32(0)), jax.random.split(k_run, steps)
        )
        return total

    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(key).compile()
    compile_s = time.perf_counter() - t0
    compiled(key).block_until_ready()  # warm-up
    best = float("inf")
    for i in range(repeats):
        k = jax.random.key(i + 1)
        t0 = time.perf_counter()
        compiled(k).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best, compile_s


def cliff_numpy_rate(batch: int, steps: int, repeats: int = 3, budget: int = 50_000) -> float:
    """Env steps/s of the NumPy CliffCircular stepped one env at a time (Python loops)."""
    steps = max(1, min(steps, budget // batch))
    rng = np.random.default_rng(0)
    envs = [CliffCircularNP() for _ in range(batch)]
    for e in envs:
        e.reset(rng)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            for e in envs:
                _, _, terminated, truncated, _ = e.step(int(rng.integers(5)))
                if terminated or truncated:
                    e.reset(rng)
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best


@dataclasses.dataclass
class Case:
    """One environment to benchmark."""

    name: str
    jax_rate: Callable[[int, int, int], tuple[float, float]]  # (batch, steps, repeats)
    numpy_rate: Callable[[int, int, int, int], float] | None = None  # (+ budget)
    max_work: int | None = None  # cap on batch * steps per timed run (slow envs: fewer steps)

    def steps_for(self, batch: int, steps: int) -> int:
        if self.max_work is None:
            return steps
        return max(2, min(steps, self.max_work // batch))


CASES: list[Case] = [
    Case(
        "CliffCircular-v0",
        lambda b, s, r: gymnax_rate("CliffCircular-v0", b, s, r),
        cliff_numpy_rate,
    ),
    # The previous observation (a lookup per window cell), for the ratio.
    Case(
        "CliffCircular-v0 cell-by-cell window (before)",
        lambda b, s, r: gymnax_rate(
            "CliffCircular-v0", b, s, r, env=CellByCellWindowCliffCircular()
        ),
    ),
    # The earlier reset (60 x 60 rank comparison, gymnax's key split), for the ratio.
    Case(
        "CliffCircular-v0 rank reset (before)",
        lambda b, s, r: gymnax_rate("CliffCircular-v0", b, s, r, env=RankResetCliffCircular()),
    ),
    # Diagnostic: the dynamics alone, without the reset gymnax computes at every step.
    Case(
        "CliffCircular-v0 step_env only",
        lambda b, s, r: gymnax_rate("CliffCircular-v0", b, s, r, auto_reset=False),
    ),
    # River: the privileged state vector, and the camera at the CPU default and the paper's size.
    # gymnax's `step` renders twice per step (the step's and the reset's observation);
    # `step_lazy`, which the trainer and evaluation use, once.
    Case(
        "River-v0 state",
        lambda b, s, r: gymnax_rate("River-v0", b, s, r, obs_mode="state"),
        max_work=400_000,
    ),
    Case("River-v0 rgb 64x64", lambda b, s, r: gymnax_rate("River-v0", b, s, r), max_work=1_500),
    Case(
        "River-v0 rgb 64x64 step_lazy",
        lambda b, s, r: gymnax_rate("River-v0", b, s, r, lazy=True),
        max_work=4_000,
    ),
    Case(
        "River-v0 rgb 128x128",
        lambda b, s, r: gymnax_rate("River-v0", b, s, r, img_size=128),
        max_work=500,
    ),
    Case(
        "River-v0 rgb 128x128 step_lazy",
        lambda b, s, r: gymnax_rate("River-v0", b, s, r, lazy=True, img_size=128),
        max_work=1_000,
    ),
]


def run_benchmarks(
    cases: Sequence[Case],
    batch_sizes: Sequence[int],
    steps: int,
    repeats: int,
    numpy_budget: int,
    verbose: bool = True,
) -> list[Result]:
    results = []
    for case in cases:
        for b in batch_sizes:
            n = case.steps_for(b, steps)
            rate, compile_s = case.jax_rate(b, n, repeats)
            np_rate = None
            if case.numpy_rate is not None:
                np_rate = case.numpy_rate(b, n, repeats, numpy_budget)
            results.append(Result(case.name, b, rate, compile_s, np_rate, n))
            if verbose:
                print(f"  {case.name} batch {b}: done", flush=True)
    return results


def format_table(results: Sequence[Result], steps: int) -> str:
    """A Markdown table of the results."""
    lines = [
        "| env | batch | scan steps | JAX steps/s | compile (s) | NumPy steps/s | JAX / NumPy |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        np_rate = "-" if r.numpy_rate is None else f"{r.numpy_rate:,.0f}"
        ratio = "-" if r.ratio is None else f"{r.ratio:,.1f}x"
        lines.append(
            f"| {r.case} | {r.batch} | {r.steps} | {r.jax_rate:,.0f} | {r.compile_s:.2f} | {np_rate} "
            f"| {ratio} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[Result]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1000, help="scan length per run (JAX)")
    p.add_argument(
        "--batch-sizes",
        type=lambda s: [int(x) for x in s.split(",")],
        default=[1, 4, 16, 64, 256, 1024, 4096],
        help="comma-separated numbers of parallel envs",
    )
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the best is reported")
    p.add_argument(
        "--numpy-budget", type=int, default=50_000, help="max env steps per NumPy timing"
    )
    p.add_argument("--quick", action="store_true", help="100 steps, batch 1,64,1024, 1 repeat")
    p.add_argument(
        "--envs",
        default=None,
        help=f"comma-separated case names (default: all): {[c.name for c in CASES]}",
    )
    args = p.parse_args(argv)
    if args.quick:
        args.steps, args.batch_sizes, args.repeats, args.numpy_budget = 100, [1, 64, 1024], 1, 5000
    cases = CASES
    if args.envs:
        wanted = set(args.envs.split(","))
        cases = [c for c in CASES if c.name in wanted]
    print(
        f"jax {jax.__version__}, backend {jax.default_backend()} "
        f"({len(jax.devices())} device(s)), {platform.processor() or platform.machine()}, "
        f"steps {args.steps}, best of {args.repeats}",
        flush=True,
    )
    results = run_benchmarks(cases, args.batch_sizes, args.steps, args.repeats, args.numpy_budget)
    print(format_table(results, args.steps))
    return results


if __name__ == "__main__":
    main()
