"""compare_traces: what counts as agreement to 1e-9."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rangeswarm.engine.sim import simulate
from rangeswarm.runs.compare import compare_traces
from rangeswarm.spec.scenario import PAPER

BASE = simulate(replace(PAPER, steps=30))


def test_identical_traces_agree() -> None:
    assert compare_traces(BASE, BASE) == []


def test_small_float_noise_within_tolerance_agrees() -> None:
    noisy = replace(BASE, positions=BASE.positions + 5e-10)
    assert compare_traces(BASE, noisy) == []
    assert compare_traces(BASE, noisy, atol=1e-12) != []


def test_difference_is_named_with_first_index() -> None:
    positions = BASE.positions.copy()
    positions[7, 2, 1] += 1e-6
    (line,) = compare_traces(BASE, replace(BASE, positions=positions))
    assert line.startswith("positions: 1 of")
    assert "(7, 2, 1)" in line


def test_nan_only_matches_nan_and_bools_must_be_equal() -> None:
    ranges = BASE.ranges.copy()
    ranges[3, 0] = np.nan
    delivered = BASE.delivered.copy()
    delivered[4, 0, 1] = ~delivered[4, 0, 1]
    diffs = compare_traces(BASE, replace(BASE, ranges=ranges, delivered=delivered))
    assert [d.split(":")[0] for d in diffs] == ["ranges", "delivered"]


def test_shape_mismatch_is_reported() -> None:
    (line,) = compare_traces(BASE, replace(BASE, controls=BASE.controls[:-1]))
    assert line.startswith("controls: shape")
