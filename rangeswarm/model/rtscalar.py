"""The real-time row forms of ``safe_rt`` and ``safe_ann``: plain floats, no numpy.

A real-time agent plans one row per transmission; these repeat, operation for operation,
``policies._realtime`` on that row (with ``timing.window_steps``, ``window_steps_seen``
and ``announce.moves`` as scalar twins), so that the range is bitwise the numpy row's,
by the rules of ``rangeswarm.model.scalar``. Without the real-time fields (``plan.rt``
None: the lockstep clock) each is ``scalar.safe``, as its array form is ``safe``.
tests/test_rtscalar.py checks them against the array forms on generated rows and on
whole real-time runs.
"""

from __future__ import annotations

import math

from rangeswarm.model.announce import HORIZON
from rangeswarm.model.laws import SAFE_SLACK
from rangeswarm.model.scalar import RowPlan, RtRow, _max, _min, norm, safe
from rangeswarm.model.timing import ROUND_UP

_NEG = float("-inf")


def window_steps(delta: int, drift_i: float, drift_j: float, latency: float, T: float) -> int:
    """``timing.window_steps`` of one pair."""
    d_j = 1.0 + drift_j
    c = delta * ((1.0 + drift_i) / d_j) + (2.0 * latency) / (T * d_j)
    return math.floor(c * (1.0 + ROUND_UP)) + 1


def window_steps_seen(step: float, delta: int, drift_i: float, drift_j: float, latency: float,
                      T: float, seen: int, phase_j: float = 0.0) -> int:
    """``timing.window_steps_seen`` of one pair."""
    w = window_steps(delta, drift_i, drift_j, latency, T)
    if seen < 0:
        return w
    d_j = 1.0 + drift_j
    last = (step + delta) * ((1.0 + drift_i) / d_j) + latency / (T * d_j)
    return min(max(math.floor(last * (1.0 + ROUND_UP) - phase_j) - seen, 0), w)


def moves(w: int, bound: float, gamma: float, T: float, after: int = 0) -> float:
    """``announce.moves`` of one agent."""
    covered = min(w, HORIZON - after)
    return (covered * bound + (w - covered) * gamma) * T


def safe_rt(plan: RowPlan) -> float:
    """``policies.safe_rt`` of one row."""
    return safe(plan) if plan.rt is None else _realtime(plan, plan.rt, False)


def safe_ann(plan: RowPlan) -> float:
    """``policies.safe_ann`` of one row."""
    return safe(plan) if plan.rt is None else _realtime(plan, plan.rt, True)


def _realtime(plan: RowPlan, rt: RtRow, announced: bool) -> float:
    """``policies._realtime`` of one row, term for term (see it for the argument)."""
    n, T, gamma, delta = plan.n, plan.T, plan.gamma, plan.delta
    L, own, team, age = rt.latency, rt.drift, rt.team_drift, rt.ack_age
    step = gamma * T
    at = rt.step if rt.phase is None else rt.step + rt.phase  # k + P_i
    phases = rt.team_phase if rt.team_phase is not None else [0.0] * n
    w = [window_steps_seen(at, delta, own, team[j], L, T, rt.seen_step[j], phases[j])
         for j in range(n)]
    bounds = rt.team_bound if rt.team_bound is not None else [gamma] * n
    if announced:
        rest = moves(delta - 1, gamma if rt.announced is None else rt.announced, gamma, T,
                     after=1)
    else:
        rest = (delta - 1) * gamma * T
    ux, uy = plan.control
    own_move = T * norm(ux, uy) + rest
    a = [rt.range + own_move + w[j] * step for j in range(n)]
    x, y = plan.position
    ax, ay = rt.ack_position
    since = norm(x + T * ux - ax, y + T * uy - ay)
    by_ack = tracked = _NEG
    for j, dist in zip(plan.reached, plan.distance, strict=True):
        move_j = moves(w[j], bounds[j], gamma, T) if announced else w[j] * step
        by_ack = _max(by_ack, dist + own_move + move_j)
        w_old = window_steps(delta + age, own, team[j], L, T)
        if announced:
            b = dist + since + rest + moves(w_old, bounds[j], gamma, T)
        else:
            b = dist + since + ((delta - 1) + w_old) * step
        tracked = _max(tracked, _min(a[j], b))
    if age == 0:
        bound = by_ack if plan.reached else 0.0
    elif age > 0 and len(plan.reached) == n - 1:  # the latest ack reached everyone
        bound = tracked
    else:
        bound = _NEG
        for v in a:
            bound = _max(bound, v)
    scale = 1.0 + _max(abs(x), abs(y)) + bound
    return bound + SAFE_SLACK * scale
