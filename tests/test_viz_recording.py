"""Recordings read back with rerun.chunk equal the trace; review equals summary.json."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rerun.chunk import RrdReader
from viz_support import assert_same_trace, intermittent_scenario, paper_run

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import Trace, save_run
from rangeswarm.spec.scenario import Scenario
from rangeswarm.spec.scenario import load as load_scenario
from rangeswarm.viz.commands import record_trace
from rangeswarm.viz.options import viz_args
from rangeswarm.viz.recorder import blueprint
from rangeswarm.viz.review import RecordingError, read_recording, review_summary


def record_options(**kw: object) -> argparse.Namespace:
    return argparse.Namespace(**({"record": None, "no_record": False, "live": False,
                                  "viewer": None} | kw))


def entity_rows(rrd: Path, entity: str, component: str) -> list[tuple[int, list[object]]]:
    """(step, value) of every logged row of ``component`` of ``entity``, in step order."""
    out: list[tuple[int, list[object]]] = []
    for chunk in RrdReader(rrd).stream().collect().stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        for k, value in zip(batch.column("step").to_pylist(),
                            batch.column(component).to_pylist(), strict=True):
            if value is not None:
                out.append((k, value))
    return sorted(out, key=lambda row: row[0])


def truncate(trace: Trace, steps: int) -> Trace:
    """The first ``steps`` steps of a trace: what a run cut short leaves."""
    return replace(trace, **{name: getattr(trace, name)[: steps + (name == "positions")]
                             for name in trace.arrays()})


@pytest.mark.parametrize("kind", ["paper", "intermittent"])
def test_every_step_recorded_with_its_positions_and_ranges(tmp_path: Path, kind: str) -> None:
    if kind == "paper":
        trace = paper_run(tmp_path, steps=150)
    else:
        trace = simulate(intermittent_scenario())
        save_run(trace, tmp_path)
        assert np.isnan(trace.ranges).any()  # silent agents are in the test
    rrd = record_trace(trace, "t1", record_options(), tmp_path)
    assert rrd == tmp_path / "session.rrd"
    # exact float64 copies
    got = read_recording(rrd)
    assert got.beyond_gap == ()
    assert_same_trace(got.trace, trace)
    # what the viewer draws: one batched Points2D per step, disks of the transmitted ranges
    points = dict(entity_rows(rrd, "/world/agents", "Points2D:positions"))
    assert sorted(points) == list(range(trace.steps + 1))
    for k, value in points.items():
        np.testing.assert_allclose(np.array(value), trace.positions[k], rtol=1e-6, atol=1e-6)
    disks = dict(entity_rows(rrd, "/world/ranges", "Ellipses2D:half_sizes"))
    assert set(range(trace.steps)) <= set(disks)
    for k in range(trace.steps):
        want = trace.ranges[k][trace.sent[k]]
        half = np.array(disks[k], dtype=np.float64).reshape(-1, 2)
        np.testing.assert_allclose(half[:, 0], want, rtol=1e-6)
        np.testing.assert_allclose(half[:, 1], want, rtol=1e-6)
    links = dict(entity_rows(rrd, "/world/links", "Arrows2D:vectors"))
    assert all(len(links[k]) == trace.delivered[k].sum() for k in range(trace.steps))


def test_review_equals_summary_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["simulate", "paper", "--out", str(run), "--quiet"]) == 0
    assert (run / "session.rrd").is_file()
    capsys.readouterr()
    assert main(["review", str(run), "--json"]) == 0
    reviewed = json.loads(capsys.readouterr().out)
    written = json.loads((run / "summary.json").read_text())
    assert reviewed == written  # the recording agrees with every key the arrays determine
    assert reviewed["consensus_step"] is not None and reviewed["lost_edges"] == 0
    alone = tmp_path / "alone.rrd"  # a recording without its run directory
    alone.write_bytes((run / "session.rrd").read_bytes())
    assert main(["review", str(alone), "--json"]) == 0
    computed = json.loads(capsys.readouterr().out)
    # how and when it ran is not in the arrays
    assert set(written) - set(computed) == {"engine", "provenance"}
    assert computed == {k: written[k] for k in computed}
    assert main(["review", str(run / "session.rrd")]) == 0
    text = capsys.readouterr().out
    assert "energy per agent" in text and "consensus       at step" in text


def test_partial_run_reviews_and_equals_its_summary(tmp_path: Path) -> None:
    full = paper_run(tmp_path / "full")
    part = truncate(full, 37)
    save_run(part, tmp_path / "part")
    record_trace(part, "part", record_options(), tmp_path / "part")
    summary = review_summary(tmp_path / "part")
    written = json.loads((tmp_path / "part" / "summary.json").read_text())
    assert summary == {k: written[k] for k in summary}
    assert summary["steps"] == 37 and summary["planned_steps"] == 400


def test_simulate_record_options(tmp_path: Path) -> None:
    assert main(["simulate", "paper", "--out", str(tmp_path / "a"), "--quiet",
                 "--no-record"]) == 0
    assert not (tmp_path / "a" / "session.rrd").exists()
    chosen = tmp_path / "elsewhere" / "x.rrd"
    record = ["simulate", "paper", "--out", str(tmp_path / "b"), "--quiet", "--record",
              str(chosen)]
    assert main(record) == 2  # its directory is not created: a typo is not made real
    assert not (tmp_path / "elsewhere").exists() and not (tmp_path / "b").exists()
    chosen.parent.mkdir()
    assert main(record) == 0
    assert read_recording(chosen).trace.steps == 400
    assert [p.name for p in chosen.parent.iterdir()] == ["x.rrd"]  # no temporary file left
    inside = ["simulate", "paper", "--out", str(tmp_path / "c"), "--quiet", "--record",
              str(tmp_path / "c" / "run.rrd")]
    assert main(inside) == 0  # in the run directory that the command makes


def test_viz_args_follow_the_options(tmp_path: Path) -> None:
    assert viz_args(record_options(), tmp_path) == ["--record", str(tmp_path / "session.rrd")]
    assert viz_args(record_options(no_record=True, live=True, viewer="rerun+http://x/proxy"),
                    tmp_path) == ["--live", "--viewer", "rerun+http://x/proxy"]
    assert viz_args(record_options(record="f.rrd"), tmp_path) == ["--record", "f.rrd"]


def test_unreadable_recording_is_a_clear_error(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(RecordingError):
        read_recording(bad)
    assert main(["review", str(bad)]) == 2
    assert "not a readable .rrd" in capsys.readouterr().err


def test_lost_edges_are_warned_and_marked(tmp_path: Path) -> None:
    from rangeswarm.study.generate import random_scenario

    scenario = random_scenario(agents=6, seed=4, schedule="sync", policy="fixed", steps=60)
    trace = simulate(scenario)
    assert trace.lost.sum() == 2  # the fixed baseline loses edges in this team
    rrd = record_trace(trace, "lost", record_options(), tmp_path)
    assert rrd is not None
    events = [(k, str(text)) for k, texts in entity_rows(rrd, "/events", "TextLog:text")
              for text in texts]
    levels = [lv for _, lvs in entity_rows(rrd, "/events", "TextLog:level") for lv in lvs]
    warned = [(k, text) for k, text in events if "edge" in text and "lost" in text]
    assert len(warned) == levels.count("WARN") == trace.lost.sum()
    want_steps = np.repeat(np.arange(trace.steps), trace.lost.sum(axis=1))
    assert [k for k, _ in warned] == want_steps.tolist()
    marks = entity_rows(rrd, "/world/lost", "LineStrips2D:strips")
    assert sum(len(v) for _, v in marks) == trace.lost.sum()


def test_lost_edges_are_marked_at_their_steps_with_and_without_dropped_deliveries(
        tmp_path: Path) -> None:
    """The recorder finds a lost edge from the deliveries where the loss fault dropped
    none, and from the positions where it did: both give the trace's lost edges, step by
    step, in a team that loses some at steps of each kind (and has a crash)."""
    from rangeswarm.spec.scenario import Crash, Faults
    from rangeswarm.study.generate import random_scenario

    scenario = replace(random_scenario(agents=6, seed=1, schedule="random:1-3",
                                       policy="lemma", steps=80),
                       faults=Faults(loss=0.3, crashes=(Crash(agent=2, step=10, restart=20),)))
    trace = simulate(scenario)
    per_step = trace.lost.sum(axis=1)
    with_drops = trace.dropped.sum(axis=1) > 0
    assert per_step[with_drops].sum() > 0 and per_step[~with_drops].sum() > 0
    rrd = record_trace(trace, "lossy", record_options(), tmp_path)
    assert rrd is not None
    warned = [k for k, texts in entity_rows(rrd, "/events", "TextLog:text") for text in texts
              if "edge" in str(text) and "lost" in str(text)]
    assert warned == np.repeat(np.arange(trace.steps), per_step).tolist()


def test_a_file_cut_mid_frame_is_read_up_to_its_last_whole_frame(tmp_path: Path) -> None:
    trace = simulate(replace(load_scenario("paper"), steps=300))
    options = record_options(record=str(tmp_path / "whole.rrd"))
    whole = record_trace(trace, "cut", options, tmp_path)
    assert whole is not None
    data = whole.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.8)])  # a writer killed mid-frame
    got = read_recording(cut)
    assert got.salvaged is not None and got.salvaged < len(data)
    assert got.trace.steps >= 256  # the first batch of steps was written whole
    assert_same_trace(got.trace, trace, got.trace.steps)


def test_review_of_a_lossy_run_counts_its_dropped_deliveries(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    from rangeswarm.spec.scenario import Faults, to_toml

    lossy = replace(load_scenario("paper"), steps=120, faults=Faults(loss=0.3))
    (tmp_path / "lossy.toml").write_text(to_toml(lossy))
    run = tmp_path / "run"
    assert main(["simulate", str(tmp_path / "lossy.toml"), "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["review", str(run), "--json"]) == 0
    reviewed = json.loads(capsys.readouterr().out)
    written = json.loads((run / "summary.json").read_text())
    assert reviewed["dropped_deliveries"] == written["dropped_deliveries"] > 0
    assert reviewed == {k: written[k] for k in reviewed}
    assert_same_trace(read_recording(run).trace, simulate(lossy))


def test_step_records_carry_dropped_deliveries_on_the_wire() -> None:
    from rangeswarm.wire.telemetry import StepRecord, records

    trace = simulate(replace(load_scenario("paper"), steps=3))
    record = next(records(trace))
    assert record.dropped is not None
    back = StepRecord.from_wire(record.to_wire())
    np.testing.assert_array_equal(back.dropped_or_zeros(), trace.dropped[0])
    older = replace(record, dropped=None)  # what an emulator without loss faults sends
    assert StepRecord.from_wire(older.to_wire()).dropped is None
    assert StepRecord.from_wire(older.to_wire()).dropped_or_zeros().tolist() == [0, 0, 0, 0]


def test_faults_are_events_of_the_recording(tmp_path: Path) -> None:
    """A crash, a restart and dropped deliveries each give a WARN line at their step, and
    the recording reads back ``up`` and ``dropped`` as the trace has them."""
    from rangeswarm.spec.scenario import Crash, Faults

    scenario = replace(load_scenario("paper"), steps=40,
                       faults=Faults(loss=0.2, crashes=(Crash(agent=1, step=5, restart=12),)))
    trace = simulate(scenario)
    rrd = record_trace(trace, "faults", record_options(), tmp_path)
    assert rrd is not None
    events = [(k, str(text)) for k, texts in entity_rows(rrd, "/events", "TextLog:text")
              for text in texts]
    assert (5, "step 5: agent 2 down (scheduled crash)") in events
    assert (12, "step 12: agent 2 restarted, with no memory") in events
    drops = [(k, text) for k, text in events if "loss fault dropped" in text]
    want = [(int(k), int(i)) for k, i in zip(*np.nonzero(trace.dropped), strict=True)]
    assert len(drops) == len(want) > 0
    assert [k for k, _ in drops] == [k for k, _ in want]
    got = read_recording(rrd).trace
    np.testing.assert_array_equal(got.up, trace.up)
    np.testing.assert_array_equal(got.dropped, trace.dropped)
    assert not trace.up[5:12, 1].any() and trace.up[12:, 1].all()


def test_step_records_carry_up_on_the_wire() -> None:
    from rangeswarm.wire.telemetry import StepRecord, records

    record = next(records(simulate(replace(load_scenario("paper"), steps=2))))
    down = replace(record, up=np.array([True, False, True, True]))
    assert StepRecord.from_wire(down.to_wire()).up_or_ones().tolist() == [True, False, True,
                                                                          True]
    assert StepRecord.from_wire(replace(record, up=None).to_wire()).up is None


def test_review_warns_when_the_recording_and_summary_json_differ(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(["simulate", "paper", "--out", str(run), "--quiet"]) == 0
    written = json.loads((run / "summary.json").read_text())
    (run / "summary.json").write_text(json.dumps(written | {"lost_edges": 3}))
    capsys.readouterr()
    assert main(["review", str(run), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["lost_edges"] == 0 and "engine" not in json.loads(out)
    assert err.strip() == ("swarm: warning: the recording and its summary.json differ in "
                           "lost_edges; shown: what the recording holds")


def test_review_of_a_run_without_recording_names_no_unknown_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "bare"
    assert main(["simulate", "paper", "--out", str(run), "--quiet", "--no-record"]) == 0
    capsys.readouterr()
    assert main(["review", str(run)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == f"run directory {run}"  # a simulation has no run id: none is shown
    (run / "summary.json").write_text(json.dumps(
        json.loads((run / "summary.json").read_text()) | {"run": "paper-emu-1"}))
    assert main(["review", str(run)]) == 0  # an emulator run's id is in its summary.json
    assert capsys.readouterr().out.splitlines()[0] == f"run directory {run} (run paper-emu-1)"


def blueprint_views(scenario: Scenario) -> list[Any]:
    """Every view of the recording's blueprint (containers walked)."""
    found, todo = [], [blueprint(scenario).root_container]
    while todo:
        item = todo.pop()
        if hasattr(item, "origin"):
            found.append(item)
        else:
            todo.extend(item.contents)
    return found


