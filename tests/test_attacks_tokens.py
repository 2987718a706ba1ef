"""Liveliness tokens under attack (docs/emulator.md "Security"): a client holding one
process's Zenoh user and password, and nothing else, declares and drops that process's
ready token while the run is on.

- An agent's token, flapped ten times while the agent starts: the launcher must not take
  the DELETEs for the agent's death (before the fix it SIGKILLed the healthy agent 1 s
  later, once it had joined, and the run went on without it). The trace still equals
  ``swarm simulate``; nobody died. Without access control (``--insecure``) the same.
- The recorder's token, declared before the real recorder subscribes (the recorder is made
  slow to start, so that the race is won every time): the clock must wait for the real
  recorder's token, and the recording holds the scenario and every step.
"""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import zenoh
from emu_helpers import assert_traces_equal
from machine import generous
from test_attacks import process_env

from rangeswarm.channel import emulate
from rangeswarm.channel.emulator import free_port
from rangeswarm.channel.procs import Children
from rangeswarm.engine.sim import simulate
from rangeswarm.model.policies import POLICY_ROOT_ENV
from rangeswarm.net.auth import PASSWORD_ENV, USER_ENV, apply_client_auth
from rangeswarm.net.bridge import client_config, loopback
from rangeswarm.net.keys import key
from rangeswarm.spec.scenario import PAPER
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
    """Finds agent ``agent``'s process (its run key, its environment), opens a session with
    only that process's user and password (or none: ``steal=False``, a run without access
    control) and declares and drops ``ready/agent/<agent>`` ``times`` times, while the
    process starts."""

    def __init__(self, port: int, agent: int, steal: bool, times: int = 10) -> None:
        super().__init__()
        self.port, self.agent, self.steal, self.times = port, agent, steal, times
        self.flapped = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            run, env = process_env(self.port, self.agent)
            cfg = client_config(loopback(self.port), timeout_ms=60_000)
            if self.steal:
                apply_client_auth(cfg, {k: env[k] for k in (USER_ENV, PASSWORD_ENV)})
            with zenoh.open(cfg) as s:
                for _ in range(self.times):
                    token = s.liveliness().declare_token(key(run, "ready", "agent", self.agent))
                    time.sleep(0.05)
                    token.undeclare()  # type: ignore[no-untyped-call]
                    self.flapped += 1
                    time.sleep(0.1)
        except BaseException as exc:  # reported by the test
            self.error = exc


# a policy (the fixed ranges) whose import takes 2 s: the agents declare their ready tokens
# only after it, so that the whole flap falls in an agent's start, where it did harm
SLOW_POLICY = """
import time
time.sleep(2.0)
def policy(plan):
    return plan.initial_range.copy()
"""


@pytest.fixture
def slow_policy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    (tmp_path / "slow_start_policy.py").write_text(SLOW_POLICY)
    monkeypatch.setenv(POLICY_ROOT_ENV, str(tmp_path))
    return "slow_start_policy:policy"


def died(summary: dict[str, Any]) -> list[dict[str, Any]]:
    return [e for e in summary.get("events", []) if e.get("kind") == "died"]


@pytest.mark.parametrize("steal", [True, False], ids=["agent-3-credentials", "insecure"])
def test_token_flap_does_not_kill_a_healthy_agent(steal: bool, tmp_path: Path,
                                                  slow_policy: str) -> None:
    scenario = replace(PAPER, steps=300).with_policy(slow_policy)
    port, out = free_port(), tmp_path / "run"
    flapper = Flapper(port, 3, steal)
    flapper.start()
    try:
        kw: dict[str, Any] = {} if steal else {"auth": False}
        trace = emulate(scenario, out, port=port, run=RUN, **kw)
    finally:
        flapper.join(60)
    assert flapper.error is None, flapper.error
    summary = json.loads((out / "summary.json").read_text())
    assert flapper.flapped == 10 and summary["steps"] == scenario.steps
    assert died(summary) == [] and summary["reason"] == "completed"
    assert_traces_equal(trace, simulate(scenario))


def test_token_flap_under_the_realtime_clock(tmp_path: Path, slow_policy: str) -> None:
    scenario = replace(PAPER, steps=100).with_policy(slow_policy)
    out = tmp_path / "run"
    flapper = Flapper(port := free_port(), 3, True)
    flapper.start()
    try:
        emulate(scenario, out, clock="realtime", speed=5.0, port=port)
    finally:
        flapper.join(60)
    assert flapper.error is None, flapper.error
    summary = json.loads((out / "summary.json").read_text())
    assert flapper.flapped == 10 and summary["steps"] == scenario.steps
    assert died(summary) == [] and summary["agent_exit_codes"] == [0] * scenario.n


def test_a_token_back_spares_the_process(tmp_path: Path) -> None:
    """A lease that lapsed and recovered: the token went and is declared again; the
    launcher leaves the process running. Not back: the process is killed, and why says so."""

    class Sleepers(Children):
        def _agent_cmd(self, ids: Sequence[int]) -> list[str]:
            return [sys.executable, "-c", "import time; time.sleep(300)"]

    children = Sleepers(tmp_path / "logs")
    children._start_block((0,))
    children._start_block((1,))
    async def answer(i: int, back: bool) -> str:
        return await children.died(i, lambda: back, wait=0.5)

    try:
        assert asyncio.run(answer(0, True)) == ""
        why = asyncio.run(answer(1, False))
        assert children.agents[0].proc.poll() is None
        assert children.agents[1].proc.returncode == -9 and "killed by the launcher" in why
    finally:
        children.stop(term_timeout=0.2)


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
