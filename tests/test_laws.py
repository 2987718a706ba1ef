"""Unit tests of the pure laws."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rangeswarm.model.laws import (
    consensus_control,
    delivery,
    has_spanning_tree,
    norm2,
    pairwise_distances,
    saturate,
    spread,
    transmit_energy,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)


def test_saturate_keeps_small_and_scales_large() -> None:
    z = np.array([[0.3, 0.4], [3.0, 4.0], [0.0, 0.0]])
    out = saturate(z, 1.0)
    np.testing.assert_array_equal(out[0], [0.3, 0.4])
    np.testing.assert_allclose(out[1], [0.6, 0.8])
    np.testing.assert_array_equal(out[2], [0.0, 0.0])


def test_saturate_boundary_is_inclusive() -> None:
    z = np.array([[0.6, 0.8]])  # norm exactly 1
    np.testing.assert_array_equal(saturate(z, 1.0), z)


@given(arrays(np.float64, (7, 2), elements=finite), st.floats(0.01, 10.0))
def test_saturate_never_exceeds_gamma_and_keeps_direction(z: np.ndarray, gamma: float) -> None:
    out = saturate(z, gamma)
    assert np.all(norm2(out) <= gamma * (1 + 1e-12))
    cross = z[:, 0] * out[:, 1] - z[:, 1] * out[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-6 * (1 + np.abs(z).max()) ** 2)
    assert np.all(z[:, 0] * out[:, 0] + z[:, 1] * out[:, 1] >= 0)


def test_consensus_control_sums_only_valid_neighbours() -> None:
    own = np.array([0.0, 0.0])
    held = np.array([[0.1, 0.0], [0.0, 0.2], [50.0, 50.0]])
    valid = np.array([True, True, False])
    u = consensus_control(own, held, valid, gamma=1.0)
    np.testing.assert_allclose(u, [0.1, 0.2])


def test_consensus_control_saturates() -> None:
    u = consensus_control(np.zeros(2), np.array([[10.0, 0.0]]), np.array([True]), gamma=2.0)
    np.testing.assert_allclose(u, [2.0, 0.0])


def test_consensus_control_one_row_equals_batch_bitwise() -> None:
    rng = np.random.default_rng(3)
    n = 33
    pos = rng.normal(size=(n, 2))
    held = rng.normal(size=(n, n, 2))
    valid = rng.random((n, n)) < 0.5
    full = consensus_control(pos, held, valid, 0.7)
    for j in range(n):
        one = consensus_control(pos[j][None], held[j][None], valid[j][None], 0.7)[0]
        assert np.array_equal(one, full[j])


def test_pairwise_distances_symmetric_zero_diagonal() -> None:
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [-1.0, 0.0]])
    d = pairwise_distances(pos)
    np.testing.assert_allclose(d, [[0, 5, 1], [5, 0, np.hypot(4, 4)], [1, np.hypot(4, 4), 0]])
    assert np.array_equal(d, d.T)


def test_delivery_is_inclusive_directed_and_needs_sending() -> None:
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    d = pairwise_distances(pos)
    heard = delivery(d, np.array([5.0, 0.5, 1.0]), np.array([True, True, False]))
    assert heard.tolist() == [[False, True, True], [False, False, False], [False, False, False]]


def test_transmit_energy() -> None:
    e = transmit_energy(np.array([2.0, 3.0]), np.array([True, False]), 0.5, 3.0)
    np.testing.assert_allclose(e, [4.0, 0.0])


def test_spread() -> None:
    assert spread(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])) == pytest.approx(np.sqrt(5))


@pytest.mark.parametrize(
    ("edges", "expected"),
    [
        ([(0, 1), (1, 2)], True),
        ([(1, 0), (1, 2)], True),
        ([(0, 1), (2, 1)], False),
        ([(0, 1), (1, 2), (2, 3), (3, 4)], True),
        ([], False),
    ],
)
def test_has_spanning_tree(edges: list[tuple[int, int]], expected: bool) -> None:
    n = 5 if any(4 in e for e in edges) else 3
    adj = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        adj[i, j] = True
    assert has_spanning_tree(adj) is expected
