"""The River camera's speed, both methods side by side in one run: frames/s and env steps/s.

    python benchmarks/camera.py [--envs 64] [--steps 20] [--rounds 3] [--size 64]
                                [--encoder synjax/vision/encoders/river-v0-64]
    python benchmarks/camera.py --profile     # where a frame's time goes, per method

For each camera method (`synjax.envs.river.render`: "profiles", the default, and "march", the
per-pixel march it replaced): `Renderer.render` vmapped over `--envs` poses (reset states),
then a jitted `lax.scan` of `--steps` vmapped `env.step_lazy` calls with random actions
(auto-reset included: what the trainer's rollouts and evaluations run) on `rgb` observations
and, when the encoder exists, on `latent` ones. The cases run round-robin for `--rounds`
rounds after a compile-and-run each, and every case reports its best round, so that a busy
minute on a shared machine slows both methods alike; the load average is printed with them.
`--profile` instead times each method's stages on the same poses (the terrain hits alone, the
bridge boxes alone, the whole `render_batch`; colour and shading are the rest), the same way.
Results: docs/vision.md ("The camera").
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from pathlib import Path

import jax

import synjax
from synjax.envs.river.render import CAMERA_METHODS, camera_tables
from synjax.vision.bench_latent import rollout_fn


def poses_fn(env, params, n_envs: int):
    """Camera poses of `n_envs` reset states: a function of a key (to jit)."""

    def poses(key):
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n_envs), params)
        return jax.vmap(env.camera_pose)(state)

    return poses


def render_fn(env, params, n_envs: int):
    """Renders of `n_envs` reset states: a jitted function of a key."""
    poses = poses_fn(env, params, n_envs)

    @jax.jit
    def run(key):
        return jax.vmap(
            lambda p, y: env.renderer.render(p, y, params.img_height, params.img_width)
        )(*poses(key))

    return run


def stage_fns(env, params, n_envs: int) -> dict:
    """Jitted stages of `Renderer.render_batch` on `n_envs` reset poses (name -> function of
    nothing)."""
    h, w = params.img_height, params.img_width
    renderer = env.renderer
    pos, yaw = poses_fn(env, params, n_envs)(jax.random.key(0))
    tables = camera_tables(h, w, renderer.planes_per_column, renderer.n_profile)

    def terrain(o, y):
        dx, dy, dz = renderer._ray_components(y, h, w)
        if renderer.method == "profiles":
            return renderer._profiles(o, y, dx, dy, dz, tables)
        return renderer._march(o, dx, dy, dz)

    def boxes(o, y):
        return renderer._boxes_hit(o, *renderer._ray_components(y, h, w))

    fns = {
        "terrain hits": terrain,
        "bridge boxes": boxes,
        "whole frame": lambda o, y: renderer.render_batch(o, y, h, w),
    }
    return {name: functools.partial(jax.jit(fn), pos, yaw) for name, fn in fns.items()}


def profile(a) -> None:
    stages = {}
    for method in CAMERA_METHODS:
        env, params = synjax.make("River-v0", obs_mode="rgb", img_size=a.size, camera=method)
        for name, fn in stage_fns(env, params, a.envs).items():
            jax.block_until_ready(fn())
            stages[method, name] = fn
    best = dict.fromkeys(stages, float("inf"))
    for _ in range(a.rounds):
        for k, fn in stages.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            best[k] = min(best[k], time.perf_counter() - t0)
    print(
        f"River-v0 {a.size}x{a.size}, {a.envs} frames, best of {a.rounds} rounds (ms per "
        f"batch); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    for method in CAMERA_METHODS:
        whole = best[method, "whole frame"]
        parts = {
            "terrain hits": best[method, "terrain hits"],
            "bridge boxes": best[method, "bridge boxes"],
        }
        parts["colour and shading (the rest)"] = whole - sum(parts.values())
        cells = ", ".join(f"{k} {v * 1e3:.1f} ({v / whole:.0%})" for k, v in parts.items())
        print(f"  {method:8s} whole frame {whole * 1e3:.1f} ms: {cells}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--encoder", default="synjax/vision/encoders/river-v0-64")
    ap.add_argument("--profile", action="store_true", help="time each method's stages instead")
    a = ap.parse_args(argv)
    if a.profile:
        return profile(a)

    cases = []  # (label, function, env steps or frames per call)
    for method in CAMERA_METHODS:
        env, params = synjax.make("River-v0", obs_mode="rgb", img_size=a.size, camera=method)
        cases.append(
            (
                f"{method:8s} render only (frames/s)",
                render_fn(env, params, a.envs),
                jax.jit(poses_fn(env, params, a.envs)),
                a.envs,
            )
        )
        cases.append(
            (
                f"{method:8s} rgb step_lazy (env steps/s)",
                rollout_fn(env, params, a.envs, a.steps, lazy=True),
                None,
                a.envs * a.steps,
            )
        )
        if Path(a.encoder).exists():
            lat, lat_params = synjax.make(
                "River-v0", obs_mode="latent", encoder_path=a.encoder, camera=method
            )
            cases.append(
                (
                    f"{method:8s} latent step_lazy (env steps/s)",
                    rollout_fn(lat, lat_params, a.envs, a.steps, lazy=True),
                    None,
                    a.envs * a.steps,
                )
            )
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
    print(
        f"River-v0 {a.size}x{a.size}, {a.envs} envs, best of {a.rounds} rounds; load average "
        f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    rates = {label: n / best[label] for label, _, _, n in cases}
    for label, *_ in cases:
        method, rest = label.split(maxsplit=1)
        other = f"{'march':8s} {rest}"
        ratio = (
            ""
            if method == "march" or other not in rates
            else f"  ({rates[label] / rates[other]:.1f}x march)"
        )
        print(f"  {label:44s} {rates[label]:10,.0f}{ratio}", flush=True)


if __name__ == "__main__":
    main()
