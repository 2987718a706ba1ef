"""Shared helpers of the viz tests: a simulated run, a loopback Zenoh router, the viz process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import zenoh
from machine import generous

from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import Trace, save_run
from rangeswarm.spec.scenario import Scenario, load
from rangeswarm.study.generate import random_scenario
from rangeswarm.viz.sinks import free_port

ROOT = Path(__file__).resolve().parents[1]


def paper_run(out: Path, steps: int | None = None) -> Trace:
    """The paper's scenario simulated (optionally fewer steps) and saved in ``out``."""
    scenario = load("paper")
    if steps is not None:
        from dataclasses import replace
        scenario = replace(scenario, steps=steps)
    trace = simulate(scenario)
    save_run(trace, out, {"engine": "simulator"})
    return trace


def intermittent_scenario(agents: int = 6, steps: int = 80) -> Scenario:
    """A random team with random send intervals: silent agents, NaN ranges."""
    return random_scenario(agents=agents, seed=3, schedule="random:1-4", policy="lemma",
                           steps=steps)


def assert_same_trace(got: Trace, want: Trace, steps: int | None = None) -> None:
    """``got`` equals the first ``steps`` steps of ``want`` exactly (NaN where silent)."""
    k = want.steps if steps is None else steps
    assert got.steps == k
    np.testing.assert_array_equal(got.positions, want.positions[: k + 1])
    np.testing.assert_array_equal(got.controls, want.controls[:k])
    np.testing.assert_array_equal(got.ranges, want.ranges[:k])  # NaNs compare equal here
    np.testing.assert_array_equal(got.energy, want.energy[:k])
    np.testing.assert_array_equal(got.sent, want.sent[:k])
    np.testing.assert_array_equal(got.delivered, want.delivered[:k])
    np.testing.assert_array_equal(got.lost, want.lost[:k])
    np.testing.assert_array_equal(got.dropped, want.dropped[:k])


def env() -> dict[str, str]:
    return os.environ | {"PYTHONPATH": str(ROOT)}


@contextmanager
def router() -> Iterator[tuple[zenoh.Session, str]]:
    """A Zenoh router session on a free loopback port, and its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as session:
        yield session, endpoint


def start_viz(endpoint: str, run: str, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "rangeswarm.viz", "--connect", endpoint, "--run", run, *args],
        cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )


def wait_ready(session: zenoh.Session, run: str, proc: subprocess.Popen[bytes],
               timeout: float = 10.0) -> None:
    """Until the viz process declares its liveliness token (``timeout`` s on an idle
    machine, scaled by the load here: it imports rerun and zenoh first)."""
    deadline = time.monotonic() + generous(timeout)
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        replies = list(session.liveliness().get(f"swarm/{run}/ready/viz", timeout=1.0))
        if any(r.ok is not None for r in replies):
            return
        time.sleep(0.1)
    raise TimeoutError("the viz process never declared its token")
