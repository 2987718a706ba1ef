"""The model of what the real-time clock allows (docs/policies.md, section 8), as pure laws.

Agent j's own step m is *due* at ``t0 + m T (1 + D_j)`` model seconds (``D_j`` its declared
drift, ``agents[j].drift``); its report of step m reaches the channel within ``[due, due +
L]`` (L the scenario's ``[realtime] latency``), reports of one agent arrive in order and none
is lost, and every agent moves at most gamma T per own step. Under these assumptions, between
the channel's handling of two transmissions of agent i (own steps k and k + delta), the
channel's latest step of any other agent j advances by at most ``window_steps`` own steps of
j. ``safe_rt`` (rangeswarm.policies) and the channel's accounting (channel.rtassume) use this
one function. The simulator and the lockstep clock are the case L = 0, D = 0.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.laws import FloatArray, IntArray

ROUND_UP = 1e-12  # relative, see window_steps


def window_steps(delta: IntArray | int, drift_i: FloatArray | float,
                 drift_j: FloatArray | float, latency: FloatArray | float,
                 T: FloatArray | float) -> IntArray:
    """Upper bound on the own steps of j that the channel's latest position of j advances by
    between i's transmissions at its own steps k and k + delta (broadcasting arrays).

    ``floor(c) + 1`` with ``c = delta (1 + D_i) / (1 + D_j) + 2 L / (T (1 + D_j))``: the
    reports of j due before ``due_i(k) - L`` are in when i's step-k report arrives (at or
    after ``due_i(k)``), and none due after ``due_i(k + delta) + L`` is in when i's step
    k + delta report arrives (by that time at the latest). Proof: docs/policies.md, F8.
    c is rounded up by a relative 1e-12 first, so that an exact integer computed one ulp
    low (``2 * (1.2 / 0.8)`` is 2.9999999999999996) still counts: found by the property
    test, the bound is exact arithmetic's or one step more."""
    d_j = 1.0 + np.asarray(drift_j, dtype=np.float64)
    c = np.asarray(delta) * ((1.0 + np.asarray(drift_i, dtype=np.float64)) / d_j) \
        + (2.0 * np.asarray(latency, dtype=np.float64)) / (np.asarray(T, dtype=np.float64) * d_j)
    out: IntArray = np.floor(c * (1.0 + ROUND_UP)).astype(np.int64) + 1
    return out


def due_time(t0: float, k: int, T: float, speed: float, drift: float) -> float:
    """Wall-clock time at which an agent's own tick k is due: the very expression of
    ``agents.realtime.tick_loop`` (period ``T / speed * (1 + drift)``)."""
    return t0 + k * (T / speed * (1.0 + drift))
