"""Numerical lost edges (beyond the range by at most the tolerance) apart from real ones, in
the trace's summary, trials.csv, the table, review and the live view; and the bootstrap
intervals of the horizon-free metrics."""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.model.laws import pairwise_distances
from rangeswarm.model.numerical import is_numerical
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Faults, load
from rangeswarm.study.audit import lost_edges
from rangeswarm.study.bootstrap import median_interval
from rangeswarm.study.stress import StressConfig, policy_summary, run_stress, trial_scenarios

# alg1 on these trials (N = 8, random:1-5, seed 1): trial 3 loses one edge 7e-11 beyond the
# range after consensus, trial 14 one real edge (4e-3) and two numerical ones, trial 42 one
# real edge (7e-4)
LOSSY = StressConfig(8, 43, "random:1-5", ("alg1",), 300, 1)


def lossy_traces() -> list[Trace]:
    scenarios = trial_scenarios(LOSSY)
    return simulate_batch([scenarios[t] for t in (3, 14, 42)])


def brute_numerical(trace: Trace) -> int:
    """Each lost edge of audit.lost_edges classified from the full distance table."""
    count = 0
    for e in lost_edges(trace):
        d = pairwise_distances(trace.positions[e.step])[e.sender, e.receiver]
        r = trace.ranges[e.step, e.sender]
        count += bool(trace.up[e.step, e.receiver] and r < d <= r + trace.scenario.tolerance)
    return count


def test_numerical_losses_are_counted_apart_in_the_summary() -> None:
    got = [(t.summary()["lost_edges"], t.summary()["numerical_lost_edges"])
           for t in lossy_traces()]
    assert got == [(1, 1), (3, 2), (1, 0)]
    for trace in lossy_traces():
        assert trace.summary()["numerical_lost_edges"] == brute_numerical(trace)
        assert (trace.numerical_lost() <= trace.lost).all()  # a part of lost, not instead


def test_a_crashed_receiver_is_a_real_loss() -> None:
    from rangeswarm.spec.scenario import Crash

    paper = replace(load("paper"), steps=30,
                    faults=Faults(crashes=(Crash(agent=1, step=5, restart=None),)))
    trace = simulate(paper)
    assert trace.summary()["lost_edges"] > 0  # its neighbours lose it, though it is in range
    assert trace.summary()["numerical_lost_edges"] == brute_numerical(trace) == 0


@given(st.floats(0.0, 10.0), st.floats(0.0, 10.0), st.booleans(), st.floats(1e-12, 1e-3))
def test_the_rule_is_beyond_the_range_by_at_most_the_tolerance(d: float, r: float, up: bool,
                                                               tol: float) -> None:
    assert bool(is_numerical(np.array(d), r, np.array(up), tol)) == (up and r < d <= r + tol)


