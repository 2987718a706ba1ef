"""Fault injection in the reference simulator: seeded delivery loss and agent crashes."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rangeswarm.engine.sim import simulate
from rangeswarm.model.laws import delivery, pairwise_distances
from rangeswarm.spec.scenario import PAPER, Crash, Faults, ScenarioError, parse, to_toml
from rangeswarm.study.generate import random_scenario


def test_no_faults_means_no_drops() -> None:
    t = simulate(PAPER)
    assert t.dropped.sum() == 0 and t.summary()["dropped_deliveries"] == 0


def test_loss_is_seeded_and_roughly_at_the_rate() -> None:
    s = replace(random_scenario(8, seed=2, policy="fixed", steps=200),
                faults=Faults(loss=0.3))
    a, b = simulate(s), simulate(s)
    np.testing.assert_array_equal(a.delivered, b.delivered)
    clean = simulate(replace(s, faults=Faults()))
    in_range = a.delivered.sum() + a.dropped.sum()
    assert 0.2 < a.dropped.sum() / in_range < 0.4
    assert not np.array_equal(a.positions, clean.positions)
    other_seed = simulate(replace(s, seed=3))
    assert not np.array_equal(other_seed.delivered, a.delivered)


def test_dropped_deliveries_are_in_range_but_not_received() -> None:
    s = replace(PAPER.with_policy("lemma"), steps=60, faults=Faults(loss=0.5))
    t = simulate(s)
    assert t.dropped.sum() > 0
    for k in range(s.steps):
        in_range = delivery(pairwise_distances(t.positions[k]), np.nan_to_num(t.ranges[k]),
                            t.sent[k])
        assert not np.any(t.delivered[k] & ~in_range)
        np.testing.assert_array_equal(t.dropped[k], np.sum(in_range & ~t.delivered[k], axis=1))


def test_crashed_agent_is_silent_deaf_and_still_then_restarts_fresh() -> None:
    s = replace(PAPER.with_policy("lemma"), steps=60,
                faults=Faults(crashes=(Crash(agent=0, step=10, restart=30),)))
    t = simulate(s)
    down = slice(10, 30)
    assert not t.sent[down, 0].any()
    assert not t.delivered[down, :, 0].any() and not t.delivered[down, 0, :].any()
    np.testing.assert_array_equal(t.controls[down, 0], 0.0)
    np.testing.assert_array_equal(t.positions[10:31, 0], np.repeat(t.positions[10:11, 0], 21, 0))
    assert t.sent[30, 0] and t.ranges[30, 0] == PAPER.agents[0].range
    assert not t.sent[9, 0] or t.ranges[9, 0] != PAPER.agents[0].range


def test_crash_without_restart() -> None:
    s = replace(PAPER, steps=50, faults=Faults(crashes=(Crash(agent=3, step=5),)))
    t = simulate(s)
    assert not t.sent[5:, 3].any()
    np.testing.assert_array_equal(t.positions[5:, 3], np.repeat(t.positions[5:6, 3], 46, 0))


def test_faults_round_trip_through_toml() -> None:
    s = replace(PAPER, faults=Faults(loss=0.1, crashes=(Crash(1, 5, 9), Crash(2, 3))))
    assert parse(tomllib.loads(to_toml(s))) == s


@pytest.mark.parametrize(
    ("faults", "message"),
    [
        ({"loss": 1.0}, r"^faults\.loss: must lie in \[0, 1\)"),
        ({"delay": 1.0}, r"^faults\.delay: unknown key"),
        ({"crash": [{"agent": 9, "step": 1}]}, r"^faults\.crash\[0\]\.agent: no agent 9"),
        ({"crash": [{"agent": 1}]}, r"^faults\.crash\[0\]\.step: missing"),
        ({"crash": [{"agent": 1, "step": 5, "restart": 5}]}, r"restart: must be >= 6"),
        ({"crash": [{"agent": 1, "step": 5, "restart": 20}, {"agent": 1, "step": 10}]},
         r"overlap"),
    ],
)
def test_invalid_faults_name_the_key(faults: dict[str, Any], message: str) -> None:
    data = tomllib.loads(to_toml(PAPER))
    data["faults"] = faults
    with pytest.raises(ScenarioError, match=message):
        parse(data)


def test_realtime_faults_and_drift_round_trip_through_toml() -> None:
    agents = (replace(PAPER.agents[0], drift=0.01), *PAPER.agents[1:3],
              replace(PAPER.agents[3], drift=-0.02))
    s = replace(PAPER, agents=agents, faults=Faults(
        loss=0.1, crashes=(Crash(1, 5, 9),), latency=0.02, jitter=0.005,
        channel_restarts=(50, 120)))
    text = to_toml(s)
    assert "drift = 0.01" in text and "[[faults.channel_restart]]" in text
    assert parse(tomllib.loads(text)) == s
    assert "drift" not in to_toml(PAPER) and "latency" not in to_toml(PAPER)


@pytest.mark.parametrize(
    ("faults", "message"),
    [
        ({"latency": -0.1}, r"^faults\.latency: must be >= 0"),
        ({"jitter": "x"}, r"^faults\.jitter: must be a number"),
        ({"channel_restart": [{"step": 0}]}, r"^faults\.channel_restart\[0\]\.step: must be >= 1"),
        ({"channel_restart": [{"step": 400}]}, r"channel_restart\[0\]\.step: must be < steps"),
        ({"channel_restart": [{"step": 9}, {"step": 9}]}, r"\[1\]\.step: .* strictly increasing"),
        ({"channel_restart": [{"at": 9}]}, r"^faults\.channel_restart\[0\]\.at: unknown key"),
        ({"channel_restart": {"step": 9}}, r"^faults\.channel_restart: must be an array"),
    ],
)
def test_invalid_realtime_faults_name_the_key(faults: dict[str, Any], message: str) -> None:
    data = tomllib.loads(to_toml(PAPER))
    data["faults"] = faults
    with pytest.raises(ScenarioError, match=message):
        parse(data)


@pytest.mark.parametrize("drift", [0.5, -0.5, "fast"])
def test_invalid_drift_names_the_key(drift: Any) -> None:
    data = tomllib.loads(to_toml(PAPER))
    data["agents"][2]["drift"] = drift
    with pytest.raises(ScenarioError, match=r"^agents\[2\]\.drift: must"):
        parse(data)
