"""Faults in the lockstep emulator (real processes, loopback): seeded delivery loss and
scheduled crashes (a real SIGKILL, a fresh process on restart) give the simulator's trace;
every fault is an event in summary.json."""

from __future__ import annotations

import json
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import pytest
from emu_helpers import assert_traces_equal
from machine import generous
from test_sendpolicies import SEND_CRASH, first_sends_after_restarts

from rangeswarm.channel import emulate
from rangeswarm.engine.sim import simulate
from rangeswarm.engine.steplog import steps_on_disk
from rangeswarm.net.bridge import LEASE_MS
from rangeswarm.runs.compare import compare_traces
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, Crash, Faults, Scenario
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
STALL = 2.0  # s an agent is stopped: half the lease (rangeswarm.net.bridge.LEASE_MS)

CASES = {
    "loss": replace(random_scenario(6, seed=4, schedule="random:1-3", policy="lemma",
                                    steps=80), faults=Faults(loss=0.3)),
    "crash-restart": replace(PAPER.with_policy("lemma"), steps=60,
                             faults=Faults(crashes=(Crash(agent=0, step=10, restart=30),))),
    "crash-for-good": replace(PAPER, steps=50, faults=Faults(crashes=(Crash(agent=3, step=5),))),
    "everything": replace(random_scenario(5, seed=7, schedule="periodic:1-3", steps=60),
                          faults=Faults(loss=0.2, crashes=(Crash(1, 0, 4), Crash(2, 20, 21),
                                                           Crash(1, 30)))),
    # a self-triggered team: agent 4, restarted at 4, is told it announced 6 and waits
    "send-policy": SEND_CRASH,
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
    down = np.zeros_like(ref.sent)  # the trace shows every crash window as up = False
    for c in scenario.faults.crashes:
        down[c.step:c.restart, c.agent] = True
    np.testing.assert_array_equal(trace.up, ~down)
    assert summary["down_agent_steps"] == int(down.sum())
    if scenario.decides_sends:  # a restart that had to wait for the step it announced
        assert (4, 4, 6) in first_sends_after_restarts(scenario, trace.sent)


def test_crashed_agent_is_really_killed_and_restarted(tmp_path: Path) -> None:
    """The restart is a new process with its own log; the crashed one was SIGKILLed."""
    scenario = CASES["crash-restart"]
    emulate(scenario, tmp_path / "run")
    logs = sorted(p.name for p in (tmp_path / "run" / "logs").iterdir())
    assert "agent-0.log" in logs and "agent-0-restart-30.log" in logs


def agent_process(run: str, agent: int) -> psutil.Process:
    for p in psutil.Process().children(recursive=True):
        cmd = p.cmdline()
        if "rangeswarm.agents" in cmd and run in cmd and cmd[cmd.index("--id") + 1] == str(agent):
            return p
    raise LookupError(f"no process of agent {agent}")


def test_a_stall_shorter_than_the_lease_is_no_death(tmp_path: Path) -> None:
    """A loaded machine stalls a process now and then (an agent flooded by forged
    deliveries sent nothing for a second): an agent stopped for 2 s, well within the lease,
    then continued, is neither dead nor gone, and the trace is the simulator's."""
    scenario = replace(PAPER, steps=400)
    run, out, result = "rteststall", tmp_path / "run", {}
    job = threading.Thread(target=lambda: result.update(trace=emulate(scenario, out, run=run)))
    job.start()
    deadline = time.monotonic() + generous(60)
    while steps_on_disk(out) <= 50:
        assert job.is_alive() and time.monotonic() < deadline
        time.sleep(0.01)
    victim = agent_process(run, 2)
    victim.send_signal(signal.SIGSTOP)
    time.sleep(STALL)
    victim.send_signal(signal.SIGCONT)
    job.join(generous(90))
    assert not job.is_alive() and "trace" in result, "the run did not complete"
    summary = summary_of(out)
    assert summary["reason"] == "completed"
    assert not [e for e in summary["events"] if e["kind"] == "died"]  # type: ignore[union-attr]
    assert_traces_equal(result["trace"], simulate(scenario))


@pytest.mark.parametrize(("sig", "within"), [(signal.SIGKILL, 1.0),
                                              (signal.SIGSTOP, LEASE_MS / 1e3 + 1.0)],
                         ids=["SIGKILL", "SIGSTOP-hung"])
def test_agent_killed_from_outside_is_detected_and_the_run_goes_on(
        sig: signal.Signals, within: float, tmp_path: Path) -> None:
    """Liveness: a killed (or hung: noticed after the lease) agent is down from the step
    whose report was due; the others finish the run; summary.json names it."""
    scenario = replace(PAPER, steps=600)
    run, out, result = "rtestliveness", tmp_path / "run", {}
    job = threading.Thread(target=lambda: result.update(trace=emulate(scenario, out, run=run)))
    job.start()
    deadline = time.monotonic() + 60
    while steps_on_disk(out) <= 50:
        assert job.is_alive() and time.monotonic() < deadline
        time.sleep(0.01)
    victim = agent_process(run, 2)
    t_kill = time.time()
    victim.send_signal(sig)
    job.join(90)
    assert not job.is_alive()
    trace = result["trace"]
    summary = summary_of(out)
    assert summary["reason"] == "completed" and summary["steps"] == scenario.steps
    died = [e for e in summary["events"] if e["kind"] == "died"]  # type: ignore[union-attr]
    assert [e["agent"] for e in died] == [2]
    k = died[0]["step"]
    # noticed from its token (a step timeout would have failed the run), in ``within`` s on an
    # idle machine
    assert 0 < summary["epoch"] + died[0]["time"] - t_kill < generous(within)
    assert 50 <= k < scenario.steps
    assert not trace.sent[k:, 2].any() and not trace.delivered[k:, :, 2].any()
    assert trace.up[:k].all() and not trace.up[k:, 2].any() and trace.up[k:, [0, 1, 3]].all()
    np.testing.assert_array_equal(trace.positions[k:, 2], trace.positions[k, 2][None].repeat(
        scenario.steps + 1 - k, 0))
    assert not victim.is_running() or victim.status() == psutil.STATUS_ZOMBIE
