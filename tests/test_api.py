"""The public API at the package top, and the tidy tables of traces and stress results."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rangeswarm as rs
from rangeswarm.study.stress import TRIAL_COLUMNS

AGENT_COLUMNS = ["step", "time", "agent", "name", "x", "y", "ux", "uy", "sent", "range",
                 "energy", "reached", "heard", "lost", "dropped", "up"]
STEP_COLUMNS = ["step", "time", "spread", "transmissions", "deliveries", "energy",
                "cumulative_energy", "lost"]


def test_import_is_light() -> None:
    code = ("import sys, rangeswarm as rs; rs.simulate(rs.load('paper')); "
            "print(sorted(m for m in ('zenoh', 'rerun', 'asyncio', 'pandas', 'matplotlib',"
            " 'channel', 'viz') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_everything_exported_exists() -> None:
    assert all(hasattr(rs, name) for name in rs.__all__)
    assert rs.__version__ and rs.load("paper") is rs.PAPER


def test_build_and_simulate_a_scenario() -> None:
    s = rs.build([(0, 0), (1, 0), (1, 1)], 1.5, steps=50, T=0.1, name="tri",
                 send=rs.Every(2), seed=4)
    assert s.n == 3 and s.agents[2].range == 1.5 and s.agents[0].send == rs.Every(2)
    assert rs.parse(__import__("tomllib").loads(rs.to_toml(s))) == s
    trace = rs.simulate(s)
    assert trace.steps == 50 and trace.summary()["lost_edges"] == 0
    with pytest.raises(rs.ScenarioError, match=r"^ranges: expected 3"):
        rs.build([(0, 0), (1, 0), (1, 1)], [1.0, 2.0], steps=5, T=0.1)
    with pytest.raises(rs.ScenarioError, match=r"^T: the paper requires"):
        rs.build([(0, 0), (1, 0), (1, 1)], 1.5, steps=5, T=0.5)


def test_agent_table() -> None:
    trace = rs.simulate(dataclasses.replace(rs.PAPER, steps=60))
    df = trace.to_frame()
    assert list(df.columns) == AGENT_COLUMNS and len(df) == 60 * 4
    first = df[df.step == 0].sort_values("agent")
    np.testing.assert_array_equal(first[["x", "y"]].to_numpy(), rs.PAPER.positions())
    assert first.name.tolist() == ["1", "2", "3", "4"]
    assert df.energy.sum() == pytest.approx(trace.summary()["total_energy"], rel=1e-12)
    assert df.reached.sum() == df.heard.sum() == trace.delivered.sum()
    row = df[(df.step == 7) & (df.agent == 2)].iloc[0]
    assert row.reached == trace.delivered[7, 2].sum()
    assert row.heard == trace.delivered[7, :, 2].sum()
    assert row.time == pytest.approx(0.7) and row.range == trace.ranges[7, 2]
    assert row.ux == trace.controls[7, 2, 0]


def test_step_and_delivery_tables() -> None:
    trace = rs.simulate(dataclasses.replace(rs.PAPER, steps=40))
    steps = trace.steps_frame()
    assert list(steps.columns) == STEP_COLUMNS and len(steps) == 40
    assert steps.cumulative_energy.iloc[-1] == pytest.approx(trace.energy.sum())
    np.testing.assert_array_equal(steps.spread, trace.spread()[:40])
    links = trace.deliveries_frame()
    assert list(links.columns) == ["step", "sender", "receiver", "distance"]
    assert len(links) == trace.delivered.sum()
    assert trace.delivered[links.step, links.sender, links.receiver].all()
    assert (links.distance <= trace.ranges[links.step, links.sender]).all()


def test_stress_table_concatenates_runs() -> None:
    import pandas as pd

    a = rs.stress_trials(agents=4, trials=3, steps=30, policies=("fixed", "alg1"), seed=1)
    b = rs.stress_trials(agents=5, trials=2, steps=30, policies=("safe",), seed=2)
    df = pd.concat([a.to_frame(), b.to_frame()], ignore_index=True)
    assert len(df) == 3 * 2 + 2
    assert list(df.columns) == list(TRIAL_COLUMNS)  # exactly trials.csv
    assert list(df.columns[:6]) == ["point", "agents", "steps", "schedule", "seed", "trials"]
    assert {"lost_edges", "first_lost_step", "consensus_step"} <= set(df.columns)
    assert df.groupby("agents").size().to_dict() == {4: 6, 5: 2}
    assert df.seed.tolist() == [1] * 6 + [2] * 2
    first = a.trials[0]
    row = df.iloc[0]
    assert (row.trial, row.policy, row.trial_seed, row.energy) == \
        (first.trial, first.policy, first.seed, first.energy)


def test_missing_pandas_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    trace = rs.simulate(dataclasses.replace(rs.PAPER, steps=5))
    with pytest.raises(rs.MissingPandas, match=r"rangeswarm\[analysis\]"):
        trace.to_frame()


def test_emulate_rejects_an_unknown_clock(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="clock"):
        rs.emulate(rs.PAPER, tmp_path / "x", clock="wallclock")


@pytest.mark.parametrize("option", [{"speed": 2.0}, {"drift": [0.1]}])
def test_emulate_takes_speed_and_drift_only_under_the_realtime_clock(
        tmp_path: Path, option: dict[str, object]) -> None:
    """One entry for both clocks: the real-time options under lockstep are a clear
    ValueError before anything starts (no run directory); under realtime, a bad one too."""
    with pytest.raises(ValueError, match=r"only under the real-time clock"):
        rs.emulate(rs.PAPER, tmp_path / "x", **option)
    with pytest.raises(ValueError, match=r"speed: must be positive|drift: each value"):
        rs.emulate(rs.PAPER, tmp_path / "x", clock="realtime",
                   **{k: -1.0 if k == "speed" else [0.9] for k in option})
    assert not (tmp_path / "x").exists()


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_emulate_equals_simulate(tmp_path: Path) -> None:
    s = dataclasses.replace(rs.PAPER, steps=20, policy="lemma")
    emulated = rs.emulate(s, tmp_path / "emu")
    assert rs.compare_traces(emulated, rs.simulate(s)) == []
    assert rs.compare_traces(rs.load_run(tmp_path / "emu"), emulated, atol=0.0) == []


def test_save_and_load_take_strings(tmp_path: Path) -> None:
    trace = rs.simulate(dataclasses.replace(rs.PAPER, steps=10))
    out = trace.save(str(tmp_path / "run"))
    assert out == tmp_path / "run"
    assert rs.compare_traces(rs.load_run(str(out)), trace, atol=0.0) == []
