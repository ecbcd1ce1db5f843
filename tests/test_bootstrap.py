"""bootstrap.sh finds a Python >= 3.12 as a new user's machine offers it (fake PATHs)."""

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "bootstrap.sh"
TOOLS = ("bash", "cat", "cut", "dirname", "env", "grep", "sort")


def _script(path: Path, body: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


@pytest.fixture
def bin_dir(tmp_path):
    """A PATH holding only the shell tools the script needs (no Python at all)."""
    d = tmp_path / "bin"
    d.mkdir()
    for tool in TOOLS:
        found = shutil.which(tool)
        if found is None:
            pytest.skip(f"{tool} not found")
        (d / tool).symlink_to(found)
    return d


def _find(bin_dir, **env):
    return subprocess.run(
        ["bash", str(SCRIPT), "--print-python"],
        capture_output=True,
        text=True,
        timeout=30,
        env={"PATH": str(bin_dir), "HOME": str(bin_dir.parent), **env},
    )


def test_no_python_at_all_says_what_to_install(bin_dir):
    _script(bin_dir / "python3", "exit 1")  # an older Python: the version check fails
    out = _find(bin_dir)
    assert out.returncode == 1 and out.stdout == ""
    assert "needs Python >= 3.12" in out.stderr and "pyenv install 3.12" in out.stderr


def test_python312_on_the_path(bin_dir):
    (bin_dir / "python3.12").symlink_to(sys.executable)
    out = _find(bin_dir)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(bin_dir / "python3.12")


def test_pyenv_with_an_older_global_version(bin_dir, tmp_path):
    # The shim of a version that is installed but not selected fails, as pyenv's does.
    _script(bin_dir / "python3.12", "echo 'pyenv: python3.12: command not found' >&2; exit 127")
    _script(bin_dir / "python3", "exit 1")  # the global 3.11
    root = tmp_path / "pyenv"
    for version in ("3.11.7", "3.13.0"):
        _script(root / "versions" / version / "bin" / "python", "exit 1")
    good = root / "versions" / "3.12.1" / "bin" / "python"
    good.parent.mkdir(parents=True)
    good.symlink_to(sys.executable)
    _script(
        bin_dir / "pyenv",
        f"""case "$1" in
  root) echo {root} ;;
  versions) printf '3.11.7\\n3.13.0\\n3.12.1\\nsystem\\n' ;;
esac""",
    )
    out = _find(bin_dir)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(good)


def test_explicit_interpreter(bin_dir):
    out = _find(bin_dir, SYNJAX_PYTHON=sys.executable)
    assert out.returncode == 0 and out.stdout.strip() == sys.executable
    out = _find(bin_dir, SYNJAX_PYTHON=str(bin_dir / "missing"))
    assert out.returncode == 1 and "SYNJAX_PYTHON" in out.stderr


def test_readme_and_ci_use_the_script():
    root = SCRIPT.parent
    readme = (root / "README.md").read_text()
    assert "./bootstrap.sh && .venv/bin/python -m synjax.train" in readme
    assert "./bootstrap.sh test && .venv/bin/python -m pytest" in readme
    assert "./bootstrap.sh test && .venv/bin/python -m pytest" in (root / ".ci" / "run").read_text()
    assert os.access(SCRIPT, os.X_OK)
