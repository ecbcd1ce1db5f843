"""The River camera's two methods, picture against picture: docs/vision/camera_*.png and a table.

    python experiments/camera_quality.py [--out docs/vision] [--resets 256]

For the default and the held-out river: the frames of docs/environments.md (the hand-picked
poses of `experiments/river_pictures.py` and two bridge poses) at 128 x 128 and 64 x 64, drawn
by the per-pixel march (`camera="march"`, the renderer before terrain profiles) and by terrain
profiles (`camera="profiles"`, the default), with their per-pixel difference (amplified 4x)
below them; and the difference over `--resets` start states (random resets, key 0) at 64 x 64.
Both are also compared with a fine reference (the march with 512 samples a ray and 10
bisection steps). Printed as a markdown table: mean absolute error per channel (grey levels,
0-255), the share of pixels off by more than 32 levels in some channel, and the worst frame's
mean absolute error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

import synjax
from synjax.envs.river.render import Renderer
from synjax.experiment.river_frames import POSES, bridge_poses, grid, pose_state

ROOT = Path(__file__).resolve().parents[1]


def stats(a: np.ndarray, b: np.ndarray) -> dict:
    """Differences between two batches of uint8 images (N, H, W, 3)."""
    d = np.abs(a.astype(int) - b.astype(int))
    return {
        "mae": d.reshape(-1, 3).mean(0),
        "over32": float(np.mean(d.max(-1) > 32)),
        "worst": float(d.reshape(len(d), -1).mean(1).max()),
    }


def row(label: str, s: dict) -> str:
    r, g, b = s["mae"]
    return (
        f"| {label} | {r:.2f} / {g:.2f} / {b:.2f} | {100 * s['over32']:.1f}% | {s['worst']:.2f} |"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "vision"))
    ap.add_argument("--resets", type=int, default=256)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        "| frames | method vs | MAE per channel (R / G / B) | pixels off > 32 | worst frame MAE |"
    )
    print("|---|---|---|---|---|")
    for name in ("default", "heldout"):
        env, _ = synjax.make("River-v0", river=name)
        renderers = {
            "march": Renderer(env.world, method="march"),
            "profiles": Renderer(env.world, method="profiles"),
            "fine": Renderer(env.world, method="march", n_march=512, n_bisect=10),
        }
        docs = [pose_state(env, f, al, y, b) for f, al, y, b in POSES] + bridge_poses(env)[:2]
        docs = jax.tree.map(lambda *x: jnp.stack(x), *docs)
        keys = jax.random.split(jax.random.key(0), a.resets)
        _, resets = jax.jit(jax.vmap(env.reset))(keys)
        for label, states, sizes in (
            (f"{name}: docs poses", docs, (128, 64)),
            (f"{name}: {a.resets} resets", resets, (64,)),
        ):
            pos, yaw = jax.vmap(env.camera_pose)(states)
            for size in sizes:
                imgs = {}
                for method, renderer in renderers.items():
                    fn = jax.jit(lambda p, y, r=renderer, s=size: r.render_batch(p, y, s, s))
                    imgs[method] = np.concatenate(
                        [
                            np.asarray(fn(pos[k : k + 64], yaw[k : k + 64]))
                            for k in range(0, len(pos), 64)
                        ]
                    )
                print(
                    row(
                        f"{label}, {size} x {size} | profiles vs march",
                        stats(imgs["profiles"], imgs["march"]),
                    )
                )
                for method in ("march", "profiles"):
                    print(
                        row(
                            f"{label}, {size} x {size} | {method} vs fine",
                            stats(imgs[method], imgs["fine"]),
                        )
                    )
                if label.endswith("docs poses"):
                    diff = np.abs(imgs["profiles"].astype(int) - imgs["march"].astype(int))
                    diff = np.clip(diff * 4, 0, 255).astype(np.uint8)
                    rows = [
                        grid(list(imgs["march"]), len(imgs["march"])),
                        grid(list(imgs["profiles"]), len(imgs["profiles"])),
                        grid(list(diff), len(diff)),
                    ]
                    gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
                    picture = np.concatenate([rows[0], gap, rows[1], gap, rows[2]])
                    path = out / f"camera_{name}_{size}.png"
                    Image.fromarray(picture).save(path)
                    print(f"<!-- wrote {path} -->")


if __name__ == "__main__":
    main()
