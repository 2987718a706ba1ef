"""Shared helpers of the emulator tests."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rangeswarm.agents.state import AgentCore, AgentState
from rangeswarm.channel.faults import FaultDriver
from rangeswarm.engine.steplog import StepLog
from rangeswarm.engine.world import World
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.messages import decode_delivery, decode_report


def assert_traces_equal(emu: Trace, ref: Trace, steps: int | None = None) -> None:
    """Every array equal: floats to 1e-9 (NaN where NaN), bool/int exactly; ``steps``
    compares only the first completed steps of ``ref``."""
    s = emu.steps if steps is None else steps
    assert emu.steps == s
    for name, a in emu.arrays().items():
        b = ref.arrays()[name][: s + 1 if name == "positions" else s]
        assert a.shape == b.shape, name
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, equal_nan=True, err_msg=name)
        else:
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=name)


def run_in_process(s: Scenario, out: Path, stop_after: int | None = None,
                   make: Callable[[Scenario, int], AgentCore] = AgentState) -> None:
    """The emulator's message flow, with every message through its wire encoding
    (``make``: the agents' state, the numpy one by default). Crash faults go through the
    channel's own FaultDriver: a crash drops the agent's state, a restart makes a fresh
    one resumed with what the channel tells a fresh process (step, true position, the
    next_k it announced last)."""
    world, log = World(s), StepLog(out, s)
    agents: list[AgentCore | None] = [make(s, i) for i in range(s.n)]
    reports = [decode_report(a.report().to_wire(), s.n) for a in agents if a is not None]

    def kill(i: int) -> None:
        agents[i] = None

    async def respawn(i: int, k: int, position: np.ndarray, announced: int | None) -> None:
        fresh = agents[i] = make(s, i)
        fresh.resume(k, position, announced)
        reports[i] = decode_report(fresh.report().to_wire(), s.n)

    faults = FaultDriver(s, kill, respawn)
    for k in range(s.steps if stop_after is None else stop_after):
        if k in faults.restart_at:
            asyncio.run(faults.begin_round(k, world))
        faults.apply(k, world)
        sent = np.array([r.sends for r in reports])
        ranges = np.array([r.range or 0.0 for r in reports])
        nxt = np.array([r.next_k for r in reports])
        air = world.transmit(sent, ranges, nxt)
        faults.on_air(air)
        for j, a in enumerate(agents):
            if a is not None:
                reports[j] = decode_report(a.on_delivery(
                    decode_delivery(air.delivery_for(j).to_wire(), s.n)).to_wire(), s.n)
                assert reports[j].k == k + 1 and reports[j].control is not None
        controls = np.array([r.control if world.up[j] else (0.0, 0.0)
                             for j, r in enumerate(reports)])
        log.append(world.advance(controls))
        for j, r in enumerate(reports):
            if world.up[j]:
                np.testing.assert_array_equal(r.position, world.positions[j])
    log.close()
