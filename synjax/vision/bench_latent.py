"""Step rate of the `latent` observation mode vs `rgb` (same env, same image size): a jitted
`lax.scan` of vmapped `env.step` (and `env.step_lazy`) calls with random actions, best of
`--repeats`. Figures and command: docs/vision.md#the-encoders-step-rate-measured-with-the-renderer-before-terrain-profiles
"""

from __future__ import annotations

import argparse
import time

import jax

import synjax


def rollout_fn(env, params, n_envs: int, n_steps: int, lazy: bool = False):
    space = env.action_space(params)
    step = env.step_lazy if lazy else env.step

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n_envs), params)

        def body(state, k):
            k_act, k_step = jax.random.split(k)
            acts = jax.vmap(space.sample)(jax.random.split(k_act, n_envs))
            obs, state, r, term, trunc, _ = jax.vmap(step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, n_envs), state, acts, params
            )
            return state, obs.sum()

        _, s = jax.lax.scan(body, state, jax.random.split(k_run, n_steps))
        return s

    return run


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="River-v0")
    ap.add_argument("--encoder", required=True)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    lat_env, lat_params = synjax.make(args.env, obs_mode="latent", encoder_path=args.encoder)
    s = lat_params.inner.img_height
    rgb_env, rgb_params = synjax.make(args.env, obs_mode="rgb", img_size=s)
    cases = [
        (name, env, params, lazy)
        for name, env, params in (("rgb", rgb_env, rgb_params), ("latent", lat_env, lat_params))
        for lazy in (False, True)
    ]
    for name, env, params, lazy in cases:
        run = rollout_fn(env, params, args.envs, args.steps, lazy)
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(0)))
        t_first = time.perf_counter() - t0
        best = float("inf")
        for i in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(run(jax.random.key(i + 1)))
            best = min(best, time.perf_counter() - t0)
        n = args.envs * args.steps
        how = "step_lazy" if lazy else "step     "
        print(
            f"{name:6s} {s}x{s} {how}: {args.envs} envs x {args.steps} steps in {best:.2f} s "
            f"= {n / best:,.0f} env steps/s (first call with compile {t_first:.1f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
