"""The real-time clock (channel.realtime, agents.realtime): consensus, latency, exits,
Ctrl-C; RtWorld and the rtwire messages without Zenoh."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import psutil
import pytest

from channel.realtime import check_drift, emulate_realtime, run_drift
from channel.rtworld import RtWorld
from rangeswarm.rtwire import (
    RtAck,
    RtMessage,
    RtReport,
    RtWireError,
    decode_incoming,
    decode_report,
)
from rangeswarm.scenario import Scenario, load, to_toml
from rangeswarm.tracefile import load_arrays


def paper(steps: int) -> Scenario:
    return dataclasses.replace(load("paper"), steps=steps)


def check_run(out: Path, steps: int) -> dict[str, Any]:
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "realtime" and summary["reason"] == "completed"
    assert summary["steps"] == steps
    assert summary["final_spread"] < 1e-3
    assert summary["agent_exit_codes"] == [0, 0, 0, 0]  # every agent left by itself
    for name in ("latency_ms", "transmission_latency_ms"):
        lat = summary[name]
        assert lat["count"] >= 4 * steps  # paper: everyone transmits every step
        assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]
    assert summary["stale_reports"] == 0 and summary["skipped_steps"] == 0
    data = load_arrays(out / "trace.npz")
    assert data["positions"].shape == (steps + 1, 4, 2)
    assert np.isfinite(data["positions"]).all()
    assert data["sent"].all() and data["delivered"].shape == (steps, 4, 4)
    assert np.isfinite(data["latency"][:steps]).all()
    assert (np.diff(data["send_time"], axis=0) > 0).all()  # own ticks in order
    # lost edges can happen without a barrier (stale acks); the count is the trace's
    assert summary["lost_edges"] == int(data["lost"].sum())
    return summary


@pytest.mark.integration
@pytest.mark.timeout(40)
def test_speed_1_short_run_reaches_consensus(tmp_path: Path) -> None:
    t = emulate_realtime(paper(60), tmp_path / "run", speed=1.0)
    summary = check_run(tmp_path / "run", 60)
    assert t.steps == 60
    assert 6.0 <= float(summary["elapsed_s"]) < 25.0  # 60 ticks of 0.1 s, wall clock


@pytest.mark.integration
@pytest.mark.timeout(40)
def test_speed_10_full_paper(tmp_path: Path) -> None:
    emulate_realtime(paper(400), tmp_path / "run", speed=10.0)
    summary = check_run(tmp_path / "run", 400)
    assert summary["drift"] == [0.0] * 4


@pytest.mark.integration
@pytest.mark.timeout(40)
def test_speed_10_full_paper_with_drift(tmp_path: Path) -> None:
    drifts = (0.0, 0.01, -0.01, 0.02)  # the scenario's agents[i].drift
    s = paper(400)
    s = dataclasses.replace(s, agents=tuple(dataclasses.replace(a, drift=d)
                                            for a, d in zip(s.agents, drifts, strict=True)))
    emulate_realtime(s, tmp_path / "run", speed=10.0)
    summary = check_run(tmp_path / "run", 400)
    assert summary["drift"] == [0.0, 0.01, -0.01, 0.02]
    data = load_arrays(tmp_path / "run" / "trace.npz")
    ticks = data["send_time"][-1]  # own step K of each agent, s after the epoch
    # agent 3's clock runs 2 % slow: its last tick is about 0.08 s after agent 0's
    assert ticks[3] - ticks[0] > 0.04 and ticks[2] < ticks[0]


@pytest.mark.integration
@pytest.mark.timeout(40)
def test_ctrl_c_stops_everything_within_2s(tmp_path: Path) -> None:
    scenario = tmp_path / "paper.toml"
    scenario.write_text(to_toml(load("paper")))  # 400 steps at speed 1: 40 s
    out = tmp_path / "run"
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", str(scenario),
                             "--clock", "realtime", "--out", str(out), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    logs = out / "logs"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and len(list(logs.glob("*.log"))) < 4:
        time.sleep(0.1)
    time.sleep(3.0)  # ticking by now
    agents = [p for p in psutil.process_iter(["cmdline"])
              if str(out / "scenario.toml") in (p.info["cmdline"] or [])]
    assert len(agents) == 4
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=5)
    stopped = time.monotonic() - t
    assert proc.returncode == 128 + signal.SIGINT and stopped < 2.0, (stopped, err)
    assert not [p for p in agents if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "interrupted" and 0 < summary["steps"] < 400


def test_world_delivers_against_latest_positions() -> None:
    s = load("paper")  # r = (2,2), (1.4,3.2), (3.7,5.2), (4.5,4.3)
    w = RtWorld(s)
    out = w.on_report(RtReport(0, 0, 1.0, np.array([2.0, 2.0]), None, 3.5, 1), 1.002, 0.0)
    receivers = [o.to for o in out if isinstance(o.message, RtMessage)]
    ack = [o.message for o in out if isinstance(o.message, RtAck)]
    d = np.hypot(np.array([1.4, 3.7, 4.5]) - 2.0, np.array([3.2, 5.2, 4.3]) - 2.0)
    assert receivers == [j for j, dj in zip([1, 2, 3], d, strict=True) if dj <= 3.5]
    assert len(ack) == 1 and ack[0].receivers.tolist() == receivers
    assert w.energy[0, 0] == 3.5 ** 2 and abs(w.latency[0, 0] - 0.002) < 1e-9
    # agent 1 reports a position far away: agent 0's next transmission no longer reaches
    # it, which is a lost edge, judged on the latest position
    w.on_report(RtReport(1, 0, 1.0, np.array([9.0, 9.0])), 1.0, 0.0)
    out = w.on_report(RtReport(0, 1, 1.1, np.array([2.0, 2.0]), None, 3.5, 2), 1.1, 0.0)
    assert 1 not in [o.to for o in out if isinstance(o.message, RtMessage)]
    assert w.lost[1, 0] == 1
    assert w.on_report(RtReport(0, 1, 1.2, np.array([2.0, 2.0])), 1.2, 0.0) == []
    assert w.ignored == 1  # a duplicate own step


def test_wire_rejects_malformed() -> None:
    good = RtReport(1, 3, 5.0, np.array([1.0, 2.0]), np.array([0.1, 0.2]), 2.0, 4)
    back = decode_report(good.to_wire(), 4, 10)
    assert back.agent == 1 and back.range == 2.0 and back.control is not None
    bad = [{"kind": "rt-report", "i": 7, "k": 3, "t": 1.0, "r": [0, 0]},
           {"kind": "rt-report", "i": 1, "k": 3, "t": 1.0, "r": [0, float("nan")]},
           {"kind": "rt-report", "i": 1, "k": 3, "t": 1.0, "r": [0, 0], "d": -1.0},
           {"kind": "rt-ack", "k": 1, "to": [2, 1], "dist": [1.0, 1.0]}]
    for m in bad[:3]:
        with pytest.raises(RtWireError):
            decode_report(msgpack.packb(m), 4, 10)
    with pytest.raises(RtWireError):
        decode_incoming(msgpack.packb(bad[3]), 4, 10)
    with pytest.raises(RtWireError):
        decode_incoming(b"\xc1garbage", 4, 10)


def test_drift_validation() -> None:
    assert check_drift(None, 3) == [0.0] * 3 and check_drift([0.1], 2) == [0.1, 0.1]
    s = load("paper")
    s = dataclasses.replace(s, agents=(dataclasses.replace(s.agents[0], drift=0.2),
                                       *s.agents[1:]))
    assert run_drift(s, None) == [0.2, 0.0, 0.0, 0.0]  # the scenario's
    assert run_drift(s, [0.1]) == [0.1] * 4  # --drift overrides it
    for bad in ([0.5], [0.1, 0.2]):
        with pytest.raises(ValueError):
            check_drift(bad, 3)
