"""The observer hook: started before the clock, waited for (ready token), then its exit."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import pytest
from machine import generous

from rangeswarm.channel import EmulationError, emulate
from rangeswarm.channel.emulator import Timeouts
from rangeswarm.spec.scenario import PAPER

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
FAKE = [sys.executable, str(Path(__file__).with_name("fake_viz.py"))]


def test_observer_sees_every_step(tmp_path: Path) -> None:
    scenario = replace(PAPER, steps=60)
    got = tmp_path / "got.npz"
    t0 = time.monotonic()
    trace = emulate(scenario, tmp_path / "run", observer=["--out", str(got), "--linger", "1"],
                    observer_cmd=FAKE)
    assert time.monotonic() - t0 >= 1.0  # the launcher waited for the observer to exit
    with np.load(got) as g:
        assert bool(g["first_is_start"])
        np.testing.assert_array_equal(g["ks"], np.arange(60))
        assert int(g["end_steps"]) == 60 and str(g["reason"]) == "completed"
        np.testing.assert_array_equal(g["positions"], trace.positions[:-1])
        np.testing.assert_array_equal(g["delivered"], trace.delivered)


def test_observer_that_never_gets_ready_times_out(tmp_path: Path) -> None:
    never_ready = [sys.executable, "-c", "import time; time.sleep(3600)"]
    with pytest.raises(EmulationError, match=r"not ready after 3 s: .*ready/viz"):
        emulate(replace(PAPER, steps=20), tmp_path / "run", observer=[],
                observer_cmd=never_ready, timeouts=Timeouts(ready=3, observer_exit=3600))
    # the sleeper was stopped, not waited for: an hour's wait would hit the test's timeout


def test_observer_that_crashes_is_reported(tmp_path: Path) -> None:
    crash = [sys.executable, "-c", "import sys; sys.exit('viz: no display')"]
    with pytest.raises(EmulationError, match=r"observer .*exited with code 1"):
        emulate(replace(PAPER, steps=20), tmp_path / "run", observer=[], observer_cmd=crash)


LAUNCH = """
import sys
from dataclasses import replace
from pathlib import Path
from rangeswarm.channel import Interrupted, emulate
from rangeswarm.spec.scenario import PAPER
try:
    emulate(replace(PAPER, steps=30), Path(sys.argv[1]), observer_cmd=sys.argv[2:4],
            observer=["--out", sys.argv[4], "--linger", "60"])
except Interrupted as exc:
    sys.exit(128 + exc.signum)
"""


def test_signal_while_waiting_for_the_observer_stops_it(tmp_path: Path) -> None:
    """After the EndRecord the launcher waits for the observer; SIGINT still ends all."""
    got = tmp_path / "got.npz"
    launcher = subprocess.Popen([sys.executable, "-c", LAUNCH, str(tmp_path / "run"), *FAKE,
                                 str(got)])
    deadline = time.monotonic() + 60
    while not got.exists():
        assert time.monotonic() < deadline and launcher.poll() is None
        time.sleep(0.05)
    children = psutil.Process(launcher.pid).children(recursive=True)
    assert len(children) == 1  # the agents are gone; the observer lingers
    bound = generous(2.0)  # 2 s on an idle machine
    t0 = time.monotonic()
    launcher.send_signal(signal.SIGINT)
    assert launcher.wait(bound) == 128 + signal.SIGINT
    _, alive = psutil.wait_procs(children, timeout=max(0.0, bound - (time.monotonic() - t0)))
    assert not alive, f"the observer lingers {bound:.1f} s after SIGINT"
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["steps"] == 30
