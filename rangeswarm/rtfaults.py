"""Fault laws of the real-time clock (docs/emulator.md, "Real-time clock"), pure numpy.

- Loss: the lockstep law itself (``rangeswarm.faults.dropped_deliveries``): the delivery of
  sender i's own-step-k transmission to receiver j is dropped iff
  ``dropped_deliveries(seed, k, N, loss)[i, j]``, a draw keyed by (k, i, j) only, so a seed
  drops the same deliveries whatever the order in which reports arrive, and the same ones
  as the lockstep clock would.
- Latency with jitter: each delivery i -> j of i's own step k is held by the channel for
  ``latency + jitter * U`` model seconds (the unit of T; wall seconds = that / speed), U
  uniform in [0, 1) from ``SeedSequence(seed, spawn_key=(DELAY_STREAM, i, k))`` (one draw
  per receiver j, indexed by j).
"""

from __future__ import annotations

import numpy as np

from rangeswarm.laws import FloatArray
from rangeswarm.scenario import Faults, Scenario, ScenarioError

DELAY_STREAM = 2**32 + 2  # spawn-key word of the delay stream (loss: 2**32 + 1)


def delivery_delays(seed: int, sender: int, k: int, n: int, latency: float,
                    jitter: float) -> FloatArray:
    """Model-time delay (s) of each delivery of ``sender``'s own-step-k transmission: (N,)
    indexed by receiver, each in [latency, latency + jitter)."""
    if jitter <= 0.0:
        return np.full(n, latency)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(DELAY_STREAM, sender,
                                                                       k)))
    out: FloatArray = latency + jitter * rng.random(n)
    return out


def realtime_only(faults: Faults) -> list[str]:
    """The real-time-only fault keys that ``faults`` sets (the lockstep clock and the
    simulator have no notion of them and refuse them)."""
    keys = [k for k in ("latency", "jitter") if getattr(faults, k) > 0.0]
    return keys + (["channel_restart"] if faults.channel_restarts else [])


def require_lockstep(scenario: Scenario, engine: str) -> None:
    """Raise ScenarioError if ``scenario`` sets a fault that only the real-time clock has."""
    keys = realtime_only(scenario.faults)
    if keys:
        raise ScenarioError(f"faults.{keys[0]}: {engine} has no notion of it (a real-time "
                            "fault: use swarm run --clock realtime)")
