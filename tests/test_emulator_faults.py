"""Faults in the lockstep emulator (real processes, loopback): seeded delivery loss and
scheduled crashes (a real SIGKILL, a fresh process on restart) give the simulator's trace;
every fault is an event in summary.json."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from emu_helpers import assert_traces_equal

from channel import emulate
from rangeswarm.compare import compare_traces
from rangeswarm.generate import random_scenario
from rangeswarm.scenario import PAPER, Crash, Faults, Scenario
from rangeswarm.sim import simulate
from rangeswarm.trace import load_run

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

CASES = {
    "loss": replace(random_scenario(6, seed=4, schedule="random:1-3", policy="lemma",
                                    steps=80), faults=Faults(loss=0.3)),
    "crash-restart": replace(PAPER.with_policy("lemma"), steps=60,
                             faults=Faults(crashes=(Crash(agent=0, step=10, restart=30),))),
    "crash-for-good": replace(PAPER, steps=50, faults=Faults(crashes=(Crash(agent=3, step=5),))),
    "everything": replace(random_scenario(5, seed=7, schedule="periodic:1-3", steps=60),
                          faults=Faults(loss=0.2, crashes=(Crash(1, 0, 4), Crash(2, 20, 21),
                                                           Crash(1, 30)))),
}


def summary_of(run: Path) -> dict[str, object]:
    out: dict[str, object] = json.loads((run / "summary.json").read_text())
    return out


@pytest.mark.parametrize("scenario", CASES.values(), ids=CASES.keys())
def test_emulator_with_faults_equals_simulator(scenario: Scenario, tmp_path: Path) -> None:
    ref = simulate(scenario)
    trace = emulate(scenario, tmp_path / "run")
    assert compare_traces(trace, ref) == []
    assert_traces_equal(trace, ref)
    assert_traces_equal(load_run(tmp_path / "run"), ref)
    summary = summary_of(tmp_path / "run")
    assert summary["reason"] == "completed" and summary["malformed_reports"] == 0
    assert summary["dropped_deliveries"] == int(ref.dropped.sum())
    if scenario.faults.loss:
        assert summary["dropped_deliveries"] > 0
    events = summary["events"]
    assert isinstance(events, list)
    want = sorted([(c.step, "crash", c.agent) for c in scenario.faults.crashes]
                  + [(c.restart, "restart", c.agent) for c in scenario.faults.crashes
                     if c.restart is not None and c.restart < scenario.steps])
    assert sorted((e["step"], e["kind"], e["agent"]) for e in events) == want


def test_crashed_agent_is_really_killed_and_restarted(tmp_path: Path) -> None:
    """The restart is a new process with its own log; the crashed one was SIGKILLed."""
    scenario = CASES["crash-restart"]
    emulate(scenario, tmp_path / "run")
    logs = sorted(p.name for p in (tmp_path / "run" / "logs").iterdir())
    assert "agent-0.log" in logs and "agent-0-restart-30.log" in logs
