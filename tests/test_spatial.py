"""The grid delivery and the sparse control sum equal the dense laws bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rangeswarm.engine.sim import simulate
from rangeswarm.model import spatial
from rangeswarm.model.laws import delivery, pairwise_distances
from rangeswarm.model.spatial import sparse_delivery
from rangeswarm.study.generate import random_scenario

SLOW_OK = [HealthCheck.too_slow]  # a loaded machine may generate slowly; that is no failure

# Coordinates on a coarse lattice (coincident points, exact ties) or anywhere in a box.
lattice = st.integers(-4, 4).map(lambda k: k * 0.75)
anywhere = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=True)
coordinate = st.one_of(lattice, anywhere, st.sampled_from([0.0, -0.0, 1e-300, 5e-324]))


Team = tuple[np.ndarray, np.ndarray, np.ndarray]  # positions, ranges, sent


@st.composite
def teams(draw: st.DrawFn) -> Team:
    """(positions, ranges, sent) where many ranges lie exactly on, or one ulp around, a
    distance to another agent, plus 0, -0.0, inf, NaN and negative ranges."""
    n = draw(st.integers(1, 24))
    pos = np.array(draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n)))
    dist = pairwise_distances(pos)
    ranges = np.empty(n)
    for i in range(n):
        kind = draw(st.sampled_from(["on", "below", "above", "free", "special"]))
        j = draw(st.integers(0, n - 1))
        if kind == "on":
            ranges[i] = dist[i, j]
        elif kind == "below":
            ranges[i] = np.nextafter(dist[i, j], -np.inf)
        elif kind == "above":
            ranges[i] = np.nextafter(dist[i, j], np.inf)
        elif kind == "free":
            ranges[i] = draw(st.floats(0.0, 3e3))
        else:
            ranges[i] = draw(st.sampled_from([0.0, -0.0, np.inf, np.nan, -1.0, 5e-324,
                                              1.7e308]))
    sent = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=np.bool_)
    return pos, ranges, sent


def check_equal(pos: np.ndarray, ranges: np.ndarray, sent: np.ndarray,
                cell: float | None = None, grid: bool = True) -> spatial.Deliveries:
    dist = pairwise_distances(pos)
    dense = delivery(dist, ranges, sent)
    sparse = sparse_delivery(pos, ranges, sent, cell=cell, index=grid)
    np.testing.assert_array_equal(sparse.dense(), dense)
    # Bitwise: the same float64 distances, not merely close ones.
    assert sparse.distance.tobytes() == dist[sparse.sender, sparse.receiver].tobytes()
    key = sparse.sender * pos.shape[0] + sparse.receiver
    assert np.all(np.diff(key) > 0), "pairs must be sorted by sender then receiver"
    return sparse


@settings(max_examples=300, deadline=None, suppress_health_check=SLOW_OK)
@given(teams())
def test_sparse_delivery_equals_dense_law(team: Team) -> None:
    check_equal(*team)


@settings(max_examples=300, deadline=None, suppress_health_check=SLOW_OK)
@given(teams())
def test_one_sender_is_its_row_of_the_dense_law(team: Team) -> None:
    """The real-time channel's law for one report: the sender's row, the same bits."""
    pos, ranges, _ = team
    dist = pairwise_distances(pos)
    for i in range(pos.shape[0]):
        only = np.arange(pos.shape[0]) == i
        row = delivery(dist, np.where(only, ranges, 0.0), only)[i]
        j, d = spatial.one_sender(pos, i, float(ranges[i]))
        np.testing.assert_array_equal(j, np.flatnonzero(row))
        assert d.tobytes() == dist[i, j].tobytes()


@settings(max_examples=150, deadline=None, suppress_health_check=SLOW_OK)
@given(teams())
def test_small_teams_take_the_dense_law_with_the_same_pairs(team: Team) -> None:
    """The default for N <= DENSE_UP_TO is the dense path: same pairs, bits and order."""
    grid = check_equal(*team)
    dense = check_equal(*team, grid=False)
    default = sparse_delivery(*team)
    for got in (dense, default):
        for a, b in ((got.sender, grid.sender), (got.receiver, grid.receiver),
                     (got.distance, grid.distance)):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


@settings(max_examples=150, deadline=None, suppress_health_check=SLOW_OK)
@given(teams(), st.floats(1e-3, 1e4))
def test_any_cell_size_gives_the_same_pairs(team: Team, cell: float) -> None:
    check_equal(*team, cell=cell)


@settings(max_examples=50, deadline=None, suppress_health_check=SLOW_OK)
@given(teams())
def test_small_chunks_give_the_same_pairs(team: Team) -> None:
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(spatial, "CHUNK", 16)
        check_equal(*team)


def test_exact_boundary_and_coincident_points() -> None:
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [0.1, 0.2], [0.3, 0.0]])
    d01 = pairwise_distances(pos)[0, 1]  # 5.0 exactly
    ranges = np.array([d01, 0.0, 0.0, np.nextafter(pairwise_distances(pos)[3, 4], 0.0), 1.0])
    sparse = check_equal(pos, ranges, np.ones(5, dtype=np.bool_))
    pairs = set(zip(sparse.sender.tolist(), sparse.receiver.tolist(), strict=True))
    assert {(0, 1), (0, 2), (1, 2), (2, 1)} <= pairs  # on the boundary, and range 0
    assert not any(i == 3 and j == 4 for i, j in pairs)  # one ulp short


@pytest.mark.parametrize("d", [5e-324, 1e-300, 1.7e308, np.finfo(np.float64).max])
def test_extreme_ranges(d: float) -> None:
    pos = np.array([[0.0, 0.75], [1e-300, 0.75], [-3.0, 2.0], [1e6, -1e6]])
    for n in (1, 4):
        check_equal(pos[:n], np.full(n, d), np.ones(n, dtype=np.bool_))


def test_matches_every_step_of_a_simulated_run() -> None:
    trace = simulate(random_scenario(60, seed=3, schedule="random:1-4", steps=25))
    for k in range(trace.sent.shape[0]):
        sparse = sparse_delivery(trace.positions[k], trace.ranges[k], trace.sent[k])
        np.testing.assert_array_equal(sparse.dense(), trace.delivered[k])


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        sparse_delivery([[0.0, np.nan]], [1.0], [True])
    with pytest.raises(ValueError, match="span overflows"):
        sparse_delivery([[-1.5e308, 0.0], [1.5e308, 0.0]], [1.0, 1.0], [True, True])
    with pytest.raises(ValueError, match="shape"):
        sparse_delivery([[0.0, 0.0]], [1.0, 2.0], [True])


@pytest.mark.parametrize(("policy", "schedule"), [("fixed", "sync"), ("fixed", "bursty:2-4"),
                                                  ("alg1", "random:1-4")])
def test_lost_edges_follow_the_simulator(policy: str, schedule: str) -> None:
    trace = simulate(random_scenario(30, seed=4, schedule=schedule, policy=policy, steps=60))
    reached = np.zeros(0, dtype=np.int64)
    for k in range(trace.sent.shape[0]):
        now = sparse_delivery(trace.positions[k], trace.ranges[k], trace.sent[k])
        lost, reached = spatial.lost_edges(reached, now, trace.sent[k])
        np.testing.assert_array_equal(lost, trace.lost[k], err_msg=f"step {k}")
    if policy == "fixed":
        assert trace.lost.sum() > 0  # the comparison covered real losses
