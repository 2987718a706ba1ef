"""Provenance in every summary.json and stress.json, as strict JSON."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rangeswarm
from rangeswarm.runs.provenance import (
    code_digest,
    command_line,
    dumps,
    git_commit,
    git_state,
    provenance,
    version,
)
from rangeswarm.spec.scenario import PAPER, to_toml

ROOT = Path(__file__).resolve().parent.parent
FIELDS = {"rangeswarm", "code", "commit", "dirty", "diff", "command", "python", "numpy",
          "zenoh", "rerun", "engine", "clock", "started"}


def strict(text: str) -> Any:
    """json.loads that refuses NaN, Infinity and -Infinity tokens."""
    def refuse(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def head_commit() -> str | None:
    done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True, timeout=30)
    return done.stdout.strip() if done.returncode == 0 else None


def check(origin: dict[str, Any], engine: str, clock: str, command: str) -> None:
    assert set(origin) == FIELDS
    assert origin["rangeswarm"] == rangeswarm.__version__ == metadata.version("rangeswarm")
    assert origin["commit"] == head_commit()
    assert origin["code"] == code_digest()
    assert {k: origin[k] for k in ("dirty", "diff")} == git_state()
    assert origin["numpy"] == np.__version__
    assert origin["zenoh"] == metadata.version("eclipse-zenoh")
    assert origin["rerun"] == metadata.version("rerun-sdk")
    assert (origin["engine"], origin["clock"]) == (engine, clock)
    assert command in origin["command"]
    started = time.mktime(time.strptime(origin["started"][:19], "%Y-%m-%dT%H:%M:%S"))
    assert abs(started - time.mktime(time.gmtime())) < 3600
    assert origin["started"].endswith("Z")


def swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"PYTHONPATH": str(ROOT)}  # this checkout's code, from any cwd
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_simulate_summary_has_provenance(tmp_path: Path) -> None:
    done = swarm("simulate", "paper", "--out", "run", "--quiet", "--no-record", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = strict((tmp_path / "run" / "summary.json").read_text())
    check(summary["provenance"], "simulator", "lockstep",
          "simulate paper --out run --quiet --no-record")


def test_stress_json_has_provenance_and_is_strict(tmp_path: Path) -> None:
    done = swarm("stress", "--agents", "4", "--trials", "3", "--steps", "30", "--out", "st",
                 "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = strict((tmp_path / "st" / "stress.json").read_text())
    check(doc["provenance"], "simulator", "lockstep", "stress --agents 4 --trials 3")


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_emulator_summaries_have_provenance(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(to_toml(replace(PAPER, steps=15)))
    done = swarm("run", "s.toml", "--out", "emu", "--quiet", "--no-record", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    check(strict((tmp_path / "emu" / "summary.json").read_text())["provenance"],
          "emulator", "lockstep", "run s.toml --out emu")
    done = swarm("run", "s.toml", "--out", "rt", "--quiet", "--no-record", "--clock",
                 "realtime", "--speed", "5", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    check(strict((tmp_path / "rt" / "summary.json").read_text())["provenance"],
          "emulator", "realtime", "--clock realtime --speed 5")


def test_non_finite_floats_become_null() -> None:
    text = dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")},
                  "e": np.float64("nan"), "f": 2.5})
    assert strict(text) == {"a": None, "b": [1.0, None], "c": {"d": None}, "e": None,
                            "f": 2.5}


def test_version_everywhere() -> None:
    assert rangeswarm.__version__ == version()
    done = subprocess.run([sys.executable, "-m", "rangeswarm.cli", "--version"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip().endswith(f"{version()} (rangeswarm)")


def test_command_line_names_the_entry_point() -> None:
    assert command_line(["/usr/local/bin/swarm", "simulate", "my file.toml"]) == \
        "swarm simulate 'my file.toml'"
    assert provenance("simulator", "lockstep", "2026-01-01T00:00:00.000Z")["started"] == \
        "2026-01-01T00:00:00.000Z"


def test_git_commit_of_repositories_worktrees_and_none(tmp_path: Path) -> None:
    assert git_commit(tmp_path) is None  # not a checkout: no error
    sha = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "repo"
    (repo / ".git" / "refs" / "heads").mkdir(parents=True)
    (repo / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    assert git_commit(repo) is None  # a branch without commits
    (repo / ".git" / "packed-refs").write_text(f"# pack-refs\n{sha} refs/heads/main\n")
    assert git_commit(repo) == sha
    other = "f" * 40
    (repo / ".git" / "refs" / "heads" / "main").write_text(other + "\n")
    assert git_commit(repo) == other  # a loose ref wins over packed-refs
    wt_git = repo / ".git" / "worktrees" / "wt"
    wt_git.mkdir(parents=True)
    (wt_git / "HEAD").write_text("ref: refs/heads/main\n")
    (wt_git / "commondir").write_text("../..\n")
    wt = tmp_path / "wt"
    wt.mkdir()
    (wt / ".git").write_text(f"gitdir: {wt_git}\n")
    assert git_commit(wt) == other
    (wt_git / "HEAD").write_text(sha + "\n")  # detached
    assert git_commit(wt) == sha
    (wt / ".git").write_text("garbage")
    assert git_commit(wt) is None


def git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t",
                    *args], check=True, capture_output=True, timeout=60)


@pytest.mark.skipif(shutil.which("git") is None, reason="needs the git command")
def test_a_modified_working_tree_is_dirty_with_a_digest_of_its_difference(
        tmp_path: Path) -> None:
    """issue 23: an edit of the package ran under the same commit string."""
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    (repo / "channel").mkdir()
    (repo / "pkg" / "channel").symlink_to("../channel")  # a folder linked into the package
    (repo / "pkg" / "policies.py").write_text("MARGIN = 1.0\n")
    (repo / "channel" / "bridge.py").write_text("PORT = 1\n")
    (repo / "README.md").write_text("readme\n")
    (repo / ".gitignore").write_text("*.log\n")
    git(repo, "init", "-q")
    git(repo, "add", ".")
    git(repo, "commit", "-qm", "first")
    assert git_commit(repo) is not None
    clean = git_state(repo, "pkg")
    assert clean == {"dirty": False, "diff": None}
    (repo / "notes.txt").write_text("outside the package\n")  # untracked, not the package
    (repo / "pkg" / "run.log").write_text("ignored\n")
    assert git_state(repo, "pkg") == clean
    (repo / "pkg" / "policies.py").write_text("MARGIN = 2.0\n")  # the edit of issue 23
    edited = git_state(repo, "pkg")
    assert edited["dirty"] is True and edited["diff"].startswith("sha256:")
    (repo / "pkg" / "policies.py").write_text("MARGIN = 3.0\n")
    other = git_state(repo, "pkg")
    assert other["dirty"] and other["diff"] != edited["diff"]  # the digest tells edits apart
    (repo / "pkg" / "policies.py").write_text("MARGIN = 2.0\n")
    assert git_state(repo, "pkg") == edited  # and is the same for the same edit
    (repo / "pkg" / "policies.py").write_text("MARGIN = 1.0\n")
    assert git_state(repo, "pkg") == clean
    for new in (repo / "pkg" / "extra.py", repo / "channel" / "extra.py"):  # untracked code
        new.write_text("X = 1\n")
        state = git_state(repo, "pkg")
        assert state["dirty"] is True and state["diff"] != edited["diff"], new
        new.unlink()
    (repo / "README.md").write_text("changed\n")  # git diff HEAD: every tracked file
    assert git_state(repo, "pkg")["dirty"] is True
    git(repo, "commit", "-qam", "second")
    assert git_state(repo, "pkg") == clean
    assert git_state(tmp_path / "nothing") == {"dirty": None, "diff": None}


def test_csv_files_carry_the_provenance_on_a_comment_line(tmp_path: Path) -> None:
    """trials.csv and summary.csv: version, code, commit and dirty flag on line 1, and
    pandas.read_csv(comment="#") reads the table (a '#' in a value is kept)."""
    import pandas as pd

    from rangeswarm.runs.provenance import csv_comment
    from rangeswarm.study.stress import StressConfig, run_stress, write_outputs, write_reproducers

    result = run_stress(StressConfig(4, 6, "random:1-5", ("fixed", "safe"), 40, 0))
    out = tmp_path / "study #1"  # a '#' in every reproducer path
    write_reproducers(result, out)
    write_outputs(result, out)
    doc = strict((out / "stress.json").read_text())
    origin = doc["provenance"]
    assert origin["commit"] == head_commit() and origin["code"] == code_digest()
    for name in ("trials.csv", "summary.csv"):
        first = (out / name).read_text().splitlines()[0]
        assert first == csv_comment(origin)
        assert first.startswith(f"# rangeswarm {version()}, code sha256:{code_digest()}, "
                                f"commit {head_commit()}, dirty ")
    frame = pd.read_csv(out / "trials.csv", comment="#")
    assert frame.equals(pd.read_csv(out / "trials.csv", skiprows=1))
    assert len(frame) == len(doc["trials"]) == 12
    paths = [t["reproducer"] for t in doc["trials"] if t["reproducer"]]
    assert paths and [p for p in frame["reproducer"] if isinstance(p, str)] == paths
    assert len(pd.read_csv(out / "summary.csv", comment="#")) == 2


def test_stress_json_says_how_long_where_and_on_what_cluster(tmp_path: Path) -> None:
    import socket

    done = swarm("stress", "--agents", "4", "--trials", "3", "--steps", "30", "--out", "st",
                 "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    run = strict((tmp_path / "st" / "stress.json").read_text())["run"]
    assert run["host"] == socket.gethostname() and run["cluster"] is None
    assert 0 < run["elapsed"] < 300
    assert [(s["host"], s["trials"]) for s in run["sessions"]] == [(socket.gethostname(), 12)]
