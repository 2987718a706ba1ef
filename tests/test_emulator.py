"""The Zenoh emulator on real processes (loopback): same trace as the simulator, robust to
malformed traffic, and failing agents are reported, not waited for."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from emu_helpers import assert_traces_equal
from machine import slowdown

from rangeswarm.channel import EmulationError, emulate
from rangeswarm.channel.emulator import Timeouts, free_port
from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.net.bridge import client_config, publisher
from rangeswarm.net.keys import key
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, Scenario
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.messages import Report

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

CASES = {
    "paper-fixed": replace(PAPER, steps=80).with_policy("fixed"),
    "paper-lemma": replace(PAPER, steps=80).with_policy("lemma"),
    "paper-alg1": replace(PAPER, steps=80),
    "periodic": random_scenario(6, seed=11, schedule="periodic:1-4", steps=80),
    "at": random_scenario(5, seed=12, schedule="at:1-3", policy="lemma", steps=80),
    "random": random_scenario(6, seed=13, schedule="random:1-5", steps=80),
    # safe's held-message certificate takes its ranges to the rounding floor by step ~110
    "random-safe": random_scenario(6, seed=13, schedule="random:1-5", policy="safe",
                                   steps=130),
    # a send policy decides the instants: each agent's next_k comes from its own state
    "selftriggered": replace(random_scenario(6, seed=13, schedule="sync", policy="safe",
                                             steps=130), send_policy="selftriggered"),
}


@pytest.mark.parametrize("scenario", CASES.values(), ids=CASES.keys())
def test_emulator_trace_equals_simulator(scenario: Scenario, tmp_path: Path) -> None:
    trace = emulate(scenario, tmp_path / "run")
    ref = simulate(scenario)
    assert_traces_equal(trace, ref)
    assert_traces_equal(load_run(tmp_path / "run"), ref)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["steps"] == scenario.steps and summary["reason"] == "completed"
    assert summary["malformed_reports"] == 0
    assert summary["total_energy"] == pytest.approx(ref.summary()["total_energy"], abs=1e-9)


def garbage_payloads() -> Iterator[bytes]:
    yield b"\xc1 definitely not msgpack"
    yield msgpack.packb({"t": "report", "i": 0, "k": 1, "r": [float("nan"), 0.0], "u": [0, 0]})
    yield msgpack.packb({"t": "report", "i": "zero", "k": 0, "r": [0.0, 0.0]})
    yield Report(0, 10**9, np.zeros(2), np.zeros(2)).to_wire()  # well-formed, wrong step
    yield msgpack.packb({"t": "deliver", "k": 0, "from": [1], "r": b"", "n": b""})


def test_malformed_traffic_counted_and_harmless(tmp_path: Path) -> None:
    """A rogue client floods agent 0's and the channel's keys during a run (a router
    without access control, so that it can connect: none of its messages has a tag)."""
    scenario = replace(PAPER, steps=300)
    port, run = free_port(), "rtestmalformed"
    stop, sent = threading.Event(), [0]

    def flood() -> None:
        with zenoh.open(client_config(f"tcp/127.0.0.1:{port}")) as s:
            pubs = [publisher(s, key(run, "report", 0)), publisher(s, key(run, "deliver", 0))]
            while not stop.is_set():
                for payload in garbage_payloads():
                    for p in pubs:
                        p.put(payload)
                sent[0] += 1
                time.sleep(0.005)

    thread = threading.Thread(target=flood)
    thread.start()
    try:
        trace = emulate(scenario, tmp_path / "run", port=port, run=run, auth=False,
                        macs=True)
    finally:
        stop.set()
        thread.join(10)
    assert sent[0] > 0
    assert_traces_equal(trace, simulate(scenario))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["malformed_reports"] > 0
    assert set(summary["rejected"]) == {"forged"}
    assert summary["rejected_by_agents"]["forged"] > 0
    agent_log = (tmp_path / "run" / "logs" / "agent-0.log").read_text()
    assert "rejected malformed message" in agent_log


FAILING_POLICY = '''
import os, sys
if os.environ.get("FAIL_AT_START") and "rangeswarm.agents.state" in sys.modules:
    raise RuntimeError("this agent cannot start")
calls = 0
def policy(plan):
    global calls
    calls += 1
    if calls == 20 and os.environ.get("HANG_AT_20"):
        import time
        time.sleep(3600)
    if calls == 20:
        print("boom: policy failed", file=sys.stderr, flush=True)
        os._exit(7)
    return plan.initial_range.copy()
'''


@pytest.fixture
def failing_policy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    (tmp_path / "failing_policy.py").write_text(FAILING_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), *sys.path]))
    return "failing_policy:policy"


def test_dying_agent_is_reported_with_exit_code_and_stderr(
        tmp_path: Path, failing_policy: str) -> None:
    scenario = replace(PAPER, steps=200).with_policy(failing_policy)
    with pytest.raises(EmulationError) as err:  # at once, not after the 30 s step timeout:
        emulate(scenario, tmp_path / "run")
    message = str(err.value)  # the exit code says so
    assert "agent " in message and "exited with code 7" in message
    assert "boom: policy failed" in message
    assert err.value.trace is not None and 0 < err.value.trace.steps < 200
    on_disk = load_run(tmp_path / "run")
    assert_traces_equal(on_disk, simulate(scenario.with_policy("fixed")),
                        steps=err.value.trace.steps)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["reason"] == "failed"


def test_agent_failing_to_start_is_reported(
        tmp_path: Path, failing_policy: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FAIL_AT_START", "1")
    scenario = replace(PAPER, steps=50).with_policy(failing_policy)
    # the policy module fails to import in the agent: one line, exit 2 (no traceback)
    with pytest.raises(EmulationError, match="exited with code 2") as err:
        emulate(scenario, tmp_path / "run", timeouts=Timeouts(ready=30))
    assert "cannot import 'failing_policy'" in str(err.value)
    assert "this agent cannot start" in str(err.value)
    assert err.value.trace is not None and err.value.trace.steps == 0


def test_hung_agent_is_reported_not_waited_for(
        tmp_path: Path, failing_policy: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """On Zenoh's default runtime a hung agent's session stays alive: the step timeout
    names it and the run stops."""
    monkeypatch.setenv("HANG_AT_20", "1")
    monkeypatch.setenv("RANGESWARM_AGENT_ZENOH_RUNTIME", "")  # Zenoh's default runtime
    scenario = replace(PAPER, steps=100).with_policy(failing_policy)
    step = round(2.0 * slowdown(), 1)  # 2 s, longer on a loaded machine (healthy agents)
    with pytest.raises(EmulationError, match=rf"round 20: no report after {step:g} s from "
                       r"agents \["):
        emulate(scenario, tmp_path / "run", timeouts=Timeouts(step=step))
    assert load_run(tmp_path / "run").steps == 19


def test_hung_agent_on_one_worker_counts_as_dead(
        tmp_path: Path, failing_policy: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """On the agents' one-worker runtime (the default) a policy that hangs holds the only
    Zenoh thread: the session's lease lapses, the channel counts the agent dead from that
    step (as a SIGSTOPped one) and the run completes without waiting for it; `swarm
    review`'s text says who died, when and why."""
    monkeypatch.setenv("HANG_AT_20", "1")
    scenario = replace(PAPER, steps=60).with_policy(failing_policy)
    trace = emulate(scenario, tmp_path / "run", timeouts=Timeouts(step=round(30 * slowdown())))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and trace.steps == 60
    died = {e["agent"]: e["step"] for e in summary["events"] if e["kind"] == "died"}
    assert died == dict.fromkeys(range(4), 20)  # every agent hangs at its 20th plan
    assert not trace.up[20:].any() and trace.up[:20].all()
    capsys.readouterr()
    assert main(["review", str(tmp_path / "run")]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if " died at step " in ln]
    assert sorted(ln.split()[1] for ln in lines) == ["0", "1", "2", "3"]
    assert all(" died at step 20, " in ln and " s into the run: its process still ran "
               in ln and "killed by the launcher" in ln for ln in lines), lines
