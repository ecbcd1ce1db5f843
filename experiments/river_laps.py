"""Lap counts of the scripted follower and pilot on each river (state observations).

    python experiments/river_laps.py                     # shipped rivers and a short-seam river
    python experiments/river_laps.py --reference ../shared/data/river_spline_train.json

Per river: the centreline follower (`synjax.envs.river.follower_action`) from `--starts` reset
starts for up to `--steps` steps (laps, starts that visited every segment, mean return), and the
scripted pilot's whole episodes (`pilot_lap_stats`, `--episodes`, mistakes on). The short-seam
river is the held-out river as a Unity-like export whose segments next to the seam are 0.2-0.3
m long (`geometry.unity_like_export`), with a bridge at a bend: the case the seam rule decides.
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

import synjax
from synjax.data.river_demonstrator import pilot_lap_stats
from synjax.envs.river import geometry
from synjax.envs.river.env import EVENT_LAP
from synjax.envs.river.follower import follower_episodes
from synjax.envs.river.pilot import PilotConfig

BEND_BRIDGE = [{"at": [74.0, 22.0]}]  # a bend of the held-out river


def follower_laps(env, params, key, n_starts: int, n_steps: int) -> dict:
    """The follower from `n_starts` resets: laps, full visits, mean return."""
    ret, _, event, visited = map(
        np.asarray, follower_episodes(env, params, jax.random.split(key, n_starts), n_steps)
    )
    return {
        "laps": int((event == EVENT_LAP).sum()),
        "all_segments": int((visited == env.n_segments).sum()),
        "mean_return": float(ret.mean()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--starts", type=int, default=64)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--reference", default=None, help="a Unity export (the reference river)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    tmp = Path(tempfile.mkdtemp())
    short = tmp / "short_seam.json"
    short.write_text(json.dumps(geometry.unity_like_export(geometry.load_river("heldout"))))
    rivers = {
        "River-v0": ("River-v0", {}),
        "River-heldout-v0": ("River-heldout-v0", {}),
        "short-seam held-out export": (
            "River-file-v0",
            {"river_path": str(short), "bridges": BEND_BRIDGE},
        ),
    }
    if args.reference:
        rivers["reference file"] = ("River-file-v0", {"river_path": args.reference})
    print(
        "| river | N | shortest seam segment (m) | follower laps | follower, every segment "
        "visited | follower mean return | pilot laps | pilot failures |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, (env_id, kw) in rivers.items():
        env, params = synjax.make(env_id, obs_mode="state", **kw)
        seg = np.diff(env.river.arclength)
        f = follower_laps(env, params, jax.random.PRNGKey(5), args.starts, args.steps)
        st = pilot_lap_stats(jax.random.PRNGKey(1), env, params, PilotConfig(), args.episodes)
        print(
            f"| {name} | {env.n_segments} | {min(seg[0], seg[-1]):.2f} | {f['laps']}/{args.starts} "
            f"| {f['all_segments']}/{args.starts} | {f['mean_return']:.3f} "
            f"| {st['laps']}/{st['episodes']} | {st['failures'] or 'none'} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
