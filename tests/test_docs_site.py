"""The documentation site (mkdocs.yml) builds with --strict: every page in the nav, no
broken link or anchor, and the API reference generated from the docstrings."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from machine import generous

ROOT = Path(__file__).resolve().parent.parent


def test_the_site_builds_strictly(tmp_path: Path) -> None:
    missing = [m for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")
               if importlib.util.find_spec(m.split(".")[0]) is None]
    if missing:
        pytest.skip(f"{missing[0]} is not installed: pip install -e '.[docs]'")
    site = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=generous(120.0),
        env=os.environ | {"NO_MKDOCS_2_WARNING": "1"}, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    listed = set(re.findall(r"([\w-]+)\.md", str(nav)))
    pages = {p.parent.name for p in site.glob("*/index.html")}
    docs = {p.stem for p in (ROOT / "docs").glob("*.md")} - {"index"}
    assert docs <= pages, f"pages not in the site: {sorted(docs - pages)}"
    assert docs | {"index"} == listed, f"the nav and docs/ differ: {sorted(docs ^ listed)}"
    reference = (site / "reference" / "index.html").read_text()
    for name in ("rangeswarm.api.simulate", "rangeswarm.api.stress_trials",
                 "rangeswarm.api.Trace", "rangeswarm.viz.figures.write_figures"):
        assert f'id="{name}"' in reference, f"{name} missing from the API reference"
