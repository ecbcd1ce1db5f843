"""The tree as ruff leaves it: lint-clean and laid out by `ruff format` (no hand-packed lines)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    ruff = Path(sys.executable).with_name("ruff")
    if ruff.exists():
        return [str(ruff)]
    if shutil.which("ruff"):
        return ["ruff"]
    pytest.skip("ruff is not installed (the test extra installs it)")


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=["check", "format"])
def test_ruff_passes(command):
    out = subprocess.run(
        [*_ruff(), *command, "synjax", "tests", "experiments", "benchmarks"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_no_line_opts_out_of_the_formatter():
    marked = [
        f"{path.relative_to(ROOT)}:{i}"
        for folder in ("synjax", "tests", "experiments", "benchmarks")
        for path in sorted((ROOT / folder).rglob("*.py"))
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if "fmt: " + "skip" in line or "fmt: " + "off" in line
    ]
    assert not marked, marked
