"""The swarm command line: outputs on disk, clear errors, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import ARRAYS, load_run
from rangeswarm.runs.tracefile import load_arrays
from rangeswarm.spec.scenario import PAPER, load


def swarm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_simulate_writes_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "paper", "--out", str(out), "--quiet"]) == 0
    assert "consensus" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    for key in ("steps", "agents", "policy", "total_energy", "energy_per_agent", "lost_edges",
                "final_spread", "consensus_step"):
        assert key in summary
    assert summary["steps"] == 400 and summary["agents"] == 4 and summary["policy"] == "alg1"
    assert load(out / "scenario.toml") == PAPER
    trace = load_run(out)
    data = load_arrays(out / "trace.npz")
    assert set(data) == set(ARRAYS)
    assert data["positions"].shape == (401, 4, 2) and data["delivered"].shape == (400, 4, 4)
    assert data["positions"].dtype == np.float64 and data["sent"].dtype == bool
    expected = simulate(PAPER)
    np.testing.assert_array_equal(trace.positions, expected.positions)
    assert summary.pop("provenance")["engine"] == "simulator"
    assert summary == json.loads(json.dumps(expected.summary() | {"engine": "simulator"}))


def test_policy_override(tmp_path: Path) -> None:
    assert main(["simulate", "paper", "--policy", "lemma", "--out", str(tmp_path),
                 "--quiet"]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["policy"] == "lemma"


def test_scenario_random_writes_valid_file(tmp_path: Path) -> None:
    path = tmp_path / "r.toml"
    assert main(["scenario", "random", "--agents", "8", "--seed", "3",
                 "--schedule", "random:2-5", "--out", str(path)]) == 0
    s = load(path)
    assert s.n == 8 and s.seed == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "missing.toml"], "no such scenario file"),
        (["simulate", "paper", "--policy", "bogus"], "unknown range policy"),
        (["scenario", "random", "--agents", "4", "--schedule", "weird"], "schedule kind"),
    ],
)
def test_bad_input_exits_nonzero_with_one_message(args: list[str], message: str) -> None:
    result = swarm(*args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_invalid_scenario_file_message(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('steps = 10\nT = 0.1\n[[agents]]\nposition = [0.0, 0.0]\nrange = -1.0\n')
    result = swarm("simulate", str(bad))
    assert result.returncode == 2 and "agents[0].range: must be > 0" in result.stderr


@pytest.mark.parametrize("command", [[], ["simulate"], ["scenario"], ["scenario", "random"]])
def test_help_is_available(command: list[str]) -> None:
    result = swarm(*command, "--help")
    assert result.returncode == 0 and "usage: swarm" in result.stdout
