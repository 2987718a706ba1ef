"""`swarm run` stopped by SIGINT or SIGTERM: every process gone (within 2 s on an idle
machine: a bound scaled by the current load here), no hang, and the completed steps on disk
(equal to the simulator's first steps)."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import psutil
import pytest
from emu_helpers import assert_traces_equal
from machine import generous

from rangeswarm.engine.sim import simulate
from rangeswarm.engine.steplog import steps_on_disk
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import to_toml
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


@contextlib.contextmanager
def launched(args: list[str], **kw: Any) -> Iterator[subprocess.Popen[bytes]]:
    """``swarm run ARGS`` as a child; whatever the test does, its whole tree is gone after."""
    launcher = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", *args], **kw)
    try:
        yield launcher
    finally:
        with contextlib.suppress(psutil.Error):
            tree = [*psutil.Process(launcher.pid).children(recursive=True),
                    psutil.Process(launcher.pid)]
            for proc in tree:
                with contextlib.suppress(psutil.Error):
                    proc.kill()
        launcher.wait(10)


def procs_mentioning(text: str) -> list[psutil.Process]:
    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(text in arg for arg in p.info["cmdline"] or []):
                found.append(p)
        except psutil.Error:
            pass
    return found


@pytest.mark.parametrize("recorded", [False, True], ids=["bare", "recorded"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_everything_and_keeps_completed_steps(
        sig: signal.Signals, recorded: bool, tmp_path: Path) -> None:
    scenario = random_scenario(5, seed=21, schedule="random:1-3", steps=100_000)
    path, out = tmp_path / "long.toml", tmp_path / "run"
    path.write_text(to_toml(scenario))
    args = [str(path), "--out", str(out), "--quiet", *([] if recorded else ["--no-record"])]
    with launched(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE) as launcher:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the clock runs: 20 steps on disk
            if steps_on_disk(out) > 20:
                break
            assert launcher.poll() is None, launcher.communicate()
            time.sleep(0.05)
        children = psutil.Process(launcher.pid).children(recursive=True)
        assert len(children) == scenario.n + recorded  # the agents and the viz observer

        bound = generous(2.0)
        t0 = time.monotonic()
        launcher.send_signal(sig)
        stdout, stderr = launcher.communicate(timeout=bound)
        _, alive = psutil.wait_procs(children, timeout=max(0.0, bound - (time.monotonic() - t0)))
        elapsed = time.monotonic() - t0
    assert not alive, f"left running after {elapsed:.2f} s (bound {bound:.1f} s): {alive}"
    assert not procs_mentioning(str(out)), "a process of the run is still alive"
    assert launcher.returncode == 128 + sig
    assert b"partial" in stdout and b"interrupted" in stderr

    trace = load_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert 20 <= trace.steps < scenario.steps
    assert summary["steps"] == trace.steps and summary["reason"] == "interrupted"
    assert_traces_equal(trace, simulate(replace(scenario, steps=trace.steps)))
    if recorded:
        from rangeswarm.viz.review import review_summary

        # readable, and never ahead of the channel (under load the observer may have been
        # stopped before it wrote any step)
        assert review_summary(out / "session.rrd")["steps"] <= trace.steps


def test_killed_launcher_leaves_no_orphans_and_log_recovers(tmp_path: Path) -> None:
    """SIGKILL gives the launcher no chance to clean up: the agents leave on their own when
    the channel's liveliness token goes, and ``finish`` rebuilds the run from steps.bin."""
    from rangeswarm.channel import finish

    scenario = random_scenario(4, seed=22, steps=100_000)
    path, out = tmp_path / "long.toml", tmp_path / "run"
    path.write_text(to_toml(scenario))
    args = [str(path), "--out", str(out), "--quiet", "--no-record"]
    with launched(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as launcher:
        deadline = time.monotonic() + 60
        while steps_on_disk(out) <= 20:
            assert time.monotonic() < deadline and launcher.poll() is None
            time.sleep(0.05)
        children = psutil.Process(launcher.pid).children(recursive=True)
        launcher.kill()
        launcher.wait(5)
        _, alive = psutil.wait_procs(children, timeout=5)
        for proc in alive:
            proc.kill()
    assert not alive, f"orphans after the launcher was killed: {alive}"
    trace = finish(out, {"engine": "emulator", "reason": "recovered"})
    assert trace.steps >= 20
    assert_traces_equal(load_run(out), simulate(replace(scenario, steps=trace.steps)))
