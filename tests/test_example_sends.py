"""examples/sends.py: `selftriggered` with a least gap is a send policy like any other (its
gaps in range, `safe` lossless under it) and trades energy for consensus as docs/results.md
says."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_sendpolicies import send_rows

import rangeswarm as rs
from rangeswarm.model.sendpolicies import RowSend, SendInput, resolve
from rangeswarm.study.stress import TrialResult

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(autouse=True)
def examples_on_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(EXAMPLES))


@settings(max_examples=200, deadline=None)
@given(send_rows(), st.sampled_from(["sends:least_4", "sends:least_5"]))
def test_least_gap_is_selftriggered_floored(case: tuple[SendInput, list[RowSend]],
                                            name: str) -> None:
    x, _ = case
    spec = resolve(name)
    assert spec is not None
    least = int(name[-1])
    gaps = spec.gaps(x)  # the engines' checks: integers in [1, max_gap]
    plain = rs.SEND_POLICIES["selftriggered"].gaps(x)
    assert (gaps == np.maximum(plain, np.minimum(least, x.max_gap))).all()


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 7), seed=st.integers(0, 2**31), max_gap=st.integers(1, 12))
def test_safe_loses_no_edge_with_a_least_gap(n: int, seed: int, max_gap: int) -> None:
    s = rs.random_scenario(n, seed, "random:1-5", "safe", 80)
    trace = rs.simulate(replace(s, send_policy="sends:least_5", max_gap=max_gap))
    assert trace.lost.sum() == 0
    assert trace.sent.sum() > 0


def test_a_least_gap_buys_consensus_with_energy() -> None:
    study = rs.stress_trials(agents=8, trials=40, steps=300, seed=2, schedule="sync",
                             policies="safe",
                             param={"send": ["selftriggered", "sends:least_5"]})
    rows = {point.config.send: point.trials for point in study.points}
    plain, least = rows["selftriggered"], rows["sends:least_5"]
    assert len(plain) == len(least) == 40
    assert all(r.lost_edges == 0 for r in plain + least)

    def median(rows: list[TrialResult], key: str) -> float:
        return float(np.median([getattr(r, key) for r in rows]))

    assert median(least, "transmissions") < median(plain, "transmissions")
    assert median(least, "energy") > median(plain, "energy")
    steps = [[r.consensus_step for r in rs_ if r.consensus_step is not None]
             for rs_ in (plain, least)]
    assert len(steps[1]) >= len(steps[0])
    assert np.median(steps[1]) < np.median(steps[0])
