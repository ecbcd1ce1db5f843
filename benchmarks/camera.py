"""The River camera's speed, both methods side by side in one run: frames/s and env steps/s.

    python benchmarks/camera.py [--envs 64] [--steps 20] [--rounds 3] [--size 64]
                                [--encoder encoders/river-v0-64]

For each camera method (`synjax.envs.river.render`: "profiles", the default, and "march", the
per-pixel march it replaced): `Renderer.render` vmapped over `--envs` poses (reset states),
then a jitted `lax.scan` of `--steps` vmapped `env.step_lazy` calls with random actions
(auto-reset included: what the trainer's rollouts and evaluations run) on `rgb` observations
and, when the encoder exists, on `latent` ones. The cases run round-robin for `--rounds`
rounds after a compile-and-run each, and every case reports its best round, so that a busy
minute on a shared machine slows both methods alike; the load average is printed with them.
Results: docs/vision.md ("The camera").
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax

import synjax
from synjax.envs.river.render import CAMERA_METHODS
from synjax.vision.bench_latent import rollout_fn


def render_fn(env, params, n_envs: int):
    """Renders of `n_envs` reset states: a jitted function of a key."""

    @jax.jit
    def run(key):
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n_envs), params)
        pos, yaw = jax.vmap(env.camera_pose)(state)
        return jax.vmap(lambda p, y: env.renderer.render(p, y, params.img_height,
                                                         params.img_width))(pos, yaw)

    return run


def reset_fn(env, params, n_envs: int):
    """The resets alone, to subtract from `render_fn`'s time."""

    @jax.jit
    def run(key):
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n_envs), params)
        return jax.vmap(env.camera_pose)(state)

    return run


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--encoder", default="encoders/river-v0-64")
    a = ap.parse_args(argv)

    cases = []  # (label, function, env steps or frames per call)
    for method in CAMERA_METHODS:
        env, params = synjax.make("River-v0", obs_mode="rgb", img_size=a.size, camera=method)
        cases.append((f"{method:8s} render only (frames/s)", render_fn(env, params, a.envs),
                      reset_fn(env, params, a.envs), a.envs))
        cases.append((f"{method:8s} rgb step_lazy (env steps/s)",
                      rollout_fn(env, params, a.envs, a.steps, lazy=True), None,
                      a.envs * a.steps))
        if Path(a.encoder).exists():
            lat, lat_params = synjax.make("River-v0", obs_mode="latent", encoder_path=a.encoder,
                                          camera=method)
            cases.append((f"{method:8s} latent step_lazy (env steps/s)",
                          rollout_fn(lat, lat_params, a.envs, a.steps, lazy=True), None,
                          a.envs * a.steps))
    best = {}
    for _label, fn, base, _ in cases:  # compile and run once
        jax.block_until_ready(fn(jax.random.key(0)))
        if base is not None:
            jax.block_until_ready(base(jax.random.key(0)))
    for r in range(a.rounds):
        for label, fn, base, _ in cases:
            t0 = time.perf_counter()
            jax.block_until_ready(fn(jax.random.key(r + 1)))
            t = time.perf_counter() - t0
            if base is not None:  # the frames' own time: minus the resets that made the poses
                t0 = time.perf_counter()
                jax.block_until_ready(base(jax.random.key(r + 1)))
                t -= time.perf_counter() - t0
            best[label] = min(best.get(label, float("inf")), t)
    print(f"River-v0 {a.size}x{a.size}, {a.envs} envs, best of {a.rounds} rounds; load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    rates = {label: n / best[label] for label, _, _, n in cases}
    for label, *_ in cases:
        method, rest = label.split(maxsplit=1)
        other = f"{'march':8s} {rest}"
        ratio = "" if method == "march" or other not in rates else \
            f"  ({rates[label] / rates[other]:.1f}x march)"
        print(f"  {label:44s} {rates[label]:10,.0f}{ratio}", flush=True)


if __name__ == "__main__":
    main()
