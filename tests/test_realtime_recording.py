"""The real-time clock's recording is complete: silent agents' NaN ranges read back as
recorded, and a recorder that leaves after the EndRecord is not taken for a lost one."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from machine import generous

from rangeswarm.channel import emulate
from rangeswarm.channel.procs import Child, Children
from rangeswarm.study.generate import random_scenario
from rangeswarm.viz.readback import COMPARED, _disagreement


def _trace(steps: int, n: int) -> SimpleNamespace:
    rng = np.random.default_rng(0)
    sent = rng.random((steps, n)) < 0.5
    arrays = {name: np.zeros((steps, n)) for name in COMPARED}
    arrays["ranges"] = np.where(sent, rng.random((steps, n)), np.nan)  # silent: NaN
    arrays["sent"], arrays["up"] = sent, np.ones((steps, n), dtype=np.bool_)
    positions = rng.random((steps + 1, n, 2))
    positions[3, 1] = np.nan  # a report that never arrived
    return SimpleNamespace(positions=positions, **arrays)


def test_readback_matches_nan_of_silent_agents_and_lost_reports() -> None:
    a, b = _trace(20, 5), _trace(20, 5)
    assert _disagreement(a, b, 20) is None
    b.ranges[4, np.flatnonzero(b.sent[4])[0]] += 1.0
    assert _disagreement(a, b, 20) == "ranges"
    assert _disagreement(a, b, 4) is None  # only the steps compared count


def _watch_exited_observer(tmp_path: Path, ended: bool) -> Children:
    children = Children(tmp_path / "logs")
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait(generous(10.0))
    children.observer = Child("observer", proc, tmp_path / "observer.log")
    children.clock_started, children.observer_ended = True, ended
    children.steps_done = lambda: 7

    async def watch() -> None:
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(0.3):
                await children.watch(lambda i: True)

    asyncio.run(watch())
    return children


def test_recorder_leaving_after_the_end_record_is_not_lost(tmp_path: Path) -> None:
    assert _watch_exited_observer(tmp_path / "a", ended=True).observer_lost is None
    # before the EndRecord, its exit is a loss (the run goes on without it)
    assert _watch_exited_observer(tmp_path / "b", ended=False).observer_lost == (0, 7)


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_realtime_recording_of_an_intermittent_team_is_complete(tmp_path: Path) -> None:
    """Agents that transmit every 1 to 3 own steps (NaN ranges when silent): the recording
    holds every step and agrees with the trace (summary.json's ``recording``)."""
    s = random_scenario(8, seed=1, schedule="random:1-3", steps=40)
    out = tmp_path / "run"
    emulate(s, out, clock="realtime", speed=0.5, observer=["--record", str(out / "session.rrd")])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == {"complete": True, "recorder_exit": 0,
                                    "recorded_steps": 40}
