"""The model of what the real-time clock allows (docs/policies.md, section 8), as pure laws.

Agent j's own step m is *due* at ``t0 + (m + P_j) T (1 + D_j)`` model seconds (``D_j`` its
declared drift, ``agents[j].drift``; ``P_j`` in [0, 1) its phase, ``agents[j].phase``);
its report of step m reaches the channel within ``[due, due + L]`` (L the scenario's
``[realtime] latency``), reports of one agent arrive in order and none is lost, and every
agent moves at most gamma T per own step. Under these assumptions, between the channel's
handling of two transmissions of agent i (own steps k and k + delta), the channel's latest
step of any other agent j advances by at most ``window_steps`` own steps of j (the phases
cancel out). ``safe_rt`` (rangeswarm.model.policies) and the channel's accounting
(rangeswarm.engine.rtassume) use this one function. The simulator and the lockstep clock
are the case L = 0, D = 0, P = 0.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model.laws import FloatArray, IntArray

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


def due_time(t0: float, k: int, T: float, speed: float, drift: float,
             phase: float = 0.0) -> float:
    """Wall-clock time at which an agent's own tick k is due, ``t0 + (k + phase) period``
    with the period ``T / speed * (1 + drift)``: the agents' ticks (agents.realtime) and
    the channel's checks (rangeswarm.engine.rtassume) both take it from here."""
    return t0 + (k + phase) * (T / speed * (1.0 + drift))


def window_steps_seen(step: IntArray | FloatArray, delta: IntArray, drift_i: FloatArray,
                      drift_j: FloatArray, latency: FloatArray, T: FloatArray,
                      seen: IntArray, phase_j: FloatArray | float = 0.0) -> IntArray:
    """``window_steps``, or fewer where i knows a step of j the channel had handled: ``seen``
    (>= 0) is the highest own step of j among the messages i received before it sent its
    step-``step`` report (the channel handled j's report ``seen`` before delivering it, and
    i's report after that: a causal bound, no timing). Then ``m2 - m1 <= floor(((step +
    delta) T (1 + D_i) + L) / (T (1 + D_j)) - P_j) - seen`` (docs/policies.md, F8'), with
    ``step`` the own step plus the own phase, ``k + P_i``, and ``phase_j`` P_j (both 0
    without phases)."""
    w = window_steps(delta, drift_i, drift_j, latency, T)
    d_j = 1.0 + np.asarray(drift_j, dtype=np.float64)
    last = (np.asarray(step) + np.asarray(delta)) * ((1.0 + np.asarray(drift_i)) / d_j) \
        + np.asarray(latency) / (np.asarray(T) * d_j)
    bound = np.floor(last * (1.0 + ROUND_UP) - np.asarray(phase_j)).astype(np.int64) \
        - np.asarray(seen)
    # under the model seen <= m1 <= m2 <= floor(last), so bound >= 0; a clock ahead of its
    # declared drift (an early report, counted) can make it negative: not below 0 steps
    out: IntArray = np.where(np.asarray(seen) >= 0, np.clip(bound, 0, w), w)
    return out
