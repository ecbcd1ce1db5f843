"""Shared fixtures of the River tests."""

import json
from pathlib import Path

import numpy as np
import pytest

from synjax.envs.river import geometry

REFERENCE = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "river_spline_train.json"


@pytest.fixture(scope="session")
def reference_path() -> Path:
    if not REFERENCE.is_file():
        pytest.skip(f"reference river file absent: {REFERENCE}")
    return REFERENCE


def unity_like_export(river, spacing_m=8.0, seam_spacings=(1.2, 2.5, 5.0), per_span=4,
                      gap=(0.03, 0.0, 0.02)):
    """A river in the Unity export format, sampled the way the Unity exporter samples a spline.

    Control points are taken along `river`'s centreline (a `geometry.River`), `spacing_m` apart
    but closer together next to the seam (`seam_spacings`, growing away from it), and the last
    one lies `gap` off the first, as in the reference exports (so `p_N` misses `p_0` by a few
    cm). Each span of the closed Catmull-Rom spline through them is sampled at `per_span`
    uniform parameter steps, from the first control point to the last, so the segments next to
    the seam are short (short spans there, and the spline slows down near the nearly doubled
    point).
    """
    length = river.length
    near = np.cumsum(seam_spacings)
    inner = np.arange(near[-1] + spacing_m, length - near[-1] - spacing_m / 2, spacing_m)
    s = np.concatenate([[0.0], near, inner, length - near[::-1]])
    xyzw = np.concatenate([river.points, river.widths[:, None]], axis=1)
    ctrl = np.stack([np.interp(s, river.arclength, xyzw[:, j]) for j in range(4)], axis=1)
    ctrl = np.concatenate([ctrl, (ctrl[0] + np.array([*gap, 0.0]))[None]])
    u = np.arange(per_span * (len(ctrl) - 1) + 1) / per_span
    value, deriv = geometry.catmull_rom_closed(ctrl, u)
    value[-1] = ctrl[-1]
    tangents = deriv[:, :3] / np.linalg.norm(deriv[:, :3], axis=1, keepdims=True)
    normals = geometry.horizontal_normals(tangents)
    pts, half = value[:, :3], value[:, 3:4] / 2
    return {
        "spline_origin_world": [0.0, 0.0, 0.0],
        "points": pts.tolist(),
        "pointsUp": (pts + half * normals).tolist(),
        "pointsDown": (pts - half * normals).tolist(),
        "tangents": tangents.tolist(),
        "widths": value[:, 3].tolist(),
        "controlPoints_xyzw": ctrl.tolist(),
    }


@pytest.fixture(scope="session")
def short_seam_path(tmp_path_factory) -> Path:
    """The held-out river as a Unity-like export whose segments next to the seam are 0.2-0.4 m."""
    path = tmp_path_factory.mktemp("rivers") / "short_seam.json"
    path.write_text(json.dumps(unity_like_export(geometry.load_river("heldout"))))
    return path
