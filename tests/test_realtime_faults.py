"""Faults under the real-time clock: the laws and RtWorld without Zenoh, then short real
runs (channel.realtime, agents.realtime) with loss, latency, crashes, channel restarts."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from channel.realtime import emulate_realtime
from channel.rtworld import RtWorld
from rangeswarm.faults import dropped_deliveries
from rangeswarm.rtfaults import delivery_delays
from rangeswarm.rtwire import RtAck, RtReport
from rangeswarm.scenario import Faults, Scenario, load


def paper(steps: int, **faults: Any) -> Scenario:
    return dataclasses.replace(load("paper"), steps=steps, faults=Faults(**faults))


def feed(world: RtWorld, order: np.random.Generator) -> list[Any]:
    """Every agent reports (and transmits) each own step at its initial position, the
    agents of a step in a random arrival order; returns everything to publish."""
    s = world.scenario
    out = []
    for k in range(s.steps):
        for i in order.permutation(s.n):
            rep = RtReport(int(i), k, 1.0 + k, s.positions()[i], None, s.agents[i].range,
                           k + 1)
            out += world.on_report(rep, 1.0 + k, 0.0)
    return out


def test_loss_drops_the_seeded_deliveries_whatever_the_arrival_order() -> None:
    s = paper(1000, loss=0.3)
    a, b = RtWorld(s), RtWorld(s)
    outs = feed(a, np.random.default_rng(1))
    feed(b, np.random.default_rng(2))
    np.testing.assert_array_equal(a.dropped_to, b.dropped_to)
    np.testing.assert_array_equal(a.delivered, b.delivered)
    in_range = a.delivered | a.dropped_to
    assert (in_range.sum(axis=2) > 0).all()  # every transmission reaches someone
    for k in range(s.steps):  # the lockstep law, keyed by (k, sender, receiver)
        np.testing.assert_array_equal(
            a.dropped_to[k], dropped_deliveries(s.seed, k, s.n, 0.3) & in_range[k])
    np.testing.assert_array_equal(a.dropped, a.dropped_to.sum(axis=2))
    assert not (a.delivered & a.dropped_to).any()
    rate = a.dropped.sum() / in_range.sum()
    assert abs(rate - 0.3) < 0.03, rate  # about 7000 in-range deliveries
    for o in outs:  # a dropped delivery is neither published nor acknowledged
        if isinstance(o.message, RtAck):
            assert not a.dropped_to[o.k, o.sender, o.message.receivers].any()
        else:
            assert a.delivered[o.k, o.sender, o.to]
    assert a.energy.sum() == pytest.approx(1000 * sum(x.range ** 2 for x in s.agents))


def test_no_loss_drops_nothing() -> None:
    w = RtWorld(paper(20))
    feed(w, np.random.default_rng(0))
    assert w.dropped.sum() == 0 and not w.dropped_to.any() and w.delivered.any()


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_realtime_run_with_loss(tmp_path: Path) -> None:
    s = paper(100, loss=0.2)
    emulate_realtime(s, tmp_path / "run", speed=10.0)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == 100
    assert summary["agent_exit_codes"] == [0, 0, 0, 0]
    with np.load(tmp_path / "run" / "trace.npz") as data:
        dropped, to, delivered = data["dropped"], data["dropped_to"], data["delivered"]
    assert dropped.sum() > 0 and summary["dropped_deliveries"] == int(dropped.sum())
    assert summary["fault_counts"]["dropped"] == int(dropped.sum())
    np.testing.assert_array_equal(dropped, to.sum(axis=2))
    for k in range(100):  # exactly the seeded decisions among the in-range deliveries
        law = dropped_deliveries(s.seed, k, s.n, 0.2)
        np.testing.assert_array_equal(to[k], law & (to[k] | delivered[k]))
    events = [json.loads(line) for line in
              (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert sum(len(e["receivers"]) for e in events if e["kind"] == "dropped") == dropped.sum()
    assert all(e["time"] >= 0 for e in events)


def test_delays_are_seeded_and_within_latency_plus_jitter() -> None:
    d = delivery_delays(7, 2, 11, 1000, 0.01, 0.02)
    np.testing.assert_array_equal(d, delivery_delays(7, 2, 11, 1000, 0.01, 0.02))
    assert (d >= 0.01).all() and (d < 0.03).all() and abs(d.mean() - 0.02) < 0.002
    assert not np.array_equal(d, delivery_delays(7, 2, 12, 1000, 0.01, 0.02))
    np.testing.assert_array_equal(delivery_delays(7, 2, 11, 3, 0.01, 0.0), [0.01] * 3)
