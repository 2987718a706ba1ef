"""The docs stand on their own: nothing points outside the repository, every cited doc and
section of docs/semantics.md exists."""

from __future__ import annotations

import importlib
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


def _resolves(dotted: str) -> bool:
    """Whether ``dotted`` names a module of the project, or an attribute of one."""
    parts = dotted.split(".")
    if parts[0] != "rangeswarm":
        parts = ["rangeswarm", *parts]  # agents, channel, viz: linked into the package
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            if not hasattr(obj, name):
                return False
            obj = getattr(obj, name)
        return True
    return False


def test_every_module_path_the_docs_name_exists() -> None:
    """A code path in backquotes (``rangeswarm.engine.steplog``, ``channel.emulate``) and a
    file path (``rangeswarm/engine/steplog.py``) in the docs name something that exists:
    the docs followed every move of the code."""
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    dotted = re.compile(r"`((?:rangeswarm|channel|agents|viz)(?:\.[A-Za-z_]\w*)+)")
    files = re.compile(r"\b((?:rangeswarm|channel|agents|viz|cli|bench|tests)/[\w/]+\.py)\b")
    named = [(d.name, m) for d in docs for m in dotted.findall(d.read_text())]
    paths = [(d.name, m) for d in docs for m in files.findall(d.read_text())]
    assert len(named) > 50 and len(paths) > 50  # the patterns find the docs' references
    assert sorted({x for x in named if not _resolves(x[1])}) == []
    assert sorted({x for x in paths if not (ROOT / x[1]).is_file()}) == []
