"""The docs stand on their own: nothing points outside the repository, every cited doc and
section of docs/semantics.md exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CODE_DIRS = ("rangeswarm", "agents", "channel", "viz", "bench", "deploy", "tests")


def texts() -> dict[str, str]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for d in CODE_DIRS:
        files += sorted((ROOT / d).rglob("*.py"))
    return {str(f.relative_to(ROOT)): f.read_text() for f in files if f != Path(__file__)}


def test_nothing_points_outside_the_repository() -> None:
    outside = re.compile(r"\bshared/|\bDESIGN\b|\bNOTES\.md\b|paper\.tex")
    hits = [f"{name}:{n}: {line.strip()}" for name, text in texts().items()
            for n, line in enumerate(text.splitlines(), 1) if outside.search(line)]
    assert hits == []


def test_cited_docs_exist() -> None:
    cited = {m for text in texts().values() for m in re.findall(r"docs/[\w-]+\.md", text)}
    assert cited  # the pattern finds something
    assert sorted(c for c in cited if not (ROOT / c).is_file()) == []


def test_cited_sections_of_the_semantics_exist() -> None:
    semantics = (ROOT / "docs" / "semantics.md").read_text()
    headings = set(re.findall(r"^## (§\d+)\b", semantics, flags=re.M))
    cited = set()
    for text in texts().values():
        for ref in re.findall(r"docs/semantics\.md (§[\d§, -]+)", text):
            cited |= {f"§{n}" for n in re.findall(r"\d+", ref)}
    assert cited and headings
    assert sorted(cited - headings) == []
