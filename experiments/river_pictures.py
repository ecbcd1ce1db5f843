"""Regenerate the River pictures in docs/river/: camera frames, top-down maps, a lap GIF.

    python experiments/river_pictures.py [--out docs/river] [--size 128] [--gif-size 96]

Writes, for the default and the held-out river: `frames_<river>.png` (a grid of camera frames
at hand-picked poses, at the paper's 128 x 128), `frames64_<river>.png` (the same at the CPU
default 64 x 64), `topdown_<river>.png` (the colour field with the scripted follower's lap);
for the default river `lap_default.gif` and `lap_strip_default.png` (the follower's lap seen by
its camera); and `topdown_reference.png` when ../shared/data/river_spline_train.json exists.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

import synjax
from synjax.envs.river import follower_action, render_topdown, write_episode_media
from synjax.experiment.river_frames import POSES, bridge_poses, grid, pose_state

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / ".." / "shared" / "data" / "river_spline_train.json"


def follower_lap(env, seed=0, steps=1000):
    """A follower episode from a reset: states (T, ...) up to the end, and the return."""
    params = synjax.envs.river.EnvParams(obs_mode="state", max_steps_in_episode=steps)

    @jax.jit
    def run(key):
        _, s = env.reset(key, params)

        def body(c, k):
            s, done = c
            _, s2, r, term, _ = env.step_env(k, s, follower_action(env, s), params)
            return (s2, done | term), (s, jnp.where(done, 0.0, r), done)

        _, (states, rewards, done) = jax.lax.scan(body, (s, False), jax.random.split(key, steps))
        return states, rewards, done

    states, rewards, done = run(jax.random.PRNGKey(seed))
    n = int(np.argmax(np.asarray(done))) if bool(np.asarray(done).any()) else steps
    states = jax.tree.map(lambda x: x[: n + 1], states)
    return states, float(np.asarray(rewards).sum()), n


def render_states(env, states, size):
    params = synjax.envs.river.EnvParams(img_height=size, img_width=size)
    f = jax.jit(jax.vmap(lambda s: env.render(s, params)))
    n = len(np.asarray(states.alt))
    out = []
    for start in range(0, n, 64):
        chunk = jax.tree.map(lambda x, a=start: x[a : a + 64], states)
        out.append(np.asarray(f(chunk)))
    return np.concatenate(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "river"))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--gif-size", type=int, default=96)
    ap.add_argument("--gif-every", type=int, default=3)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    for name in ("default", "heldout"):
        env, _ = synjax.make("River-v0", river=name)
        states = [pose_state(env, f, a, y, b) for f, a, y, b in POSES] + bridge_poses(env)[:2]
        batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
        for size, prefix in ((args.size, "frames"), (64, "frames64")):
            imgs = render_states(env, batch, size)
            Image.fromarray(grid(list(imgs), 4)).save(out / f"{prefix}_{name}.png")
        lap, ret, n = follower_lap(env, seed=1)
        xz = np.asarray(lap.pos)
        print(
            f"{name}: N={env.n_segments}, loop {env.river.length:.0f} m, follower lap "
            f"{n + 1} steps, return {ret:.4f}"
        )
        render_topdown(
            env,
            [xz],
            path=out / f"topdown_{name}.png",
            labels=["scripted follower"],
            title=f"River-{'v0' if name == 'default' else 'heldout-v0'}: {name} river, "
            f"{env.river.length:.0f} m, N = {env.n_segments}",
        )
        if name == "default":
            frames = render_states(env, lap, args.gif_size)
            write_episode_media(
                frames,
                out / "lap_default.gif",
                out / "lap_strip_default.png",
                every=args.gif_every,
                fps=15,
                strip_frames=8,
            )
    if REFERENCE.is_file():
        env, _ = synjax.make("River-file-v0", river_path=str(REFERENCE))
        lap, ret, n = follower_lap(env, seed=1)
        print(f"reference: N={env.n_segments}, follower lap {n + 1} steps, return {ret:.4f}")
        render_topdown(
            env,
            [np.asarray(lap.pos)],
            path=out / "topdown_reference.png",
            labels=["scripted follower"],
            title="The reference training river (Unity export), N = 152",
        )
    for p in sorted(out.iterdir()):
        print(
            f"{p.relative_to(ROOT) if p.is_relative_to(ROOT) else p}  {p.stat().st_size / 1e3:.0f} kB"
        )


if __name__ == "__main__":
    main()
