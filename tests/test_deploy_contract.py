"""The command-line contract of docs/deploy.md on loopback: ``python -m rangeswarm.channel`` and
``python -m rangeswarm.agents`` started separately (agents first: they wait for a late router),
agents without ``--run`` (they take the channel's), a lost agent reported by the channel."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from emu_helpers import assert_traces_equal

from rangeswarm.channel.emulator import free_port
from rangeswarm.engine.sim import simulate
from rangeswarm.engine.steplog import LOG_NAME
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, Scenario, to_toml
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def start(scenario: Scenario, tmp_path: Path, ids: range | None = None
          ) -> tuple[str, Path, list[subprocess.Popen[bytes]]]:
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(scenario))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    agents = []
    for i in ids if ids is not None else range(scenario.n):
        with open(tmp_path / f"agent-{i}.err", "wb") as err:
            agents.append(subprocess.Popen([sys.executable, "-m", "rangeswarm.agents", "--connect",
                                            endpoint, "--scenario", str(path), "--id", str(i)],
                                           stderr=err))
    return endpoint, path, agents


def channel(endpoint: str, path: Path, out: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "rangeswarm.channel", "--scenario", str(path),
                             "--listen", endpoint, "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.mark.parametrize("scenario", [
    replace(PAPER, steps=60),
    random_scenario(5, seed=31, schedule="random:1-4", steps=60),
], ids=["paper", "random"])
def test_separate_processes_match_simulator(scenario: Scenario, tmp_path: Path) -> None:
    endpoint, path, agents = start(scenario, tmp_path)
    time.sleep(1.0)  # the agents are up before the router: they must retry
    ch = channel(endpoint, path, tmp_path / "my-run")
    out, err = ch.communicate(timeout=90)
    assert ch.returncode == 0, err.decode()
    assert b"run directory" in out
    for a in agents:
        assert a.wait(10) == 0
    trace = load_run(tmp_path / "my-run")
    assert_traces_equal(trace, simulate(scenario))
    summary = json.loads((tmp_path / "my-run" / "summary.json").read_text())
    assert summary["run"] == "my-run" and summary["reason"] == "completed"


def test_lost_agent_is_reported_by_the_channel(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=100_000)
    endpoint, path, agents = start(scenario, tmp_path)
    ch = channel(endpoint, path, tmp_path / "run")
    deadline = time.monotonic() + 60
    log = tmp_path / "run" / LOG_NAME
    while not (log.exists() and log.stat().st_size > 10_000):
        assert time.monotonic() < deadline and ch.poll() is None
        time.sleep(0.05)
    agents[2].send_signal(signal.SIGKILL)
    agents[2].wait(10)
    _, err = ch.communicate(timeout=30)
    assert ch.returncode == 2
    assert b"agents [2] left before their final report" in err
    for i, a in enumerate(agents):
        if i != 2:
            assert a.wait(10) == 3  # the others leave when the channel goes
    trace = load_run(tmp_path / "run")
    assert trace.steps > 0
    assert_traces_equal(trace, simulate(replace(scenario, steps=trace.steps)))


def test_agent_id_outside_the_team_is_a_clear_error(tmp_path: Path) -> None:
    _, _, agents = start(PAPER, tmp_path, ids=range(4, 5))
    assert agents[0].wait(30) == 2
    assert "--id 4: the scenario has agents 0..3" in (tmp_path / "agent-4.err").read_text()


def test_a_shared_run_key_authenticates_a_deployment(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """RANGESWARM_RUN_KEY in every service's environment (compose.yaml's SWARM_RUN_KEY):
    the channel and the agents tag and check every message, and the run is the same."""
    scenario = replace(PAPER, steps=40)
    monkeypatch.setenv("RANGESWARM_RUN_KEY", "5a" * 32)  # inherited by the processes
    endpoint, path, agents = start(scenario, tmp_path)
    ch = channel(endpoint, path, tmp_path / "keyed")
    _, err = ch.communicate(timeout=90)
    assert ch.returncode == 0, err.decode()
    assert b"not authenticated" not in err
    for a in agents:
        assert a.wait(10) == 0
    assert_traces_equal(load_run(tmp_path / "keyed"), simulate(scenario))
    summary = json.loads((tmp_path / "keyed" / "summary.json").read_text())
    assert summary["authenticated"] == {"credentials": False, "messages": True}
