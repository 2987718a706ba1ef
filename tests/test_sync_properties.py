"""Core properties of the synchronous case (everyone transmits every step): bounded control,
the team stays in the convex hull of its previous positions, the spread never grows, and
the paper's range laws and ours lose no edge."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.engine.sim import simulate_batch
from rangeswarm.model.laws import FloatArray
from rangeswarm.runs.trace import Trace
from rangeswarm.study.audit import lost_edges
from rangeswarm.study.generate import random_scenario

TOL = 1e-12


def hull_normals(points: FloatArray) -> FloatArray:
    """Outward unit normals of the edges of the convex hull of 2-D points (monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < 3:
        return np.zeros((0, 2))

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    hull = chain(pts)[:-1] + chain(pts[::-1])[:-1]  # counter-clockwise
    edges = np.diff(np.array([*hull, hull[0]]), axis=0)
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    lengths = np.hypot(normals[:, 0], normals[:, 1])
    out: FloatArray = normals[lengths > 0] / lengths[lengths > 0, None]
    return out


def assert_inside_previous_hull(trace: Trace) -> None:
    angles = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    fan = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for k in range(trace.steps):
        before, after = trace.positions[k], trace.positions[k + 1]
        dirs = np.vstack([fan, hull_normals(before)])  # hull normals make the test exact
        scale = TOL * (1.0 + np.abs(before).max())
        assert np.all((after @ dirs.T).max(axis=0) <= (before @ dirs.T).max(axis=0) + scale), k


@settings(max_examples=20, deadline=None)
@given(st.integers(2, 10), st.integers(0, 10**6), st.floats(0.2, 3.0),
       st.sampled_from(["fixed", "lemma", "alg1", "safe"]))
def test_synchronous_properties(n: int, seed: int, gamma: float, policy: str) -> None:
    batch = [random_scenario(n, seed=seed + m, schedule="sync", policy=policy, steps=80,
                             gamma=gamma) for m in range(4)]
    for t in simulate_batch(batch):
        assert np.all(np.hypot(t.controls[..., 0], t.controls[..., 1]) <= gamma * (1 + TOL))
        assert_inside_previous_hull(t)
        spread = t.spread()
        assert np.all(np.diff(spread) <= TOL * (1.0 + spread[:-1]))
        if policy != "fixed":
            assert lost_edges(t) == []


def test_hull_check_detects_an_escape() -> None:
    t = simulate_batch([random_scenario(5, seed=3, schedule="sync", steps=5)])[0]
    positions = t.positions.copy()
    positions[3, 0] += 10.0
    with pytest.raises(AssertionError):
        assert_inside_previous_hull(replace(t, positions=positions))
