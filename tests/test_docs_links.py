"""Every relative link and image in the project's Markdown files points at a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _markdown_files() -> list[Path]:
    skip = {".venv", ".git", "runs", "results", "encoders"}  # outputs and tools, not docs
    return [p for p in ROOT.rglob("*.md") if p.relative_to(ROOT).parts[0] not in skip]


def test_relative_links_resolve():
    files = _markdown_files()
    assert any(p.name == "README.md" for p in files)
    broken = []
    for md in files:
        text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)  # code blocks hold no links
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor in the same page
            path = (md.parent / target.split("#", 1)[0]).resolve()
            if not path.exists():
                broken.append(f"{md.relative_to(ROOT)}: {target}")
    assert not broken, "broken links:\n" + "\n".join(broken)
