"""Transmission instants in recordings (rangeswarm.viz.instants): a self-triggered team's
markers, running counts and sender rings equal the trace's ``sent`` exactly, read back;
the readback check names a recording whose instants disagree."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_viz_recording import blueprint_views, entity_rows, record_options

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import load, to_toml
from rangeswarm.study.generate import random_scenario
from rangeswarm.viz import instants
from rangeswarm.viz.commands import record_trace
from rangeswarm.viz.readback import read_back
from rangeswarm.viz.recorder import Recorder
from rangeswarm.viz.review import read_recording
from rangeswarm.viz.sinks import open_sinks
from rangeswarm.wire.telemetry import EndRecord, records


def check_instants(rrd: Path, trace: Trace) -> None:
    """Every step's markers, counts and rings in ``rrd`` are exactly those of ``trace``."""
    sent, K = trace.sent, trace.steps
    markers = dict(entity_rows(rrd, f"/{instants.INSTANTS}", instants.SCALARS))
    counts = dict(entity_rows(rrd, f"/{instants.COUNTS}", instants.SCALARS))
    assert sorted(markers) == sorted(counts) == list(range(K))
    got = np.array([markers[k] for k in range(K)], dtype=np.float64)
    np.testing.assert_array_equal(np.isfinite(got), sent)  # a marker iff it transmits
    np.testing.assert_array_equal(got[sent], np.nonzero(sent)[1] + 1.0)  # on its row
    np.testing.assert_array_equal([counts[k] for k in range(K)], np.cumsum(sent, axis=0))
    rings = dict(entity_rows(rrd, f"/{instants.SENDERS}", "Ellipses2D:centers"))
    assert sorted(rings) == list(range(K + 1)) and rings[K] == []  # nobody sends at K
    for k in range(K):
        np.testing.assert_allclose(np.array(rings[k], dtype=np.float64).reshape(-1, 2),
                                   trace.positions[k][sent[k]], rtol=1e-6, atol=1e-6)


def test_a_self_triggered_teams_instants_are_recorded_exactly(tmp_path: Path) -> None:
    team = replace(random_scenario(6, seed=2, policy="safe", steps=120), name="st6")
    (tmp_path / "st6.toml").write_text(to_toml(team))
    run = tmp_path / "run"
    assert main(["simulate", str(tmp_path / "st6.toml"), "--send", "selftriggered",
                 "--out", str(run), "--quiet"]) == 0
    trace = read_recording(run).trace
    assert trace.scenario.send_policy == "selftriggered"
    assert 0 < trace.sent.sum() < trace.sent.size  # silent steps are in the test
    np.testing.assert_array_equal(trace.sent, simulate(trace.scenario).sent)
    check_instants(run / "session.rrd", trace)
    assert read_back(run / "session.rrd", trace) == (trace.steps, None)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["transmissions_per_agent"] == trace.sent.sum(axis=0).tolist()


def test_readback_names_instants_that_disagree_with_the_trace(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    trace = simulate(replace(load("paper"), steps=60, send_policy="selftriggered",
                             policy="safe"))
    assert not trace.sent.all()

    def recorded(name: str) -> Path:
        rrd = tmp_path / f"{name}.rrd"
        with open_sinks(name, rrd) as sinks:
            recorder = Recorder(sinks.stream, trace.scenario, name)
            if name == "zero-based":  # markers one row off: what the check must catch
                recorder.instants.rows = recorder.instants.rows - 1.0
            for r in records(trace):
                recorder.log(r)
            recorder.finish(EndRecord(trace.steps, "completed"))
        return rrd

    good = read_recording(recorded("good"))
    assert good.instants is not None
    assert instants.disagreement(good.instants, trace.sent, trace.steps) is None
    assert read_back(recorded("zero-based"), trace) == (
        0, "agreement with the run's trace (transmission instants differ)")
    ks, rows = good.instants.counts
    wrong = instants.Logged(good.instants.instants, (ks, rows + (ks == 7)[:, None]))
    assert instants.disagreement(wrong, trace.sent, trace.steps) == "transmission counts"
    cut = instants.Logged(*((k[k < 30], v[k < 30]) for k, v in (good.instants.instants,
                                                              good.instants.counts)))
    assert instants.disagreement(cut, trace.sent, trace.steps) is None  # what it holds
    # a recording made before the instants were recorded reads back as before
    monkeypatch.setattr(instants.Instants, "send", lambda *a: None)
    older = recorded("older")
    assert read_recording(older).instants is None
    assert read_back(older, trace) == (trace.steps, None)


def test_the_instants_have_their_views() -> None:
    views = {v.origin: v.name for v in blueprint_views(load("paper"))}
    assert views[instants.INSTANTS] == "transmission instants, last 100 steps (row = agent)"
    assert views[instants.COUNTS] == "transmissions per agent (running count)"


def test_simulate_records_the_instants_of_a_scheduled_team(tmp_path: Path) -> None:
    """Without a send policy the agents' own tables decide: the same entities."""
    trace = simulate(random_scenario(5, seed=3, schedule="random:1-4", steps=50))
    rrd = record_trace(trace, "sched", record_options(), tmp_path)
    assert rrd is not None
    check_instants(rrd, trace)


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batch=st.integers(1, 40), steps=st.integers(1, 45))
def test_the_counts_carry_over_from_batch_to_batch(tmp_path: Path, batch: int,
                                                  steps: int) -> None:
    """Whatever the batches the steps are sent in (live: every 0.2 s), the markers and
    running counts read back are those of the whole trace."""
    trace = simulate(random_scenario(4, seed=5, schedule="random:1-5", steps=steps))
    rrd = tmp_path / f"b{batch}-{steps}.rrd"
    with open_sinks("batches", rrd) as sinks:
        recorder = Recorder(sinks.stream, trace.scenario, "batches", batch=batch)
        for r in records(trace):
            recorder.log(r)
        recorder.finish(EndRecord(trace.steps, "completed"))
    got = read_recording(rrd).instants
    assert got is not None and len(instants.prefix(got.counts)) == trace.steps
    assert instants.disagreement(got, trace.sent, trace.steps) is None


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_the_lockstep_emulators_recording_has_the_instants(tmp_path: Path) -> None:
    """The viz process recording a self-triggered team on the lockstep clock: its instants
    are the trace's, which is the simulator's."""
    from rangeswarm.channel.emulator import emulate

    s = replace(load("paper"), steps=60, policy="safe", send_policy="selftriggered")
    out = tmp_path / "run"
    trace = emulate(s, out, observer=["--record", str(out / "session.rrd")])
    np.testing.assert_array_equal(trace.sent, simulate(s).sent)
    assert not trace.sent.all()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == {"complete": True, "recorder_exit": 0,
                                    "recorded_steps": 60}
    check_instants(out / "session.rrd", trace)
