"""Real-time runs (real processes, loopback) under the model of docs/policies.md, section 8:
the channel's accounting in summary.json. Only what holds whatever the machine's load is
asserted: every lost edge is classified, none of safe_rt's as a law loss, and a run whose
assumptions held lost nothing."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from machine import skip_unless_representative

from rangeswarm.channel.emulator import emulate
from rangeswarm.spec.scenario import Faults, Realtime, Scenario, load, to_toml


def run(s: Scenario, out: Path, speed: float) -> dict[str, Any]:
    trace = emulate(s, out, clock="realtime", speed=speed)
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    model = summary["realtime_model"]
    assert summary["reason"] == "completed"
    assert sum(model["lost_edges"].values()) == int(trace.lost.sum()) == summary["lost_edges"]
    assert model["lost_without_violation"] == 0
    return model


def test_delivery_latency_inside_the_bound_loses_nothing(tmp_path: Path) -> None:
    """safe_rt, held deliveries and acks (0.2 T to 0.8 T: many acks miss the half period,
    the missing-ack rule plans), a generous bound L = 3 T (30 ms at speed 10): no law loss;
    if the machine kept every report within L, no loss at all."""
    s = dataclasses.replace(load("paper"), steps=80, policy="safe_rt",
                            faults=Faults(latency=0.02, jitter=0.06),
                            realtime=Realtime(0.3))
    model = run(s, tmp_path / "run", 10.0)
    assert model["latency_bound_ms"] == 30.0
    assert model["lost_edges"]["law"] == 0, model["lost"]
    if model["assumptions_held"]:
        assert model["lost_edges"] == {"fault": 0, "assumption": 0, "law": 0}


def test_latency_beyond_the_bound_is_counted(tmp_path: Path) -> None:
    """L = 1e-4 T (10 us at speed 10): every report is later than that, so every one is a
    counted violation, and whatever safe_rt lost is explained by them."""
    s = dataclasses.replace(load("paper"), steps=60, policy="safe_rt",
                            realtime=Realtime(1e-5))
    model = run(s, tmp_path / "run", 10.0)
    assert not model["assumptions_held"]
    assert model["violations"]["late_reports"] == 4 * 61  # every report of every agent
    assert model["lost_edges"]["law"] == 0, model["lost"]


def test_clocks_beyond_their_declared_drift_are_counted(tmp_path: Path) -> None:
    """Declared drift 0, real clocks 30 % slow and 30 % fast (--drift): the slow agent's own
    stamps fall behind by 0.3 periods per step, beyond L = T after step 4 whatever the load;
    the fast one reports before its declared due times. Losses, if any, are explained."""
    s = dataclasses.replace(load("paper"), steps=60, policy="safe_rt")
    trace = emulate(s, tmp_path / "run", clock="realtime", speed=10.0, drift=[0.3, -0.3, 0.0, 0.0])
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    model = summary["realtime_model"]
    assert model["declared_drift"] == [0.0] * 4
    assert model["violations"]["clock_behind"] >= 56  # own steps 4..60 of agent 0 at least
    assert sum(model["lost_edges"].values()) == int(trace.lost.sum())
    assert model["lost_edges"]["law"] == 0 and model["lost_without_violation"] == 0
    if not model["violations"]["early_reports"]:
        # the fast clock's lead (0.3 T per step) is smaller than a loaded machine's delays
        skip_unless_representative(summary)
    assert model["violations"]["early_reports"] > 0


def model_with(**violations: int) -> dict[str, Any]:
    kinds = ("late_reports", "clock_behind", "early_reports", "skipped_reports",
             "stale_reports")
    return {"violations": dict.fromkeys(kinds, 0) | violations}


def test_a_run_is_representative_unless_over_one_percent_broke_or_latency_swamps() -> None:
    from rangeswarm.engine.rtassume import representative

    assert representative(model_with(), 400, None) == (True, None)
    assert representative(model_with(late_reports=4), 400, None) == (True, None)  # 1 %
    ok, why = representative(model_with(late_reports=3, skipped_reports=2), 400, None)
    assert not ok and why is not None and "1.2% of the reports (5 of 400" in why
    assert "late 3, skipped 2" in why and "not the model" in why
    assert "--agents-per-process" not in why
    _, packed_why = representative(model_with(late_reports=5), 400, None, unpacked=True)
    assert packed_why is not None and "--agents-per-process" in packed_why
    assert representative(model_with(), 400, "latency p90 swamps") == (False,
                                                                      "latency p90 swamps")


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_an_overloaded_run_says_so_last_and_strict_exits_3(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """At speed 1000 (a 0.1 ms period, L = 0.1 ms) no machine keeps the reports in time:
    the run ends its output with one line saying so, summary.json says why, --strict exits
    3 so that a batch cannot take it in silently."""
    from rangeswarm.cli.main import main

    path = tmp_path / "short.toml"
    path.write_text(to_toml(dataclasses.replace(load("paper"), steps=60)))
    out = tmp_path / "run"
    code = main(["run", str(path), "--clock", "realtime", "--speed", "1000", "--no-record",
                 "--quiet", "--strict", "--out", str(out)])
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads((out / "summary.json").read_text())
    assert code == 3 and summary["representative"] is False
    assert lines[-1] == f"not representative: {summary['representative_reason']}"
    assert summary["reason"] == "completed"  # the run itself is whole, only not the model's