def test_trials_csv_table_and_summary_count_them(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    assert main(["stress", "--agents", "8", "--trials", "15", "--steps", "300", "--seed", "1",
                 "--policies", "alg1", "--quiet", "--out", str(out)]) == 0
    table = capsys.readouterr().out.splitlines()
    with (out / "trials.csv").open() as f:  # after the provenance line
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert [(r["lost_edges"], r["numerical_lost_edges"]) for r in rows if r["trial"] in
            ("3", "14")] == [("1", "1"), ("3", "2")]
    with (out / "summary.csv").open() as f:
        summary = next(csv.DictReader(line for line in f if not line.startswith("#")))
    lost = sum(int(r["lost_edges"]) for r in rows)
    numerical = sum(int(r["numerical_lost_edges"]) for r in rows)
    assert 0 < numerical < lost and summary["numerical_lost_edges"] == str(numerical)
    real = sum(int(r["lost_edges"]) > int(r["numerical_lost_edges"]) for r in rows)
    assert summary["trials_with_real_lost_edge"] == str(real) != summary["trials_with_lost_edge"]
    head = table[1].split()
    cells = table[2].split()
    assert cells[head.index("lost")] == str(lost) and cells[head.index("num")] == str(numerical)
    header = (out / "reproducers" / "stress-s1-t3-alg1.toml").read_text().splitlines()[0]
    assert "1 edge(s) in this scenario (1 numerical" in header


def test_review_says_how_many_are_numerical(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    trace = lossy_traces()[1]
    (tmp_path / "t.toml").write_text(__import__("rangeswarm").to_toml(trace.scenario))
    run = tmp_path / "run"
    assert main(["simulate", str(tmp_path / "t.toml"), "--out", str(run), "--quiet"]) == 0
    assert json.loads((run / "summary.json").read_text())["numerical_lost_edges"] == 2
    capsys.readouterr()
    assert main(["review", str(run)]) == 0
    out, err = capsys.readouterr()
    assert "lost edges      3 (2 numerical: beyond the range by at most the tolerance 1e-06)" \
        in out
    assert not err  # the recording and summary.json agree


def test_review_of_a_summary_from_before_the_count_warns_of_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["simulate", "paper", "--out", str(run), "--quiet"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    del summary["numerical_lost_edges"]  # what an older version wrote
    (run / "summary.json").write_text(json.dumps(summary))
    capsys.readouterr()
    assert main(["review", str(run)]) == 0
    assert "differ" not in capsys.readouterr().err


def record(trace: Trace, tmp_path: Path) -> list[tuple[int, str]]:
    from test_viz_recording import entity_rows

    from rangeswarm.viz.commands import record_trace

    options = argparse.Namespace(record=None, no_record=False, live=False, viewer=None)
    rrd = record_trace(trace, "n", options, tmp_path)
    assert rrd is not None
    return [(k, str(text)) for k, texts in entity_rows(rrd, "/events", "TextLog:text")
            for text in texts if "edge" in str(text)]


def test_the_live_view_tells_numerical_losses_apart(tmp_path: Path) -> None:
    trace = lossy_traces()[1]
    events = record(trace, tmp_path)
    assert len(events) == trace.lost.sum() == 3
    numerical = [text for _, text in events if "numerical" in text]
    assert len(numerical) == 2 and all("<= tolerance 1e-06" in t for t in numerical)
    assert [k for k, _ in events] == np.repeat(np.arange(trace.steps),
                                               trace.lost.sum(axis=1)).tolist()


def test_the_live_view_counts_the_traces_lost_edges_not_dropped_deliveries(
        tmp_path: Path) -> None:
    """A delivery dropped by the loss fault is not a lost edge (docs/semantics.md §4); the
    recorder used to mark every dropped delivery of a previous receiver as one."""
    trace = simulate(replace(load("paper"), steps=80, faults=Faults(loss=0.3)))
    assert trace.dropped.sum() > 0
    events = record(trace, tmp_path)
    assert len(events) == trace.lost.sum()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.none(), st.floats(0.0, 1e6)), min_size=1, max_size=40),
       st.integers(0, 2**32))
def test_bootstrap_intervals_are_reproducible_and_hold_the_median(
        values: list[float | None], seed: int) -> None:
    med, low, high = median_interval(values, seed, resamples=300)
    assert (med, low, high) == median_interval(values, seed, resamples=300)
    inf = float("inf")
    as_num = [inf if v is None else v for v in (med, low, high)]
    assert as_num[1] <= as_num[0] <= as_num[2]
    observed = sorted(inf if v is None else v for v in values)
    assert observed[0] <= as_num[1] and as_num[2] <= observed[-1]
    assert (med is None) == (float(np.median(observed)) == inf)


def test_summary_intervals_come_from_the_root_seed() -> None:
    cfg = StressConfig(5, 12, "random:1-5", ("lemma", "safe"), 200, 4)
    a, b = run_stress(cfg), run_stress(cfg)
    for policy in cfg.policies:
        sa = policy_summary(a, policy)
        assert sa == policy_summary(b, policy)
        times = [t.consensus_time for t in a.rows(policy)]
        assert (sa["consensus_time_median"], sa["consensus_time_lo"],
                sa["consensus_time_hi"]) == median_interval(times, cfg.seed)
        assert sa["consensus_time_lo"] <= sa["consensus_time_median"] <= \
            sa["consensus_time_hi"]
        for t in a.rows(policy):
            assert t.consensus_time == t.consensus_step * (0.5 / 5)
            trace = simulate(a.scenario(t.trial).with_policy(policy))
            assert t.consensus_energy == pytest.approx(trace.energy[:t.consensus_step].sum())
    other = run_stress(replace(cfg, policies=("safe", "lemma")))  # order does not matter
    assert policy_summary(other, "safe") == policy_summary(a, "safe")
