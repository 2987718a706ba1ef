"""Whatever stops the launcher (SIGINT, SIGTERM, SIGKILL), every completed step is on disk
and `swarm review` and `swarm figures` work on the partial run (a SIGKILLed launcher
writes no trace.npz: they read session.rrd, or rebuild the trace from steps.bin)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import psutil
import pytest
from emu_helpers import assert_traces_equal

from rangeswarm.engine.sim import simulate
from rangeswarm.engine.steplog import recover, steps_on_disk
from rangeswarm.spec.scenario import to_toml
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]
SWARM = [sys.executable, "-m", "rangeswarm.cli"]


@pytest.mark.parametrize(("sig", "record"), [
    (signal.SIGINT, True), (signal.SIGTERM, True), (signal.SIGKILL, True),
    (signal.SIGKILL, False)], ids=["SIGINT", "SIGTERM", "SIGKILL", "SIGKILL-no-record"])
def test_partial_run_survives_and_can_be_reviewed(sig: signal.Signals, record: bool,
                                                  tmp_path: Path) -> None:
    scenario = random_scenario(4, seed=41, schedule="random:1-3", steps=100_000)
    path, out = tmp_path / "long.toml", tmp_path / "run"
    path.write_text(to_toml(scenario))
    launcher = subprocess.Popen([*SWARM, "run", str(path), "--out", str(out), "--quiet",
                                 *([] if record else ["--no-record"])],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while steps_on_disk(out) <= 30:
        assert time.monotonic() < deadline and launcher.poll() is None
        time.sleep(0.05)
    children = psutil.Process(launcher.pid).children(recursive=True)
    launcher.send_signal(sig)
    launcher.wait(15)
    _, alive = psutil.wait_procs(children, timeout=15)
    assert not alive, f"left running: {alive}"

    on_disk = recover(out)  # every completed step, whatever the signal
    assert on_disk.steps >= 30
    assert_traces_equal(on_disk, simulate(replace(scenario, steps=on_disk.steps)))
    assert (out / "trace.npz").is_file() == (sig != signal.SIGKILL)

    review = subprocess.run([*SWARM, "review", str(out), "--json"], capture_output=True,
                            text=True, timeout=60)
    assert review.returncode == 0, review.stderr
    reviewed = json.loads(review.stdout)
    assert 0 < reviewed["steps"] <= on_disk.steps
    if not record:
        assert reviewed["steps"] == on_disk.steps
    assert reviewed["total_energy"] == pytest.approx(
        float(on_disk.energy[: reviewed["steps"]].sum()), abs=1e-9)

    figures = subprocess.run([*SWARM, "figures", str(out)], capture_output=True, text=True,
                             timeout=120)
    assert figures.returncode == 0, figures.stderr
    pngs = [Path(line) for line in figures.stdout.split()]
    assert pngs and all(p.is_file() and p.stat().st_size > 1000 for p in pngs)


def test_realtime_run_killed_keeps_every_settled_step(tmp_path: Path) -> None:
    """The real-time channel appends each own step every agent is past to steps.bin: a
    SIGKILLed launcher leaves them for review and figures, and a finished run's steps.bin
    equals its trace.npz."""
    from rangeswarm.runs.trace import load_run
    from rangeswarm.spec.scenario import load

    path, out = tmp_path / "paper.toml", tmp_path / "run"
    path.write_text(to_toml(load("paper")))  # 400 steps at speed 1: 40 s
    launcher = subprocess.Popen([*SWARM, "run", str(path), "--out", str(out), "--quiet",
                                 "--no-record", "--clock", "realtime"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while steps_on_disk(out) < 15:
        assert time.monotonic() < deadline and launcher.poll() is None
        time.sleep(0.1)
    children = psutil.Process(launcher.pid).children(recursive=True)
    launcher.kill()
    launcher.wait(15)
    _, alive = psutil.wait_procs(children, timeout=20)  # agents wait 10 s for a channel
    assert not alive, f"left running: {alive}"
    assert not (out / "trace.npz").exists()
    on_disk = recover(out)
    assert 15 <= on_disk.steps < 400
    review = subprocess.run([*SWARM, "review", str(out), "--json"], capture_output=True,
                            text=True, timeout=60)
    assert review.returncode == 0, review.stderr
    assert json.loads(review.stdout)["steps"] == on_disk.steps
    figures = subprocess.run([*SWARM, "figures", str(out)], capture_output=True, text=True,
                             timeout=120)
    assert figures.returncode == 0, figures.stderr

    done = tmp_path / "done"
    from rangeswarm.channel.emulator import emulate
    from rangeswarm.runs.compare import compare_traces

    emulate(replace(load("paper"), steps=80), done, clock="realtime", speed=10.0)
    assert compare_traces(recover(done), load_run(done), atol=0.0) == []
