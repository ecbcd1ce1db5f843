"""The randomized looks of the River camera: one pose under 16 draws, beside the canonical look.

    python experiments/river_looks.py [--out docs/river/looks_grid.png] [--size 128] [--seed 0]

Writes a 4 x 4 grid of camera frames of one pose on the default river, each under a look drawn
from the default ranges (`synjax.make("River-v0", randomize=True)`), and
`looks_canonical.png` beside it (the same pose in the canonical look).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np
from PIL import Image

import synjax
from synjax.envs.river.looks import draw_look
from synjax.experiment.river_frames import grid, pose_state

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "river" / "looks_grid.png"))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--draws", type=int, default=16)
    a = ap.parse_args()
    env, params = synjax.make("River-v0", img_size=a.size)
    _, random = synjax.make("River-v0", img_size=a.size, randomize=True)
    state = pose_state(env, frac=0.3, alt=4.0)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.draws)
    batch = jax.vmap(lambda k: draw_look(k, random.looks))(keys)
    frames = jax.jit(jax.vmap(lambda look: env.render(state.replace(look=look), params)))(batch)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(grid(list(np.asarray(frames)), cols=4)).save(out)
    canonical = np.asarray(jax.jit(lambda s: env.render(s, params))(state))
    Image.fromarray(canonical).save(out.with_name("looks_canonical.png"))
    print(f"wrote {out} and {out.with_name('looks_canonical.png')}")


if __name__ == "__main__":
    main()
