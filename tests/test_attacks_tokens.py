"""Liveliness tokens under attack (docs/emulator.md "Security"): a client holding one
process's Zenoh user and password, and nothing else, declares and drops that process's
ready token while the run is on.

- An agent's token, flapped ten times once the clock runs: the launcher must not take the
  DELETEs for the agent's death (before the fix it SIGKILLed the healthy agent 1 s later,
  and the run went on without it). The trace still equals ``swarm simulate``; nobody died.
- The recorder's token, declared before the real recorder subscribes (the recorder is made
  slow to start, so that the race is won every time): the clock must wait for the real
  recorder's token, and the recording holds the scenario and every step.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import zenoh
from emu_helpers import assert_traces_equal
from machine import generous
from test_attacks import process_env

from rangeswarm.channel import emulate
from rangeswarm.channel.auth import PASSWORD_ENV, USER_ENV, apply_client_auth
from rangeswarm.channel.bridge import client_config, loopback
from rangeswarm.channel.emulator import free_port
from rangeswarm.channel.keys import key
from rangeswarm.channel.realtime import emulate_realtime
from rangeswarm.channel.steplog import steps_on_disk
from rangeswarm.scenario import PAPER
from rangeswarm.sim import simulate
from rangeswarm.viz.review import read_recording

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]
RUN = "rtesttokens"


def find_process(port: int, module: str, timeout: float = 60.0) -> dict[str, str]:
    """The environment of the child running ``python -m module`` on ``port``."""
    deadline = time.monotonic() + generous(timeout)
    while time.monotonic() < deadline:
        for proc in Path("/proc").iterdir():
            try:
                argv = (proc / "cmdline").read_bytes().decode().split("\0")
                if module in argv and loopback(port) in argv:
                    env = (proc / "environ").read_bytes().decode().split("\0")
                    return dict(e.partition("=")[::2] for e in env if "=" in e)
            except (OSError, ValueError):
                continue
        time.sleep(0.01)
    raise TimeoutError(f"no {module} process on port {port}")


class Flapper(threading.Thread):
    """Opens a session with only the user and password of agent ``agent``'s process (or
    none: ``steal=False``, a run without access control) and, once ``begin()`` holds,
    declares and drops ``ready/agent/<agent>`` of run ``run_of()`` ``times`` times."""

    def __init__(self, port: int, run_of: Callable[[], str], agent: int,
                 begin: Callable[[], bool], steal: bool, times: int = 10) -> None:
        super().__init__()
        self.port, self.run_of, self.agent, self.begin = port, run_of, agent, begin
        self.steal, self.times = steal, times
        self.flapped = 0
        self.error: BaseException | None = None
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            env = process_env(self.port, self.agent)[1] if self.steal else {}
            cfg = client_config(loopback(self.port), timeout_ms=60_000)
            apply_client_auth(cfg, {k: env[k] for k in (USER_ENV, PASSWORD_ENV) if k in env})
            run = self.run_of()
            with zenoh.open(cfg) as s:
                while not self.begin() and not self.stop.is_set():
                    time.sleep(0.01)
                for _ in range(self.times):
                    if self.stop.is_set():
                        break
                    token = s.liveliness().declare_token(
                        key(run, "ready", "agent", self.agent))
                    time.sleep(0.05)
                    token.undeclare()  # type: ignore[no-untyped-call]
                    self.flapped += 1
                    time.sleep(0.1)
        except BaseException as exc:  # reported by the test
            self.error = exc


def died(summary: dict[str, Any]) -> list[dict[str, Any]]:
    return [e for e in summary.get("events", []) if e.get("kind") == "died"]


@pytest.mark.parametrize("steal", [True, False], ids=["agent-3-credentials", "insecure"])
def test_token_flap_does_not_kill_a_healthy_agent(steal: bool, tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=2500)
    port, out = free_port(), tmp_path / "run"
    flapper = Flapper(port, lambda: RUN, 3, lambda: steps_on_disk(out) > 5, steal)
    flapper.start()
    try:
        kw: dict[str, Any] = {} if steal else {"auth": False}
        trace = emulate(scenario, out, port=port, run=RUN, **kw)
    finally:
        flapper.stop.set()
        flapper.join(60)
    assert flapper.error is None, flapper.error
    summary = json.loads((out / "summary.json").read_text())
    assert flapper.flapped == 10 and summary["steps"] == scenario.steps
    assert died(summary) == [] and summary["reason"] == "completed"
    assert_traces_equal(trace, simulate(scenario))


def test_token_flap_under_the_realtime_clock(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=200)
    port, out = free_port(), tmp_path / "run"
    # the real-time run key is made by the launcher: the flapper reads it from agent 3
    flapper = Flapper(port, lambda: process_env(port, 3)[0], 3,
                      lambda: steps_on_disk(out) > 5, True)
    flapper.start()
    try:
        emulate_realtime(scenario, out, speed=5.0, port=port)
    finally:
        flapper.stop.set()
        flapper.join(60)
    assert flapper.error is None, flapper.error
    summary = json.loads((out / "summary.json").read_text())
    assert flapper.flapped == 10 and summary["steps"] == scenario.steps
    assert died(summary) == [] and summary["agent_exit_codes"] == [0] * scenario.n
    assert summary["final_spread"] < 1e-3


# the recorder, made slow to start: a rogue's token is sure to come first
SLOW_VIZ = ("import runpy, sys, time; time.sleep(4); sys.argv[0] = 'viz'; "
            "runpy.run_module('rangeswarm.viz', run_name='__main__')")


def test_early_recorder_token_does_not_start_the_clock(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=300)
    port, out = free_port(), tmp_path / "run"
    rrd = out / "session.rrd"
    declared = threading.Event()
    stop = threading.Event()
    errors: list[BaseException] = []

    def rogue() -> None:  # the recorder's user and password, its ready token held
        try:
            env = find_process(port, "-c")
            cfg = client_config(loopback(port), timeout_ms=60_000)
            apply_client_auth(cfg, {k: env[k] for k in (USER_ENV, PASSWORD_ENV)})
            with zenoh.open(cfg) as s:
                token = s.liveliness().declare_token(key(RUN, "ready", "viz"))
                declared.set()
                stop.wait(120)
                token.undeclare()  # type: ignore[no-untyped-call]
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=rogue)
    thread.start()
    try:
        trace = emulate(scenario, out, port=port, run=RUN, observer=["--record", str(rrd)],
                        observer_cmd=(sys.executable, "-c", SLOW_VIZ))
    finally:
        stop.set()
        thread.join(60)
    assert not errors, errors
    assert declared.is_set()
    assert_traces_equal(trace, simulate(scenario))
    recorded = read_recording(rrd)  # the scenario is in it, and every step
    assert recorded.trace.steps == scenario.steps
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == {"complete": True, "recorder_exit": 0,
                                    "recorded_steps": scenario.steps}
