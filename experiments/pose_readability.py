"""How much of a pose a frame shows: a ridge fit from 16 x 16 (block-averaged) camera frames
of fresh resets to the lateral offset and sin(heading error), river-relative (the `state`
observation's entries 1 and 2) and view-relative (`synjax.vision.vae.view_pose`, what a
pose-fit VAE's latent learns), and each one's R2 on held-out frames (docs/vision.md, "A
latent with the pose in it").

    python experiments/pose_readability.py                  # 3,000 frames, 100 training rivers
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import synjax
from synjax.vision.vae import view_pose


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--held-out", type=int, default=500, help="frames the fit does not see")
    p.add_argument("--rivers", type=int, default=100)
    p.add_argument("--ridge", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=3)
    a = p.parse_args(argv)
    env, params = synjax.make("River-procgen-v0", obs_mode="rgb", n_rivers=a.rivers, randomize=True)

    def one(key, params):
        obs, state = env.reset(key, params)
        return obs, env.state_vector(state, params)

    reset = jax.jit(jax.vmap(one, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.frames)
    parts = [reset(keys[i : i + 500], params) for i in range(0, a.frames, 500)]
    frames = np.concatenate([np.asarray(f) for f, _ in parts]).astype(np.float32) / 255.0
    state = np.concatenate([np.asarray(s) for _, s in parts])
    n, h, w, _ = frames.shape
    x = frames.reshape(n, 16, h // 16, 16, w // 16, 3).mean((2, 4)).reshape(n, -1)
    x = np.concatenate([x, np.ones((n, 1))], 1)
    fit, test = slice(0, n - a.held_out), slice(n - a.held_out, n)
    labels = {
        "river-relative (state entries 1, 2)": state[:, 1:3],
        "view-relative (view_pose)": np.asarray(view_pose(state)),
    }
    print(f"{n} frames of {a.rivers} training rivers (randomized looks), {a.held_out} held out:")
    print("| labels | R2 lateral offset | R2 sin(heading error) |")
    print("|---|---:|---:|")
    for name, y in labels.items():
        gram = x[fit].T @ x[fit] + a.ridge * np.eye(x.shape[1])
        pred = x[test] @ np.linalg.solve(gram, x[fit].T @ y[fit])
        r2 = 1 - ((pred - y[test]) ** 2).mean(0) / y[test].var(0)
        print(f"| {name} | {r2[0]:.3f} | {r2[1]:.3f} |")


if __name__ == "__main__":
    main()