def test_the_fixed_range_baseline_has_its_own_energy_view(tmp_path: Path) -> None:
    """The team keeping its initial ranges spends about 15 times the policy's energy in the
    paper's example: beside it in one plot the agents' lines would look flat at zero."""
    trace = paper_run(tmp_path, steps=150)
    rrd = record_trace(trace, "energy", record_options(), tmp_path)
    assert rrd is not None
    n, cumulative = trace.scenario.n, np.cumsum(trace.energy, axis=0)
    energy = dict(entity_rows(rrd, "/series/energy", "Scalars:scalars"))
    fixed = dict(entity_rows(rrd, "/series/fixed", "Scalars:scalars"))
    assert sorted(energy) == sorted(fixed) == list(range(trace.steps))
    for k in range(trace.steps):  # agents and team; team and the fixed-range team
        np.testing.assert_allclose(energy[k], [*cumulative[k], cumulative[k].sum()])
        np.testing.assert_allclose(fixed[k], [cumulative[k].sum(),
                                              trace.fixed_range_energy()[:k + 1].sum()])
    assert len(energy[0]) == n + 1 and max(energy[trace.steps - 1]) * 5 < fixed[
        trace.steps - 1][1]  # the baseline is what flattened the lines
    views = {(v.origin, v.name) for v in blueprint_views(trace.scenario)}
    assert ("series/fixed", "team energy against fixed initial ranges") in views
    assert ("series/energy", "cumulative energy") in views
