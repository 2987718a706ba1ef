"""Announced motion bounds (docs/policies.md, section 8.7), as pure laws.

Under the real-time clock an agent whose policy ``announces`` (``safe_ann``) puts in the
report of each own step m a bound ``a[m]`` on its own speed over its own steps m .. m + W - 1
(W = ``HORIZON``), and keeps it: its control at own step t is clipped to
``c(t) = min(gamma, min of a[m] over the announcements m in [t - W + 1, t])``, so a larger
bound takes effect only once every smaller one still covering t has expired (W own steps
after the first). A receiver of an announcement then knows, for every w >= 0, that
``||r[m + w] - r[m]|| <= moves(w, a[m])`` (F11), and the planner its own
move (F12). ``Commitments`` is the agent's side (what it announces, how it clips);
``allowed`` is the channel's check of the reported positions against them
(rangeswarm.engine.rtassume). One place for the rule: the policy, the agent and the channel
read it from here.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model.laws import FloatArray, IntArray, saturate

HORIZON = 8  # W: own steps each announcement covers
GROWTH = 2.0  # an announcement is GROWTH times the speed the agent wanted at its last step
# the channel's tolerance (relative to the allowed move, and to 1 + |r|): far below the
# policy's rounding allowance SAFE_SLACK = 1e-10 (docs/policies.md, section 4.1), far
# above the few ulps a clipped step adds
TOLERANCE = 1e-12


def moves(w: IntArray, bound: FloatArray, gamma: FloatArray, T: FloatArray,
          after: int = 0) -> FloatArray:
    """F11: the farthest an agent that announced ``bound`` at its own step m moves in its
    w own steps m + after .. m + after + w - 1: ``T (c bound + (w - c) gamma)``, c =
    ``min(w, W - after)`` the steps the announcement covers (F12: ``after`` = 1, the
    planner's own steps after k)."""
    w = np.asarray(w)
    covered = np.minimum(w, HORIZON - after)
    out: FloatArray = (covered * np.asarray(bound) + (w - covered) * np.asarray(gamma)) \
        * np.asarray(T)
    return out


def announcement(wanted: float, gamma: float) -> float:
    """The bound to announce given the largest speed the agent wanted over its last W
    steps (its unclipped control's norm): GROWTH times it, at most gamma. It shrinks as
    the team converges; a need that grows beyond it is clipped for at most W steps."""
    return min(gamma, GROWTH * wanted)


class Commitments:
    """An agent's own announcements of the last W own steps and the clip they impose."""

    def __init__(self, gamma: float) -> None:
        self.gamma = gamma
        self.made: dict[int, float] = {}  # own step m -> a[m]
        self.wanted: dict[int, float] = {}  # own step t -> ||unclipped u[t]|| (last W)

    def announce(self, m: int) -> float:
        """The announcement of the own step m (made once, kept)."""
        a = self.made.get(m)
        if a is None:
            wanted = max(self.wanted.values()) if self.wanted else self.gamma
            a = self.made[m] = announcement(wanted, self.gamma)
            for old in [x for x in self.made if x <= m - HORIZON]:
                del self.made[old]
            for old in [x for x in self.wanted if x < m - HORIZON]:
                del self.wanted[old]
        return a

    def bound_at(self, t: int) -> float:
        """c(t): the speed bound the announcements covering own step t impose."""
        return min([self.gamma] + [a for m, a in self.made.items() if t - HORIZON < m <= t])

    def clip(self, t: int, u: FloatArray) -> FloatArray:
        """The control row u (1, 2) of own step t, clipped to c(t); remembers ||u||."""
        self.wanted[t] = float(np.hypot(u[0, 0], u[0, 1]))
        out: FloatArray = saturate(u, self.bound_at(t))
        return out


def allowed(bounds: FloatArray, first: int, stop: int, gamma: float, T: float) -> float:
    """The channel's check: the farthest move over the own steps first..stop-1 that the
    announcements it received allow (``bounds[m]``: a[m], NaN where none arrived)."""
    total = 0.0
    for t in range(first, stop):
        window = bounds[max(0, t - HORIZON + 1):t + 1]
        known = window[np.isfinite(window)]
        total += min(gamma, float(known.min())) if known.size else gamma
    return T * total
