"""`swarm run` from the command line: summary and exit codes."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from rangeswarm.cli.main import main
from rangeswarm.spec.scenario import PAPER, to_toml

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def test_swarm_run_prints_summary_and_writes_run(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "short.toml"
    path.write_text(to_toml(replace(PAPER, steps=40)))
    rc = main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet",
               "--policy", "lemma"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "scenario paper: 4 agents, 40 steps, policy lemma" in out
    assert f"run directory: {tmp_path / 'run'}" in out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["steps"] == 40 and summary["engine"] == "emulator"
    assert {"scenario.toml", "trace.npz", "summary.json", "steps.bin"} <= {
        p.name for p in (tmp_path / "run").iterdir()}


def test_swarm_run_user_errors_exit_2(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    assert main(["run", "paper", "--policy", "nope", "--out", str(tmp_path / "r")]) == 2
    assert "unknown range policy" in capsys.readouterr().err


def test_swarm_run_reports_dead_agent(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "dying_policy.py").write_text(
        "import os, sys\n"
        "def policy(plan):\n"
        "    print('dying on purpose', file=sys.stderr, flush=True)\n"
        "    os._exit(5)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), *sys.path]))
    rc = main(["run", "paper", "--out", str(tmp_path / "run"), "--quiet",
               "--policy", "dying_policy:policy"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "swarm: error: agent " in err and "exited with code 5" in err
    assert "dying on purpose" in err and "completed steps kept in" in err
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["steps"] == 0


def test_swarm_run_records_session_rrd_by_default(tmp_path: Path) -> None:
    from rangeswarm.viz.review import review_summary

    path = tmp_path / "short.toml"
    path.write_text(to_toml(replace(PAPER, steps=30)))
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    reviewed = review_summary(tmp_path / "run" / "session.rrd")
    for key in ("steps", "total_energy", "energy_per_agent", "lost_edges", "consensus_step"):
        assert reviewed[key] == summary[key], key


def test_insecure_and_auth_together_are_refused(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """--auth is the default (packed processes included); --insecure turns it off, so the
    two together are a contradiction, said in one line."""
    assert main(["run", "paper", "--insecure", "--auth", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "--insecure" in err and len(err.strip().splitlines()) == 1
