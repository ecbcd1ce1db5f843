"""Shared fixtures of the River tests."""

from pathlib import Path

import pytest

REFERENCE = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "river_spline_train.json"


@pytest.fixture(scope="session")
def reference_path() -> Path:
    if not REFERENCE.is_file():
        pytest.skip(f"reference river file absent: {REFERENCE}")
    return REFERENCE
