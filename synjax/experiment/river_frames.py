"""The river's frames in the docs (`experiments/river_pictures.py`, `camera_quality.py`):
hand-picked camera poses, poses at the bridges, and a grid of images."""

from __future__ import annotations

import numpy as np

# (centreline index as a fraction of the loop, height above water, yaw offset from the tangent,
# metres back from the point): a mix of low and high, straight and turning, and the bridges.
POSES = [
    (0.02, 2.0, 0.0, 0.0),
    (0.15, 5.0, 0.0, 0.0),
    (0.30, 12.0, 15.0, 0.0),
    (0.45, 3.0, -20.0, 0.0),
    (0.60, 8.0, 0.0, 0.0),
    (0.80, 1.5, 10.0, 0.0),
]


def pose_state(env, frac=None, alt=3.0, yaw_off=0.0, back=0.0, index=None):
    """A state of `env` over its centreline: at `frac` of the loop (or segment `index`),
    `alt` above the water, `back` metres behind the point, facing along it plus `yaw_off`."""
    r = env.river
    i = int(round(frac * env.n_segments)) % env.n_segments if index is None else index
    t = r.tangents[i, [0, 2]] / np.linalg.norm(r.tangents[i, [0, 2]])
    p = r.points[i, [0, 2]] - back * t
    return env.make_state(p[0], p[1], alt, np.degrees(np.arctan2(t[0], t[1])) + yaw_off)


def bridge_poses(env) -> list:
    """Two states at each of `env`'s bridges: under the deck, and over its middle, turning."""
    poses = []
    for b in env.river.bridges:
        mid = (b.deck_bottom + b.deck_top) / 2
        poses.append(pose_state(env, index=b.index, alt=b.deck_bottom - 2.5, back=10.0))
        poses.append(pose_state(env, index=b.index, alt=mid + 1.0, back=9.0, yaw_off=12.0))
    return poses


def grid(images, cols: int) -> np.ndarray:
    """`images` (each (H, W, 3) uint8) in rows of `cols`, 4 white pixels apart."""
    h, w, _ = images[0].shape
    rows = -(-len(images) // cols)
    out = np.full((rows * (h + 4) - 4, cols * (w + 4) - 4, 3), 255, np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, cols)
        out[r * (h + 4) : r * (h + 4) + h, c * (w + 4) : c * (w + 4) + w] = img
    return out
