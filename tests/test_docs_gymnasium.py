"""Every Python block of docs/environments.md's "Through Gymnasium" section runs (the SB3 one
where stable-baselines3 is installed: the `sb3` extra)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")

DOC = Path(__file__).resolve().parents[1] / "docs" / "environments.md"


def _blocks() -> list[str]:
    text = DOC.read_text()
    start = text.index("\n## Through Gymnasium\n")
    end = text.find("\n## ", start + 1)
    return re.findall(r"```python\n(.*?)```", text[start : None if end < 0 else end], re.S)


BLOCKS = _blocks()


def test_the_section_has_its_snippets():
    assert len(BLOCKS) == 4  # the adapter, Gymnasium-vector, CleanRL-style, SB3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_snippet_runs(index):
    code = BLOCKS[index]
    if "stable_baselines3" in code:
        pytest.importorskip("stable_baselines3")
    exec(compile(code, f"{DOC.name}, Through Gymnasium, block {index}", "exec"), {})
