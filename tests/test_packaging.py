"""The source distribution is the whole project: the process folders at the top (which the
package links), the tests and what they read, the compose file and CI script."""

from __future__ import annotations

import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOP = ("agents", "channel", "viz", "cli")


@pytest.mark.slow
def test_the_sdist_holds_the_process_folders_tests_and_compose(tmp_path: Path) -> None:
    pytest.importorskip("build", reason="the 'build' package (the test extra) builds sdists")
    done = subprocess.run([sys.executable, "-m", "build", "--sdist", "--no-isolation", "-x",
                           "-o", str(tmp_path), str(ROOT)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    (sdist,) = tmp_path.glob("rangeswarm-*.tar.gz")
    with tarfile.open(sdist) as tar:
        tar.extractall(tmp_path / "x", filter="data")
    (tree,) = (tmp_path / "x").iterdir()
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if tracked.returncode == 0:  # a checkout: every tracked file but git's own is there
        missing = [f for f in tracked.stdout.split() if not f.startswith(".git")
                   and not (tree / f).exists()]
        assert not missing, missing[:20]
    for name in (*TOP, "tests", "docs", "scenarios"):
        assert (tree / name).is_dir(), name
    for name in ("compose.yaml", ".ci/run", "tests/conftest.py", "README.md"):
        assert (tree / name).is_file(), name
    if tracked.returncode == 0:  # and nothing the package needs is left untracked
        untracked = [p.relative_to(tree).as_posix() for p in (tree / "rangeswarm").rglob("*.py")
                     if p.relative_to(tree).as_posix() not in set(tracked.stdout.split())
                     and p.relative_to(tree).parts[1] not in TOP]
        assert not untracked, untracked
    for floor in TOP:  # the package's copies of the linked folders equal the top ones
        for top in (tree / floor).glob("*.py"):
            inside = tree / "rangeswarm" / floor / top.name
            assert inside.read_bytes() == top.read_bytes(), inside
