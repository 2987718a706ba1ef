"""The real-time clock (channel.realtime, agents.realtime): consensus, latency, exits,
Ctrl-C; RtWorld and the rtwire messages without Zenoh.

Under load a real-time run shows the machine's delays: these tests assert what holds at any
speed, and skip what timing decides (consensus within a tolerance) when the clock flags the
run as not representative (summary.json's latency_warning)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import psutil
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from machine import generous, skip_unless_representative, wait_for

from rangeswarm.channel.emulator import emulate
from rangeswarm.channel.realtime import check_drift, run_drift
from rangeswarm.engine.rtworld import RtWorld, latency_warning
from rangeswarm.engine.steplog import steps_on_disk
from rangeswarm.runs.tracefile import load_arrays
from rangeswarm.spec.scenario import Scenario, load, to_toml
from rangeswarm.wire.messages import KINDS, WireError
from rangeswarm.wire.realtime import (
    RtAck,
    RtMessage,
    RtReport,
    batch_wire,
    bundle_wire,
    decode_bundle,
    decode_end,
    decode_incoming,
    decode_incoming_all,
    decode_report,
    decode_start,
)


def paper(steps: int) -> Scenario:
    return dataclasses.replace(load("paper"), steps=steps)


def check_run(out: Path, steps: int, processes: int = 4) -> dict[str, Any]:
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "realtime" and summary["reason"] == "completed"
    assert summary["steps"] == steps
    assert summary["agent_exit_codes"] == [0] * processes  # every agent left by itself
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
    agents = load(str(out / "scenario.toml")).agents
    aligned, unpacked = not any(a.phase for a in agents), processes == len(agents) > 1
    assert summary["latency_warning"] == latency_warning(summary["latency_ms"],
                                                         summary["period_s"], aligned, unpacked)
    return summary


def check_consensus(summary: dict[str, Any]) -> None:
    """Consensus within the tolerance; missed in a run the clock flagged (latency a large
    share of the period), timing decided it: a skip, not a failure."""
    if summary["final_spread"] >= 1e-3:
        skip_unless_representative(summary)
    assert summary["final_spread"] < 1e-3


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_speed_1_short_run_reaches_consensus(tmp_path: Path) -> None:
    t = emulate(paper(60), tmp_path / "run", clock="realtime", speed=1.0)
    summary = check_run(tmp_path / "run", 60)
    assert t.steps == 60
    assert float(summary["elapsed_s"]) >= 6.0  # 60 ticks of 0.1 s, wall clock, never early
    check_consensus(summary)


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_speed_10_full_paper(tmp_path: Path) -> None:
    emulate(paper(400), tmp_path / "run", clock="realtime", speed=10.0)
    summary = check_run(tmp_path / "run", 400)
    assert summary["drift"] == [0.0] * 4
    check_consensus(summary)


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.parametrize("per_process", [1, 2])
def test_speed_10_full_paper_with_drift(tmp_path: Path, per_process: int) -> None:
    """Each agent keeps its own timer and drift, also two to a process (packed)."""
    drifts = (0.0, 0.01, -0.01, 0.02)  # the scenario's agents[i].drift
    s = paper(400)
    s = dataclasses.replace(s, agents=tuple(dataclasses.replace(a, drift=d)
                                            for a, d in zip(s.agents, drifts, strict=True)))
    emulate(s, tmp_path / "run", clock="realtime", speed=10.0, agents_per_process=per_process)
    summary = check_run(tmp_path / "run", 400, processes=4 // per_process)
    assert summary["drift"] == [0.0, 0.01, -0.01, 0.02]
    # (K+1, N): own tick k of each agent, s after the epoch
    stamps = load_arrays(tmp_path / "run" / "trace.npz")["send_time"]
    due = np.arange(401)[:, None] * summary["period_s"] * (1.0 + np.array(drifts))
    assert (stamps >= due - 1e-3).all()  # an agent never ticks before its own due time
    # A late tick is late by the machine's delays; the earliest of the last 100 ticks is on
    # time at any load: each agent's clock runs at (1 + drift) times the period.
    k = np.arange(301, 401)[:, None]
    measured = np.min(stamps[301:] / (k * summary["period_s"]), axis=0) - 1.0
    np.testing.assert_allclose(measured, drifts, atol=2e-3)
    check_consensus(summary)


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_spread_phases_are_declared_and_kept(tmp_path: Path) -> None:
    """``swarm run --phases spread``: agent i ticks at i / N of its period (also two to a
    process), the run directory's scenario declares it, and the channel, expecting each
    report then, counts none early. Were the phases not kept, agents 1 to 3 would tick
    2.5 to 7.5 ms before the due times the test checks."""
    from rangeswarm.cli.main import main

    (tmp_path / "paper.toml").write_text(to_toml(paper(200)))
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "paper.toml"), "--clock", "realtime", "--speed", "10",
                 "--phases", "spread", "--agents-per-process", "2", "--no-record", "--quiet",
                 "--out", str(out)]) == 0
    summary = check_run(out, 200, processes=2)
    assert [a.phase for a in load(str(out / "scenario.toml")).agents] == [0, 0.25, 0.5, 0.75]
    assert summary["realtime_model"]["violations"]["early_reports"] == 0
    stamps = load_arrays(out / "trace.npz")["send_time"]
    due = (np.arange(201)[:, None] + np.array([0, 0.25, 0.5, 0.75])) * summary["period_s"]
    assert (stamps >= due - 1e-3).all()  # never before its own phased due time


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_ctrl_c_stops_everything(tmp_path: Path) -> None:
    scenario = tmp_path / "paper.toml"
    scenario.write_text(to_toml(load("paper")))  # 400 steps at speed 1: 40 s
    out = tmp_path / "run"
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", str(scenario),
                             "--clock", "realtime", "--out", str(out), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert wait_for(lambda: steps_on_disk(out) > 5, 20.0)  # ticking
    agents = [p for p in psutil.process_iter(["cmdline"])
              if str(out / "scenario.toml") in (p.info["cmdline"] or [])]
    assert len(agents) == 4
    bound = generous(2.0)  # 2 s on an idle machine
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=bound)
    assert proc.returncode == 128 + signal.SIGINT, err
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
        with pytest.raises(WireError):
            decode_report(msgpack.packb(m), 4, 10)
    with pytest.raises(WireError):
        decode_incoming(msgpack.packb(bad[3]), 4, 10)
    with pytest.raises(WireError):
        decode_incoming(b"\xc1garbage", 4, 10)


def test_a_zero_range_is_a_report_and_reaches_the_coincident_agents() -> None:
    """At exact consensus alg1 plans 2 x farthest = 0 (a range the policies may give:
    non-negative); the channel refused it as malformed and counted every such step as
    skipped (found on 16 agents at speed 0.5, spread 0.0: 361 reports refused)."""
    rep = decode_report(RtReport(1, 3, 5.0, np.array([1.0, 2.0]), np.array([0.0, 0.0]),
                                 0.0, 4).to_wire(), 4, 10)
    assert rep.range == 0.0
    w = RtWorld(paper(10))
    for j in (0, 2):  # agents 0 and 2 where agent 1 is: the distance 0 is inclusive
        w.on_report(RtReport(j, 3, 5.0, np.array([1.0, 2.0]), np.array([0.0, 0.0])),
                    5.0, 0.0)
    assert not np.array_equal(w.latest[3], [1.0, 2.0])
    out = w.on_report(rep, 5.0, 0.0)
    assert sorted(o.to for o in out if isinstance(o.message, RtMessage)) == [0, 2]
    assert w.energy[3, 1] == 0.0


def test_a_batch_of_deliveries_decodes_in_order_and_refuses_a_bad_one() -> None:
    """What the channel handled in one pass for one agent is one put (batch_wire)."""
    msg = RtMessage(2, 3, np.array([1.0, -2.0]), 5)
    ack = RtAck(3, np.array([0, 2]), np.array([0.5, 1.5]))
    got = decode_incoming_all(batch_wire([msg.to_wire(), ack.to_wire(), msg.to_wire()]), 4, 10)
    assert [type(m) for m in got] == [RtMessage, RtAck, RtMessage]
    assert got[0].position.tolist() == [1.0, -2.0] and got[1].receivers.tolist() == [0, 2]
    assert [type(m) for m in decode_incoming_all(ack.to_wire(), 4, 10)] == [RtAck]
    bad_ack = msgpack.packb({"kind": "rt-ack", "k": 1, "to": [2, 1], "dist": [1.0, 1.0]})
    for payload, kind in [(batch_wire([msg.to_wire(), bad_ack]), "invalid"),
                          (batch_wire([]), "wrong_type"),
                          (msgpack.packb({"kind": "rt-batch", "m": [1]}), "wrong_type")]:
        with pytest.raises(WireError) as exc:
            decode_incoming_all(payload, 4, 10)
        assert exc.value.kind == kind


def test_a_bundle_gives_each_agent_of_the_block_its_messages_in_order() -> None:
    """A pass's messages for a packed process's block go out as one put (bundle_wire); a
    receiver outside the block, or a bad message inside, refuses the whole bundle."""
    msg = RtMessage(0, 3, np.array([1.0, -2.0]), 5)
    ack = RtAck(3, np.array([2, 3]), np.array([0.5, 1.5]))
    got = decode_bundle(bundle_wire([2, 3, 2], [msg.to_wire(), msg.to_wire(), ack.to_wire()]),
                        2, 3, 4, 10)
    assert [(j, type(m)) for j, m in got] == [(2, RtMessage), (3, RtMessage), (2, RtAck)]
    assert got[2][1].receivers.tolist() == [2, 3]  # type: ignore[union-attr]
    bad_ack = msgpack.packb({"kind": "rt-ack", "k": 1, "to": [2, 1], "dist": [1.0, 1.0]})
    for payload, kind in [(bundle_wire([1], [msg.to_wire()]), "bad_id"),
                          (bundle_wire([2, 3], [msg.to_wire(), bad_ack]), "invalid"),
                          (bundle_wire([2], [msg.to_wire(), msg.to_wire()]), "wrong_type"),
                          (bundle_wire([], []), "wrong_type"),
                          (batch_wire([msg.to_wire()]), "garbage")]:
        with pytest.raises(WireError) as exc:
            decode_bundle(payload, 2, 3, 4, 10)
        assert exc.value.kind == kind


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


def test_latency_warning_when_report_latency_is_a_large_share_of_the_period() -> None:
    lat = {"count": 40, "p50": 0.2, "p90": 0.3, "p99": 0.9, "max": 2.0, "mean": 0.25}
    assert latency_warning(lat, period_s=0.01) is None  # 3 % of 10 ms
    assert latency_warning({"count": 0}, period_s=1e-6) is None  # nothing measured
    message = latency_warning(lat, period_s=0.001)  # 30 % of 1 ms
    assert message is not None and "p90 0.3 ms is 30% of the step period 1 ms" in message
    assert "\n" not in message and "--phases" not in message
    aligned = latency_warning(lat, period_s=0.001, aligned=True)  # the whole team at once
    assert aligned is not None and "--phases spread" in aligned
    assert "--agents-per-process" not in aligned
    unpacked = latency_warning(lat, period_s=0.001, unpacked=True)  # a process per agent
    assert unpacked is not None and "--agents-per-process" in unpacked
    assert "--phases" not in unpacked
    both = latency_warning(lat, period_s=0.001, aligned=True, unpacked=True)
    assert both is not None and both.endswith(
        "use a lower --speed, --phases spread (the whole team ticks at one instant now), "
        "--agents-per-process (one Zenoh session per agent now) or a quieter machine")


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_realtime_run_warns_when_latency_swamps_the_period(tmp_path: Path) -> None:
    """At speed 1000 the period is 0.1 ms, less than one round trip through the router: the
    terminal and summary.json say the run is not representative."""
    path, out = tmp_path / "paper.toml", tmp_path / "run"
    path.write_text(to_toml(paper(30)))
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, "-m", "rangeswarm.cli", "run", str(path), "--clock",
                           "realtime", "--speed", "1000", "--out", str(out), "--quiet",
                           "--no-record"], env=env, capture_output=True, text=True, timeout=170)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    warning = summary["latency_warning"]
    assert warning is not None and "of the step period 0.1 ms" in warning
    assert "--phases spread" in warning  # every agent of paper ticks at phase 0
    assert f"warning: {warning}" in done.stderr


@pytest.mark.parametrize(("args", "says"), [
    (["--id", "0", "--drift", "0.1"], "need --clock realtime"),
    (["--clock", "realtime", "--run", "r", "--id", "0", "1", "--drift", "0.1", "0.2", "0.3"],
     "expected 1 or 2 values"),
    (["--clock", "realtime", "--id", "0"], "needs --run"),
    (["--clock", "realtime", "--run", "r", "--id", "0", "0"], "must be distinct"),
])
def test_one_agent_process_for_both_clocks_refuses_bad_options(args: list[str],
                                                                says: str) -> None:
    """``python -m rangeswarm.agents`` is the agent process of both clocks: the real-time
    options are checked before anything connects (one line, exit 2)."""
    done = subprocess.run([sys.executable, "-m", "rangeswarm.agents", "--connect",
                           "tcp/127.0.0.1:9", "--scenario", "paper", *args],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and says in done.stderr, done.stderr


@settings(max_examples=300, deadline=None)
@given(st.one_of(
    st.binary(max_size=64),
    st.dictionaries(st.sampled_from(["kind", "i", "k", "t", "r", "u", "d", "next", "f", "to",
                                     "dist", "t0", "speed", "x"]),
                    st.one_of(st.none(), st.booleans(), st.integers(-3, 1 << 40),
                              st.floats(allow_nan=True), st.text(max_size=3),
                              st.lists(st.floats(allow_nan=True), max_size=3)),
                    max_size=8).map(msgpack.packb)))
def test_every_real_time_refusal_is_a_wire_error_of_a_known_kind(payload: bytes) -> None:
    """One error type for the wire of both clocks, its kind a closed set (what summary.json
    counts under ``rejected``); nothing else escapes a decoder."""
    for decode in (lambda b: decode_report(b, 4, 50), lambda b: decode_incoming(b, 4, 50),
                   lambda b: decode_incoming_all(b, 4, 50), decode_start, decode_end,
                   lambda b: decode_bundle(b, 1, 2, 4, 50),
                   lambda b: decode_incoming_all(msgpack.packb({"kind": "rt-batch",
                                                                "m": [b]}), 4, 50)):
        try:
            decode(payload)
        except WireError as exc:
            assert exc.kind in KINDS, exc.kind
