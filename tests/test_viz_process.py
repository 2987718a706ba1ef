"""The real viz process: Zenoh telemetry in, .rrd out (integration, loopback only)."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import zenoh
from machine import wait_for
from viz_support import assert_same_trace, paper_run, router, start_viz, wait_ready

from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import to_toml
from rangeswarm.viz.review import read_recording
from rangeswarm.wire.telemetry import EndRecord, StartRecord, records


def recorded_steps(rrd: Path) -> int:
    """Steps in the recording being written (0 while it has none or cannot be read)."""
    try:
        return read_recording(rrd).trace.steps
    except Exception:  # not written yet, or mid-write
        return 0

pytestmark = pytest.mark.integration


def publish(session: zenoh.Session, run: str, trace: Trace, steps: int, end: bool) -> None:
    pub = session.declare_publisher(f"swarm/{run}/telemetry",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    pub.put(StartRecord(run, to_toml(trace.scenario)).to_wire())
    for record in records(trace):
        if record.k >= steps:
            break
        pub.put(record.to_wire())
    if end:
        pub.put(EndRecord(steps).to_wire())
    pub.undeclare()  # type: ignore[no-untyped-call]


def test_viz_process_records_every_step(tmp_path: Path) -> None:
    trace = paper_run(tmp_path, steps=120)
    rrd = tmp_path / "live.rrd"
    with router() as (session, endpoint):
        proc = start_viz(endpoint, "r1", "--record", str(rrd))
        try:
            wait_ready(session, "r1", proc)
            publish(session, "r1", trace, trace.steps, end=True)
            _, err = proc.communicate(timeout=60)
        finally:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    got = read_recording(rrd)
    assert got.run == "r1" and got.beyond_gap == ()
    assert_same_trace(got.trace, trace)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_stopped_mid_stream_leaves_a_readable_recording(tmp_path: Path, signum: int) -> None:
    trace = paper_run(tmp_path, steps=200)
    rrd = tmp_path / "cut.rrd"
    with router() as (session, endpoint):
        proc = start_viz(endpoint, "r2", "--record", str(rrd))
        try:
            wait_ready(session, "r2", proc)
            publish(session, "r2", trace, 80, end=False)
            assert wait_for(lambda: recorded_steps(rrd) > 0, 10.0)
            proc.send_signal(signum)
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    got = read_recording(rrd)
    assert got.salvaged is None  # flushed and closed properly
    assert 0 < got.trace.steps <= 80
    assert_same_trace(got.trace, trace, got.trace.steps)


def test_sigkilled_recorder_leaves_a_readable_prefix(tmp_path: Path) -> None:
    trace = paper_run(tmp_path, steps=200)
    rrd = tmp_path / "killed.rrd"
    with router() as (session, endpoint):
        proc = start_viz(endpoint, "r3", "--record", str(rrd))
        try:
            wait_ready(session, "r3", proc)
            publish(session, "r3", trace, 120, end=False)
            # the viz process sends what it holds every 0.2 s
            assert wait_for(lambda: recorded_steps(rrd) > 0, 10.0)
            proc.kill()
            proc.communicate(timeout=30)
        finally:
            proc.kill()
    got = read_recording(rrd)
    assert 0 < got.trace.steps <= 120
    assert_same_trace(got.trace, trace, got.trace.steps)
