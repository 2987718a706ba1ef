"""The one judge: a round judged at once equals its senders judged one by one, in any
order (lockstep feeds rounds, real time single reports), with faults and lost edges."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_spatial import Team, teams

from rangeswarm.engine.core import Judge
from rangeswarm.spec.scenario import PAPER, Faults, Scenario
from rangeswarm.study.generate import random_scenario


def scenario_of(n: int, loss: float) -> Scenario:
    s = random_scenario(n, seed=3)
    return replace(s, faults=replace(s.faults, loss=loss)) if loss else s


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(team=teams(), data=st.data())
def test_a_round_is_its_senders_one_by_one(team: Team, data: st.DataObject) -> None:
    pos, ranges, sent = team
    n = pos.shape[0]
    loss = data.draw(st.sampled_from([0.0, 0.3]), label="loss")
    whole, single = Judge(scenario_of(n, loss)), Judge(scenario_of(n, loss))
    with np.errstate(over="ignore", invalid="ignore"):  # inf ranges here: inf energy
        check_steps(whole, single, pos, ranges, sent, loss, data)


def check_steps(whole: Judge, single: Judge, pos: np.ndarray, ranges: np.ndarray,
                sent: np.ndarray, loss: float, data: st.DataObject) -> None:
    n = pos.shape[0]
    for k in range(data.draw(st.integers(1, 3), label="steps")):
        shrink = data.draw(st.sampled_from([1.0, 0.5, 0.0]), label="shrink")  # lose edges
        up = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="up"))
        now = sent & up
        v = whole.judge(k, pos, now, ranges * shrink, up)
        order = data.draw(st.permutations(np.flatnonzero(now).tolist()), label="order")
        for i in order:
            one = np.zeros(n, dtype=np.bool_)
            one[i] = True
            w = single.judge(k, pos, one, ranges * shrink, up)
            mine = v.in_range.sender == i
            np.testing.assert_array_equal(w.in_range.receiver, v.in_range.receiver[mine])
            assert w.in_range.distance.tobytes() == v.in_range.distance[mine].tobytes()
            np.testing.assert_array_equal(w.pairs.receiver, v.pairs.receiver[v.pairs.sender == i])
            assert w.energy[i].tobytes() == v.energy[i].tobytes()
            assert w.lost[i] == v.lost[i] and w.lost.sum() == w.lost[i]
            if loss:
                assert w.dropped is not None and v.dropped is not None
                assert w.dropped[i] == v.dropped[i]
        for i in range(n):  # the same reach afterwards, whatever the order
            np.testing.assert_array_equal(single.reach(i), whole.reach(i))


def test_lost_edges_and_loss_are_counted() -> None:
    """Not vacuous: a shrinking range loses edges, a loss fault drops deliveries."""
    s = replace(PAPER, faults=Faults(loss=0.5))
    judge, n = Judge(s), s.n
    pos, up = s.positions(), np.ones(s.n, dtype=np.bool_)
    everyone = np.ones(n, dtype=np.bool_)
    first = judge.judge(0, pos, everyone, np.full(n, 1e9), up)
    assert first.dropped is not None and first.dropped.sum() > 0
    assert first.in_range.receiver.size == n * (n - 1)  # everyone in range, some dropped
    second = judge.judge(1, pos, everyone, np.zeros(n), up)
    np.testing.assert_array_equal(second.lost, np.full(n, n - 1))  # in range, not delivered
    assert second.energy.sum() == 0.0
