"""The reference simulator on the paper's example: the claims of Section V, from the trace."""

from __future__ import annotations

import numpy as np
import pytest

from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import PAPER


@pytest.fixture(scope="module", params=["fixed", "lemma", "alg1"])
def trace(request: pytest.FixtureRequest) -> Trace:
    return simulate(PAPER.with_policy(request.param))


def test_consensus_reached_and_no_edge_lost(trace: Trace) -> None:
    s = trace.summary()
    assert s["consensus_step"] is not None and s["consensus_step"] < 200
    assert s["final_spread"] <= 1e-6
    assert s["lost_edges"] == 0


def test_controls_bounded_by_gamma(trace: Trace) -> None:
    assert np.all(np.hypot(trace.controls[..., 0], trace.controls[..., 1]) <= PAPER.gamma + 1e-12)


def test_first_step_uses_initial_ranges_and_initial_graph(trace: Trace) -> None:
    np.testing.assert_array_equal(trace.ranges[0], PAPER.initial_ranges())
    # Section V's G[0]: 1 -> 2, 1 -> 4, 2 -> 1, 3 -> 4, 4 -> 3 (0-based below).
    expected = np.zeros((4, 4), dtype=bool)
    for i, j in [(0, 1), (0, 3), (1, 0), (2, 3), (3, 2)]:
        expected[i, j] = True
    np.testing.assert_array_equal(trace.delivered[0], expected)


def test_alg1_ranges_go_to_zero() -> None:
    t = simulate(PAPER.with_policy("alg1"))
    assert np.all(t.ranges[-1] < 1e-12)
    assert np.all(t.ranges[0] > 1.0)


def test_lemma_ranges_settle_at_gamma_T() -> None:
    t = simulate(PAPER.with_policy("lemma"))
    np.testing.assert_allclose(t.ranges[-50:], PAPER.gamma * PAPER.T, rtol=1e-9)


def test_fixed_energy_grows_linearly_alg1_energy_converges() -> None:
    fixed = simulate(PAPER.with_policy("fixed")).energy.sum(axis=1)
    per_step = float(np.sum(PAPER.initial_ranges() ** 2))
    np.testing.assert_allclose(fixed, per_step)  # constant per step: linear growth
    alg1 = np.cumsum(simulate(PAPER.with_policy("alg1")).energy.sum(axis=1))
    tail = alg1[-1] - alg1[len(alg1) // 2]
    assert tail <= 1e-12 * alg1[-1]  # the second half adds nothing measurable
    assert alg1[-1] < 0.1 * fixed.sum()


def test_fixed_range_baseline_matches_fixed_policy() -> None:
    t = simulate(PAPER.with_policy("alg1"))
    f = simulate(PAPER.with_policy("fixed"))
    assert t.summary()["fixed_range_energy"] == pytest.approx(f.summary()["total_energy"])
