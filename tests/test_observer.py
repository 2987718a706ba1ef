"""The observer hook: started before the clock, waited for (ready token), then its exit."""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from channel import EmulationError, emulate
from channel.emulator import Timeouts
from rangeswarm.scenario import PAPER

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
    never_ready = [sys.executable, "-c", "import time; time.sleep(60)"]
    t0 = time.monotonic()
    with pytest.raises(EmulationError, match=r"not ready after 3 s: .*ready/viz"):
        emulate(replace(PAPER, steps=20), tmp_path / "run", observer=[],
                observer_cmd=never_ready, timeouts=Timeouts(ready=3))
    assert time.monotonic() - t0 < 10


def test_observer_that_crashes_is_reported(tmp_path: Path) -> None:
    crash = [sys.executable, "-c", "import sys; sys.exit('viz: no display')"]
    with pytest.raises(EmulationError, match=r"observer .*exited with code 1"):
        emulate(replace(PAPER, steps=20), tmp_path / "run", observer=[], observer_cmd=crash)
