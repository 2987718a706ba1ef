"""The trace audit: lost edges agree with the simulator's count, and the clairvoyant bound
is a lower bound of every lossless run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.engine.sim import simulate
from rangeswarm.model.schedules import At, Every
from rangeswarm.spec.scenario import PAPER, AgentSpec, Allow, Crash, Faults, Scenario
from rangeswarm.study.audit import (
    Edge,
    clairvoyant_energy,
    first_lost_edge,
    in_range,
    lost_edges,
    needed_ranges,
    previous_send,
)
from rangeswarm.study.generate import random_scenario

KINDS = ["sync", "periodic:1-4", "random:1-5", "at:1-3", "bursty:2-6"]


def test_previous_send() -> None:
    sent = np.array([[1, 0], [0, 0], [1, 1], [1, 0]], dtype=bool)
    np.testing.assert_array_equal(previous_send(sent), [[-1, -1], [0, -1], [0, -1], [2, 2]])


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 9), st.integers(0, 10**6), st.sampled_from(KINDS),
       st.sampled_from(["fixed", "lemma", "alg1", "safe"]))
def test_lost_edges_match_the_simulators_count(n: int, seed: int, kind: str,
                                               policy: str) -> None:
    t = simulate(random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=80))
    edges = lost_edges(t)
    assert len(edges) == t.lost.sum()
    per = np.zeros_like(t.lost)
    for e in edges:
        per[e.step, e.sender] += 1
        assert t.delivered[previous_send(t.sent)[e.step, e.sender], e.sender, e.receiver]
        assert not t.delivered[e.step, e.sender, e.receiver]
    np.testing.assert_array_equal(per, t.lost)
    assert first_lost_edge(t) == (edges[0] if edges else None)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 9), st.integers(0, 10**6), st.sampled_from(KINDS),
       st.sampled_from(["lemma", "safe"]))
def test_bound_is_below_every_lossless_run(n: int, seed: int, kind: str, policy: str) -> None:
    t = simulate(random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=80))
    if t.lost.sum() == 0:
        need = needed_ranges(t)
        assert np.all(need[t.sent] <= t.ranges[t.sent])
        assert clairvoyant_energy(t) <= t.energy.sum()
    assert np.all(np.isnan(needed_ranges(t)[~t.sent]))


def test_bound_by_hand() -> None:
    # Two agents 1 apart: 0 sends at 0 (initial range 2.0, reaches 1) and at 2.
    s = Scenario(name="hand", steps=3, T=0.1, gamma=1.0, policy="fixed", agents=(
        AgentSpec((0.0, 0.0), 2.0, At((0, 2))), AgentSpec((1.0, 0.0), 0.5, At((9,)))))
    t = simulate(s)
    d2 = float(np.hypot(*(t.positions[2, 0] - t.positions[2, 1])))
    assert clairvoyant_energy(t) == 2.0**2 + d2**2


def test_first_lost_edge_of_a_pull() -> None:
    # agents 0 and 2 each reach only agent 1: no spanning tree, allowed on purpose
    pull = Scenario(name="pull", steps=3, T=0.2, gamma=10.0, policy="fixed",
                    allow=Allow(no_spanning_tree=True), agents=(
        AgentSpec((0.0, 0.0), 1.0, Every(1)),
        AgentSpec((1.0, 0.0), 0.5, At((5,))),
        AgentSpec((4.0, 0.0), 3.0, Every(1)),
    ))
    assert first_lost_edge(simulate(pull)) == Edge(step=1, sender=0, receiver=1)


def test_paper_alg1_is_lossless_and_above_its_bound() -> None:
    t = simulate(PAPER)
    assert lost_edges(t) == []
    assert 0 < clairvoyant_energy(t) < t.energy.sum()


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 8), st.integers(0, 10**6), st.sampled_from(KINDS),
       st.sampled_from(["fixed", "lemma", "alg1", "safe"]), st.floats(0.0, 0.5),
       st.integers(0, 40))
def test_lost_edges_match_the_simulator_under_faults(
    n: int, seed: int, kind: str, policy: str, loss: float, crash: int
) -> None:
    base = random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=60)
    faults = Faults(loss=loss, crashes=(Crash(n - 1, crash, crash + 7),))
    t = simulate(replace(base, faults=faults))
    edges = lost_edges(t)
    assert len(edges) == t.lost.sum()
    per = np.zeros_like(t.lost)
    for e in edges:
        per[e.step, e.sender] += 1
    np.testing.assert_array_equal(per, t.lost)
    # in range = delivered plus dropped
    np.testing.assert_array_equal(in_range(t).sum(axis=-1), t.delivered.sum(axis=-1) + t.dropped)


def test_a_restarted_agent_transmits_with_its_initial_range() -> None:
    # Regression (found by the test above): at the restart step the simulator delivered with
    # the range planned before the crash while charging and recording the initial range.
    base = random_scenario(2, seed=0, schedule="sync", policy="lemma", steps=20)
    t = simulate(replace(base, faults=Faults(crashes=(Crash(1, 5, 12),))))
    assert t.ranges[12, 1] == base.agents[1].range
    np.testing.assert_array_equal(in_range(t), t.delivered)  # no loss: delivered = in range
    assert len(lost_edges(t)) == t.lost.sum()
