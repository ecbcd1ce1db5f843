"""Shared fixtures of the River tests."""

import json
from pathlib import Path

import pytest

from synjax.envs.river import geometry

REFERENCE = (
    Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "river_spline_train.json"
)


@pytest.fixture(scope="session")
def reference_path() -> Path:
    if not REFERENCE.is_file():
        pytest.skip(f"reference river file absent: {REFERENCE}")
    return REFERENCE


@pytest.fixture(scope="session")
def short_seam_path(tmp_path_factory) -> Path:
    """The held-out river as a Unity-like export whose segments next to the seam are 0.2-0.4 m."""
    path = tmp_path_factory.mktemp("rivers") / "short_seam.json"
    path.write_text(json.dumps(geometry.unity_like_export(geometry.load_river("heldout"))))
    return path
