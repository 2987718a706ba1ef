"""The channel's World and the agents' AgentState, wired in one process without Zenoh:
the protocol itself reproduces the simulator; the step log survives interruption."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from emu_helpers import assert_traces_equal, run_in_process

from rangeswarm.agents.state import AgentState, ProtocolError
from rangeswarm.engine.sim import simulate
from rangeswarm.engine.steplog import LOG_NAME, StepLog, finish, recover
from rangeswarm.engine.world import World
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, Scenario
from rangeswarm.study.generate import random_scenario

SCENARIOS = {
    "paper-fixed": PAPER.with_policy("fixed"),
    "paper-lemma": PAPER.with_policy("lemma"),
    "paper-alg1": PAPER,
    "periodic": random_scenario(6, seed=3, schedule="periodic:1-4", steps=120),
    "at": random_scenario(5, seed=4, schedule="at:1-3", policy="lemma", steps=120),
    "random": random_scenario(6, seed=5, schedule="random:1-5", steps=120),
    "bursty": random_scenario(5, seed=6, schedule="bursty:2-6", steps=120),
    # safe reads the held messages and their ages (its certificate), as the simulator does
    "random-safe": random_scenario(6, seed=13, schedule="random:1-5", policy="safe",
                                   steps=150),
    "bursty-safe": random_scenario(5, seed=6, schedule="bursty:2-6", policy="safe",
                                   steps=150),
}


@pytest.mark.parametrize("scenario", SCENARIOS.values(), ids=SCENARIOS.keys())
def test_protocol_reproduces_simulator(scenario: Scenario, tmp_path: Path) -> None:
    run_in_process(scenario, tmp_path)
    trace = finish(tmp_path, {"engine": "in-process"})
    ref = simulate(scenario)
    assert_traces_equal(trace, ref)
    assert trace.summary() == ref.summary()
    assert_traces_equal(load_run(tmp_path), ref)


def test_partial_log_recovers_completed_steps(tmp_path: Path) -> None:
    s = replace(PAPER, steps=50)
    run_in_process(s, tmp_path, stop_after=17)
    with open(tmp_path / LOG_NAME, "ab") as f:  # a torn record after the last complete one
        f.write(b"\x01" * 40)
    trace = finish(tmp_path)
    assert trace.steps == 17
    assert_traces_equal(trace, simulate(s), steps=17)
    assert load_run(tmp_path).steps == 17


def test_recover_rejects_foreign_file(tmp_path: Path) -> None:
    StepLog(tmp_path, PAPER).close()
    (tmp_path / LOG_NAME).write_bytes(b"not a log")
    with pytest.raises(ValueError, match="not a step log"):
        recover(tmp_path)


def test_agent_rejects_out_of_step_delivery() -> None:
    s = PAPER
    world = World(s)
    agent = AgentState(s, 0)
    air = world.transmit(np.ones(4, bool), s.initial_ranges(), np.ones(4, np.int64))
    d = air.delivery_for(0)
    stale = replace(d, k=5)
    with pytest.raises(ProtocolError):
        agent.on_delivery(stale)
    no_ack = replace(d, acked=None, distance=None)
    with pytest.raises(ProtocolError):
        agent.on_delivery(no_ack)
    for ids in ([0, 2], [0]):
        own = np.array(ids, dtype=np.int64)  # the agent's own id among the senders, acked
        with pytest.raises(ProtocolError, match="own id"):
            agent.on_delivery(replace(d, senders=own, positions=np.zeros((own.size, 2)),
                                      next_k=np.ones(own.size, np.int64)))
        with pytest.raises(ProtocolError, match="own id"):
            agent.on_delivery(replace(d, acked=own, distance=np.ones(own.size)))
    assert agent.k == 0  # rejected deliveries leave the state untouched
    agent.on_delivery(d)
    assert agent.k == 1


@pytest.mark.parametrize("seed", range(5))
def test_vectorized_deliveries_equal_one_by_one(seed: int) -> None:
    s = random_scenario(7, seed=seed, schedule="random:1-3", steps=40)
    world = World(s)
    rng = np.random.default_rng(seed)
    for k in range(5):
        sent = rng.random(7) < 0.6
        air = world.transmit(sent, s.initial_ranges() * rng.uniform(0.5, 2.0, 7),
                             np.full(7, k + 2))
        assert air.wire() == [air.delivery_for(j).to_wire() for j in range(7)]
        world.advance(rng.normal(size=(7, 2)))


def test_world_energy_ledger_and_lost_edges() -> None:
    s = PAPER
    world = World(s)
    sent = np.array([True, True, False, True])
    air = world.transmit(sent, s.initial_ranges(), np.full(4, 3))
    assert np.isnan(air.ranges[2]) and air.energy[2] == 0.0
    np.testing.assert_allclose(world.energy_total, sent * s.initial_ranges() ** 2)
    world.advance(np.zeros((4, 2)))
    air = world.transmit(sent, np.zeros(4), np.full(4, 3))  # range 0: every edge is lost
    np.testing.assert_array_equal(air.lost, np.sum(
        World(s).transmit(sent, s.initial_ranges(), np.full(4, 3)).heard, axis=1))
