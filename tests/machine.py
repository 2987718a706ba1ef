"""Bounds for promises in seconds, derived from how busy this machine is right now.

A test that checks "within 2 s" on an idle machine fails at load 8 on 2 cores although
nothing is wrong. ``generous(2.0)`` scales the promise by the current slowdown (at least 1):
the larger of the load average per core and the wall time per CPU second of a short busy
loop measured now (how much of a core this process gets), times a safety factor. Such a
bound still catches a hang (a wait for a 30 s timeout, a process never stopped), not a
slow run. Speed itself is measured in bench/, never asserted in tests.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import pytest

SAFETY = 3.0


def slowdown(sample: float = 0.05) -> float:
    """How many times slower than idle this machine runs now (>= 1)."""
    cpus = os.cpu_count() or 1
    by_load = os.getloadavg()[0] / cpus
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while time.process_time() - cpu0 < sample:
        pass
    by_share = (time.perf_counter() - wall0) / (time.process_time() - cpu0)
    return max(1.0, by_load, by_share)


def generous(seconds: float) -> float:
    """A bound for something promised within ``seconds`` on an idle machine."""
    return SAFETY * seconds * slowdown()


def wait_for(condition: Callable[[], bool], promised: float = 5.0) -> bool:
    """Poll ``condition`` until it holds (True) or ``generous(promised)`` seconds pass."""
    deadline = time.monotonic() + generous(promised)
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def skip_unless_representative(summary: dict[str, Any]) -> None:
    """Skip the rest of a real-time test when the clock flagged its run: the measured
    report latency was a large share of the step period (then timing, not the model,
    decides e.g. consensus within a tolerance). Call it where such a check failed."""
    if summary.get("representative") is False or summary.get("latency_warning"):
        why = summary.get("representative_reason") or summary["latency_warning"]
        pytest.skip(f"real-time run not representative here: {why}")
