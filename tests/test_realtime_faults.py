"""Faults under the real-time clock: the laws and RtWorld without Zenoh, then short real
runs (channel.realtime, agents.realtime) with loss, latency, crashes, channel restarts."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from machine import generous, skip_unless_representative, wait_for

from rangeswarm.channel.emulator import emulate
from rangeswarm.engine.rtworld import RtWorld
from rangeswarm.engine.steplog import steps_on_disk
from rangeswarm.model.faults import delivery_delays, dropped_deliveries
from rangeswarm.runs.tracefile import load_arrays
from rangeswarm.spec.scenario import Crash, Faults, Scenario, load, to_toml
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.realtime import RtAck, RtReport


def paper(steps: int, **faults: Any) -> Scenario:
    return dataclasses.replace(load("paper"), steps=steps, faults=Faults(**faults))


def feed(world: RtWorld, order: np.random.Generator) -> list[Any]:
    """Every agent reports (and transmits) each own step at its initial position, the
    agents of a step in a random arrival order; returns everything to publish."""
    s = world.scenario
    out = []
    for k in range(s.steps):
        for i in order.permutation(s.n):
            rep = RtReport(int(i), k, 1.0 + k, s.positions()[i], None, s.agents[i].range,
                           k + 1)
            out += world.on_report(rep, 1.0 + k, 0.0)
    return out


def test_loss_drops_the_seeded_deliveries_whatever_the_arrival_order() -> None:
    s = paper(1000, loss=0.3)
    a, b = RtWorld(s), RtWorld(s)
    outs = feed(a, np.random.default_rng(1))
    feed(b, np.random.default_rng(2))
    delivered, dropped_to = a.delivered, a.dropped_to  # dense views, built on demand
    np.testing.assert_array_equal(dropped_to, b.dropped_to)
    np.testing.assert_array_equal(delivered, b.delivered)
    in_range = delivered | dropped_to
    assert (in_range.sum(axis=2) > 0).all()  # every transmission reaches someone
    for k in range(s.steps):  # the lockstep law, keyed by (k, sender, receiver)
        np.testing.assert_array_equal(
            dropped_to[k], dropped_deliveries(s.seed, k, s.n, 0.3) & in_range[k])
    np.testing.assert_array_equal(a.dropped, dropped_to.sum(axis=2))
    assert not (delivered & dropped_to).any()
    rate = a.dropped.sum() / in_range.sum()
    assert abs(rate - 0.3) < 0.03, rate  # 5000 in-range deliveries
    for o in outs:  # a dropped delivery is neither published nor acknowledged
        if isinstance(o.message, RtAck):
            assert not dropped_to[o.k, o.sender, o.message.receivers].any()
        else:
            assert delivered[o.k, o.sender, o.to]
    assert a.energy.sum() == pytest.approx(1000 * sum(x.range ** 2 for x in s.agents))


def test_the_world_keeps_nothing_n_by_n_per_step() -> None:
    """Who heard whom, drops and delivery latencies are kept per delivery: no array of
    the world grows as K N^2 (a report costs O(N), not an N x N distance matrix)."""
    s = random_scenario(64, seed=3, steps=30)
    s = dataclasses.replace(s, faults=Faults(loss=0.2))
    w = RtWorld(s)
    for o in feed(w, np.random.default_rng(0)):
        w.published(o, 2.0)
    big = {name: v.shape for name, v in vars(w).items()
           if isinstance(v, np.ndarray) and v.size >= s.steps * s.n * s.n}
    assert not big, big
    assert w.delivered.any() and w.dropped_to.any()
    assert len(w.delivery_latencies) == int(w.delivered.sum())


def test_no_loss_drops_nothing() -> None:
    w = RtWorld(paper(20))
    feed(w, np.random.default_rng(0))
    assert w.dropped.sum() == 0 and not w.dropped_to.any() and w.delivered.any()


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_realtime_run_with_loss(tmp_path: Path) -> None:
    s = paper(100, loss=0.2)
    emulate(s, tmp_path / "run", clock="realtime", speed=10.0)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == 100
    assert summary["agent_exit_codes"] == [0, 0, 0, 0]
    data = load_arrays(tmp_path / "run" / "trace.npz")
    dropped, to, delivered = data["dropped"], data["dropped_to"], data["delivered"]
    assert dropped.sum() > 0 and summary["dropped_deliveries"] == int(dropped.sum())
    assert summary["fault_counts"]["dropped"] == int(dropped.sum())
    np.testing.assert_array_equal(dropped, to.sum(axis=2))
    for k in range(100):  # exactly the seeded decisions among the in-range deliveries
        law = dropped_deliveries(s.seed, k, s.n, 0.2)
        np.testing.assert_array_equal(to[k], law & (to[k] | delivered[k]))
    events = [json.loads(line) for line in
              (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert sum(len(e["receivers"]) for e in events if e["kind"] == "dropped") == dropped.sum()
    assert all(e["time"] >= 0 for e in events)


def test_delays_are_seeded_and_within_latency_plus_jitter() -> None:
    d = delivery_delays(7, 2, 11, 1000, 0.01, 0.02)
    np.testing.assert_array_equal(d, delivery_delays(7, 2, 11, 1000, 0.01, 0.02))
    assert (d >= 0.01).all() and (d < 0.03).all() and abs(d.mean() - 0.02) < 0.002
    assert not np.array_equal(d, delivery_delays(7, 2, 12, 1000, 0.01, 0.02))
    np.testing.assert_array_equal(delivery_delays(7, 2, 11, 3, 0.01, 0.0), [0.01] * 3)


def test_world_holds_each_delivery_for_its_seeded_delay_and_the_ack_for_the_last() -> None:
    s = paper(3, latency=0.01, jitter=0.05)
    w = RtWorld(s)
    out = w.on_report(RtReport(0, 0, 1.0, s.positions()[0], None, 3.5, 1), 1.0, 0.0)
    delays = delivery_delays(s.seed, 0, 0, s.n, 0.01, 0.05)
    msgs = [o for o in out if not isinstance(o.message, RtAck)]
    (ack,) = [o for o in out if isinstance(o.message, RtAck)]
    assert msgs and all(o.delay == delays[o.to] for o in msgs)
    assert ack.to == 0 and ack.delay == max(o.delay for o in msgs)


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_realtime_run_with_latency_and_jitter(tmp_path: Path) -> None:
    lat, jit, speed = 0.03, 0.04, 10.0  # model s: deliveries held 3 to 7 ms of wall time
    s = paper(60, latency=lat, jitter=jit)
    emulate(s, tmp_path / "run", clock="realtime", speed=speed)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["agent_exit_codes"] == [0] * 4
    data = load_arrays(tmp_path / "run" / "trace.npz")
    report, deliv, delivered = data["latency"], data["delivery_latency"], data["delivered"]
    assert np.isfinite(deliv[delivered]).all() and np.isnan(deliv[~delivered]).all()
    k, i, j = np.nonzero(delivered)
    want = np.array([delivery_delays(s.seed, a, b, s.n, lat, jit)[c]
                     for a, b, c in zip(i, k, j, strict=True)]) / speed
    held = deliv[k, i, j] - report[k, i]  # channel arrival -> publication
    assert (held >= want - 1e-4).all()
    assert np.median(held - want) < generous(0.02)  # the timer's lag (about 1 ms idle)
    assert summary["delivery_latency_ms"]["p50"] > 1e3 * (lat + jit / 2) / speed * 0.8


def test_lockstep_engines_refuse_realtime_faults(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from rangeswarm.channel.emulator import emulate
    from rangeswarm.cli.main import main
    from rangeswarm.engine.sim import simulate
    from rangeswarm.spec.scenario import ScenarioError, to_toml

    for faults in ({"latency": 0.01}, {"jitter": 0.01}, {"channel_restarts": (5,)}):
        s = paper(10, **faults)
        with pytest.raises(ScenarioError, match=r"^faults\.\w+: the simulator has no notion"):
            simulate(s)
        with pytest.raises(ScenarioError, match=r"^faults\.\w+: the lockstep clock has no"):
            emulate(s, tmp_path / "never")
    path = tmp_path / "lat.toml"
    path.write_text(to_toml(paper(10, latency=0.01)))
    for cmd in (["simulate", str(path)], ["run", str(path), "--out", str(tmp_path / "x")]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == ["swarm: error: faults.latency: the " + ("simulator" if cmd[0] ==
                       "simulate" else "lockstep clock") + " has no notion of it (a real-time "
                       "fault: use swarm run --clock realtime)"]
    assert not (tmp_path / "never").exists() and not (tmp_path / "x").exists()


def test_world_crash_keeps_the_agent_still_silent_and_deaf_until_it_rejoins() -> None:
    from rangeswarm.wire.realtime import RtMessage

    s = paper(10)
    w = RtWorld(s)
    pos = s.positions()

    def report(i: int, k: int, crash: bool = False) -> list[Any]:
        return w.on_report(RtReport(i, k, 1.0 + k, pos[i], np.zeros(2) if k else None,
                                    s.agents[i].range, k + 1), 1.0 + k, 0.0, crash=crash)

    assert report(0, 0, crash=True) == []  # killed at its own step 0: nothing goes out
    assert not w.up[0] and w.down[0:, 0].all() and w.completed == 0
    out = report(1, 0)
    assert 0 not in [o.to for o in out if isinstance(o.message, RtMessage)]  # deaf
    assert report(0, 1) == [] and w.ignored == 1  # a report of the killed process
    for i in (1, 2, 3):
        for k in range(1 if i == 1 else 0, 4):
            report(i, k)
    assert w.completed == 3  # the down agent does not hold the others back
    w.resume(0, since=4.5)  # a fresh process started at 4.5 s
    report(0, 3)  # a report the killed process sent before (queued under load): not news
    assert w.ignored == 2 and not w.up[0]
    report(0, 4)  # the fresh process joins at its own step 4 (stamped 5.0)
    assert w.up[0] and w.down[:4, 0].all() and not w.down[4:, 0].any()
    np.testing.assert_array_equal(w.positions[:5, 0], np.repeat(pos[None, 0], 5, axis=0))
    assert not w.sent[:4, 0].any() and w.sent[4, 0] and w.skipped.sum() == 0
    assert w.completed == 3 and not w.final


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.parametrize("send", ["schedule", "selftriggered"])
def test_realtime_crash_restart_and_crash_for_good(send: str, tmp_path: Path) -> None:
    from rangeswarm.spec.scenario import Crash

    K = 150
    s = dataclasses.replace(paper(K, crashes=(Crash(1, 20, 40), Crash(3, 30))),
                            send_policy=send)
    emulate(s, tmp_path / "run", clock="realtime", speed=5.0)
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == K
    assert summary["agent_exit_codes"][3] == -9  # SIGKILLed, never restarted
    assert summary["agent_exit_codes"][:3] == [0, 0, 0]  # agent 1: its fresh process
    assert [(c["agent"], c["step"], c["restart"]) for c in summary["crashed"]] == [
        (1, 20, 40), (3, 30, None)]
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    kinds = [(e["kind"], e["agent"]) for e in events]
    for want in (("crash", 1), ("token_gone", 1), ("restart", 1), ("rejoin", 1),
                 ("crash", 3), ("token_gone", 3)):
        assert kinds.count(want) == 1, kinds
    assert summary["fault_counts"] == {
        "crash": 2, "token_gone": 2, "restart": 1, "rejoin": 1, "dropped": 0, "delayed": 0}
    by = {(e["kind"], e["agent"]): e for e in events}
    assert all(0 < by[("token_gone", a)]["after_kill_ms"] < 1e3 * generous(1.0) for a in (1, 3))
    join = by[("rejoin", 1)]["step"]
    assert 40 <= join <= K and by[("restart", 1)]["time"] < by[("rejoin", 1)]["time"]
    data = load_arrays(out / "trace.npz")
    pos, down, sent, ranges = data["positions"], ~data["up"], data["sent"], data["ranges"]
    controls = data["controls"]
    assert down[20:join, 1].all() and not down[join:, 1].any() and not down[:20, 1].any()
    assert down[30:, 3].all() and not sent[30:, 3].any() and not sent[20:join, 1].any()
    np.testing.assert_array_equal(pos[20:join + 1, 1], np.repeat(pos[20:21, 1], join - 19, 0))
    np.testing.assert_array_equal(by[("restart", 1)]["position"], pos[20, 1])
    assert (controls[20:join, 1] == 0).all() and (controls[30:, 3] == 0).all()
    # under a send policy the fresh process is told the next_k it announced last (the
    # restart event says which) and transmits first at the later of that and its join
    announced = by[("restart", 1)].get("announced", -1)
    assert (announced >= 0) == s.decides_sends and announced <= 19 + s.max_gap
    first = max(join, announced)
    assert not sent[join:first, 1].any()
    if first < K:  # no memory: its first transmission uses its initial range
        assert sent[first, 1] and ranges[first, 1] == s.agents[1].range


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_realtime_channel_restart_agents_keep_ticking_and_losses_are_counted(
        tmp_path: Path) -> None:
    K, speed = 200, 10.0
    emulate(paper(K, channel_restarts=(60,)), tmp_path / "run", clock="realtime", speed=speed)
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == K
    assert summary["agent_exit_codes"] == [0] * 4  # nobody left when the token went
    (ev,) = [e for e in summary["events"] if e["kind"] == "channel_restart"]
    # on time (0.5 s, 10 s and 20 ms on an idle machine: bounds scaled by the load here)
    assert ev["step"] == 60 and abs(ev["time"] - 60 * 0.1 / speed) < generous(0.5)
    assert ev["recovered_s"] is not None and 0 < ev["recovered_s"] < generous(10)
    assert ev["lost_reports"] == summary["skipped_steps"] > 0  # published while it was down
    assert summary["fault_counts"]["channel_restart"] == 1
    data = load_arrays(out / "trace.npz")
    stamps, latency = data["send_time"], data["latency"]
    ticks = np.arange(K + 1)[:, None] * 0.1 / speed
    ok = np.isfinite(stamps)
    assert (~ok).sum() == ev["lost_reports"] and ok[-1].all()
    late = stamps[ok] - ticks.repeat(4, 1)[ok]
    assert (late > -1e-3).all() and np.median(late) < generous(0.02)  # on their clocks
    # the reports that never arrived were due while the router was away
    due = np.nonzero(~ok)[0] * 0.1 / speed
    assert (due >= ev["time"] - generous(0.25)).all()
    assert (due <= ev["time"] + ev["recovered_s"] + generous(0.05)).all()
    assert np.isfinite(latency[ok]).all()
    if summary["final_spread"] >= 1e-3:
        skip_unless_representative(summary)
    assert summary["final_spread"] < 1e-3


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_a_channel_restart_due_before_the_end_happens_when_the_channel_is_behind(
        tmp_path: Path) -> None:
    # 4 agents at a 1 ms period offer 4,000 reports/s, more than a 2-core machine's channel
    # handles: it falls behind, and its passes over the queued reports grow. The restart
    # must still come before any report sent after its due time (step 100 of 300) is
    # handled; a timer's task ran only after the next pass, which here held the last
    # reports, so the run ended without the restart.
    K, speed = 300, 100.0
    emulate(paper(K, channel_restarts=(100,)), tmp_path / "run", clock="realtime",
            speed=speed)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reason"] == "completed"
    (ev,) = [e for e in summary["events"] if e["kind"] == "channel_restart"]
    assert ev["step"] == 100 and ev["time"] >= 100 * 0.1 / speed


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_swarm_run_realtime_lists_every_fault_as_an_event(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys
    from collections import Counter

    from rangeswarm.spec.scenario import Crash, to_toml

    s = paper(150, loss=0.1, latency=0.01, jitter=0.01, crashes=(Crash(2, 30, 60),),
              channel_restarts=(100,))
    path, out = tmp_path / "faults.toml", tmp_path / "run"
    path.write_text(to_toml(s))
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, "-m", "rangeswarm.cli", "run", str(path), "--clock",
                           "realtime", "--speed", "10", "--out", str(out), "--quiet"],
                          env=env, capture_output=True, text=True, timeout=170)
    assert done.returncode == 0, done.stderr
    assert "faults: channel_restart 1, crash 1, delayed " in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert [e["time"] for e in events] == sorted(e["time"] for e in events)
    assert all(isinstance(e["step"], int) and e["time"] >= 0 for e in events)
    counts = Counter(e["kind"] for e in events if e["kind"] != "dropped")
    counts["dropped"] = sum(len(e["receivers"]) for e in events if e["kind"] == "dropped")
    assert {k: v for k, v in summary["fault_counts"].items() if k != "delayed"} == counts
    assert counts["crash"] == counts["restart"] == counts["channel_restart"] == 1
    assert summary["fault_counts"]["delayed"] > 0 and counts["dropped"] > 0
    assert summary["reason"] == "completed" and summary["agent_exit_codes"] == [0] * 4
    # the observer (python -m rangeswarm.viz) recorded every own step and every fault event
    assert f"(recording {out / 'session.rrd'})" in done.stdout
    from test_viz_recording import entity_rows
    from viz_support import assert_same_trace

    from rangeswarm.viz.review import read_recording

    rec = read_recording(out)
    data = load_arrays(out / "trace.npz")
    arrays = {k: data[k] for k in ("positions", "controls", "sent", "ranges", "energy",
                                   "delivered", "lost", "dropped", "up")}
    assert_same_trace(rec.trace, dataclasses.replace(rec.trace, **arrays))
    assert rec.trace.steps == 150
    texts = [str(t) for _, rows in entity_rows(out / "session.rrd", "/events", "TextLog:text")
             for t in rows]
    for kind in ("crash (agent 2)", "token_gone (agent 2)", "restart (agent 2)",
                 "rejoin (agent 2)", "channel_restart (channel)"):
        assert sum(kind in t for t in texts) == 1, (kind, texts)
    assert any("lost_reports" in t for t in texts if "channel_restart" in t)
    # the crash and the restart are the events' lines only, not again from the steps' up
    assert not any(" down (" in t or "restarted, with no memory" in t for t in texts), texts


def test_event_record_round_trip_and_realtime_refusals(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rangeswarm.cli.main import main
    from rangeswarm.wire.telemetry import EventRecord, TelemetryError, decode

    e = EventRecord("crash", 12, 3, "crash (agent 3) time 0.12, restart 40")
    assert decode(e.to_wire()) == e
    assert decode(EventRecord("channel_restart", 5, None, "x").to_wire()).agent is None
    with pytest.raises(TelemetryError):
        decode(b"\x84\xa4kind\xa5event\xa5event\xa1x\xa4step\xa1y\xa4text\xa1z")
    crashing = tmp_path / "crash.toml"
    crashing.write_text(to_toml(paper(50, crashes=(Crash(1, 10, None),))))
    assert main(["run", str(crashing), "--clock", "realtime", "--out", str(tmp_path / "r"),
                 "--agents-per-process", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["swarm: error: --agents-per-process > 1 works without crash faults (they "
                   "act on one agent's process)"]
    assert not (tmp_path / "r").exists()


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_realtime_agent_killed_from_outside_is_down_for_good_and_the_run_goes_on(
        tmp_path: Path) -> None:
    import os
    import signal
    import threading
    import time

    import psutil

    out = tmp_path / "run"
    done: list[BaseException | None] = []

    def target() -> None:
        try:
            emulate(paper(300), out, clock="realtime", speed=10.0)  # 3 s of ticks
            done.append(None)
        except BaseException as exc:
            done.append(exc)

    def connected(p: psutil.Process) -> bool:
        return any(c.status == psutil.CONN_ESTABLISHED for c in p.net_connections())

    runner = threading.Thread(target=target)
    runner.start()
    agents: dict[int, psutil.Process] = {}
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and not (
            len(agents) == 4 and all(connected(p) for p in agents.values())):
        for p in psutil.process_iter(["cmdline"]):
            cmd = p.info["cmdline"] or []
            if str(out / "scenario.toml") in cmd:
                agents[int(cmd[cmd.index("--id") + 1])] = p
        time.sleep(0.05)
    assert wait_for(lambda: steps_on_disk(out) > 10, 20.0)  # ticking (3 s of ticks)
    os.kill(agents[2].pid, signal.SIGKILL)
    runner.join(60)
    assert done == [None]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reason"] == "completed" and summary["steps"] == 300
    (died,) = [e for e in summary["events"] if e["kind"] == "died"]
    assert died["agent"] == 2 and 0 <= died["step"] < 300
    assert died["why"] == "its process was killed by SIGKILL"
    assert summary["crashed"] == [{"kind": "died", "agent": 2, "step": died["step"],
                                   "time": died["time"], "restart": None}]
    assert summary["agent_exit_codes"] == [0, 0, -9, 0]
    data = load_arrays(out / "trace.npz")
    down, sent = ~data["up"], data["sent"]
    assert down[died["step"]:, 2].all() and not down[:died["step"], 2].any()
    assert not sent[died["step"]:, 2].any()
