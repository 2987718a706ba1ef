"""What the channel counts of the real-time model's assumptions (docs/policies.md, section 8).

``RtAssumptions`` sees every report as it arrives and every transmission as the world judges
it, without Zenoh. Per report of agent j's own step m (wall clock, ``due`` the tick's due time
``t0 + m (T / speed) (1 + D_j)`` with the *declared* drift ``agents[j].drift``): ``late``
when it arrived more than L / speed after its due time (of which ``clock_behind`` when the
agent's own stamp was already that late: its clock or timer, not the link), ``early`` when
it arrived before its due time (a clock ahead of its declared drift), ``skipped`` when it
never arrived (a later one did), ``stale`` when it came after a later one,
``broken_announcements`` when the agent moved farther since its previous report than the
speed bounds it announced allow (docs/policies.md, section 8.7). Per transmission of
i at own step k' after one at k, for each receiver j of the one at k: ``window_exceeded`` when
the channel's latest step of j advanced by more than ``window_steps`` (the bound the proof
derives from those assumptions). Each lost edge is put in the first class that fits:
``fault`` (an injected fault: its delivery at k dropped, i or j down in between), then
``assumption`` (the window exceeded, i's planned transmission at k' never judged, or a
counted violation among the reports the proof reads: i's of own steps k..k', j's of the
steps its latest position advanced through), else ``law`` (nothing the model excludes
happened: the range policy lost it). An ``assumption``
loss without any counted report violation of i at k..k' or of j in the window would refute
the derivation: it is counted in ``lost_without_violation`` (0 in every test).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from rangeswarm.model import announce
from rangeswarm.model.laws import BoolArray
from rangeswarm.model.timing import due_time, window_steps
from rangeswarm.spec.scenario import Scenario

KINDS = ("late_reports", "clock_behind", "early_reports", "skipped_reports", "stale_reports",
         "broken_announcements")
LISTED = 100  # lost edges listed one by one in summary.json


def percentiles_ms(x: np.ndarray) -> dict[str, Any]:
    """count, p50, p90, p99, max, mean of the finite values of ``x`` (seconds), in ms."""
    x = x[np.isfinite(x)] * 1e3
    if not x.size:
        return {"count": 0}
    p50, p90, p99 = np.percentile(x, [50, 90, 99])
    return {"count": int(x.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(x.max()), "mean": float(x.mean())}


class RtAssumptions:
    def __init__(self, scenario: Scenario, speed: float) -> None:
        n, K = scenario.n, scenario.steps
        self.n, self.T, self.speed = n, scenario.T, speed
        self.L = scenario.latency_bound  # model seconds
        self.drift = np.array([a.drift for a in scenario.agents], dtype=np.float64)
        self.phase = [a.phase for a in scenario.agents]
        self.violated = np.zeros((K + 1, n), dtype=np.bool_)  # [m, j]: report m of j broke one
        self.lateness = np.full((K + 1, n), np.nan)  # arrival - due, s
        self.tick_lag = np.full((K + 1, n), np.nan)  # the agent's stamp - due, s
        self.counts = dict.fromkeys(KINDS, 0)
        self.seen = np.zeros((n, n), dtype=np.int64)  # [i, j]: j's latest step at i's last tx
        self.prev_k = np.full(n, -1, dtype=np.int64)  # own step of i's last transmission
        self.prev_next = np.full(n, -1, dtype=np.int64)  # the next step it announced
        self.window_exceeded = 0
        self.lost = {"fault": 0, "assumption": 0, "law": 0}
        self.lost_without_violation = 0
        self.listed: list[dict[str, Any]] = []
        self.gamma = scenario.gamma
        self.bounds = np.full((K + 1, n), np.nan)  # [m, j]: the bound j announced at m

    def moved(self, i: int, last: int, k: int, before: np.ndarray, after: np.ndarray,
              bound: float | None) -> None:
        """i's fresh report of own step k moved it from ``before`` (its latest position, of
        own step ``last``) to ``after``: a move longer than its announcements of the
        steps last..k-1 allow (``announce.allowed``) is a ``broken_announcements``
        violation of the report k. Then ``bound`` (its announcement at k) is recorded."""
        window = self.bounds[max(0, last - announce.HORIZON + 1):k, i]
        if k > last and np.isfinite(window).any():
            allowed = announce.allowed(self.bounds[:, i], last, k, self.gamma, self.T)
            gap = float(np.hypot(*(after - before)))
            scale = 1.0 + float(np.max(np.abs(before)))
            if gap > allowed * (1.0 + announce.TOLERANCE) + announce.TOLERANCE * scale:
                self.counts["broken_announcements"] += 1
                self.violated[k, i] = True
        if bound is not None:
            self.bounds[k, i] = bound

    def forget(self, i: int) -> None:
        """A fresh process of i (after a crash) is not bound by the killed one's promises."""
        self.bounds[:, i] = np.nan

    def report(self, i: int, k: int, stamp: float, arrival: float, t0: float) -> None:
        """A fresh report of i's own step k (stamped, arrived: wall clock)."""
        due = due_time(t0, k, self.T, self.speed, float(self.drift[i]), self.phase[i])
        bound = self.L / self.speed
        self.lateness[k, i], self.tick_lag[k, i] = arrival - due, stamp - due
        late, early = arrival - due > bound, arrival < due
        self.counts["late_reports"] += int(late)
        self.counts["clock_behind"] += int(stamp - due > bound)
        self.counts["early_reports"] += int(early)
        self.violated[k, i] |= late | early

    def skipped(self, i: int, first: int, stop: int) -> None:
        """Reports of i's own steps first..stop-1 never arrived (a later one did)."""
        self.counts["skipped_reports"] += max(0, stop - first)
        self.violated[first:stop, i] = True

    def stale(self, i: int, k: int) -> None:
        """A report of i's own step k arrived after a later one."""
        self.counts["stale_reports"] += 1
        self.violated[k, i] = True

    def transmitted(self, i: int, k: int, next_k: int, reach: BoolArray, prev: BoolArray | None,
                    last_k: np.ndarray, up: BoolArray, down: BoolArray,
                    dropped_at: Mapping[tuple[int, int], np.ndarray]) -> None:
        """i's own-step-k transmission was judged (``reach``); ``prev``: the reach of its
        previous one (None: first). Classifies the edges lost now; remembers the latest
        steps of the others for the next one."""
        latest = np.maximum(last_k, 0)  # before any report, the initial position = r_j[0]
        if prev is not None and self.prev_k[i] >= 0:
            k0 = int(self.prev_k[i])
            w = window_steps(k - k0, self.drift[i], self.drift, self.L, self.T)
            m1, m2 = self.seen[i], latest
            exceeded = prev & (m2 - m1 > w)
            self.window_exceeded += int(exceeded.sum())
            skipped_tx = self.prev_next[i] >= 0 and k != self.prev_next[i]
            for j in np.flatnonzero(prev & ~reach).tolist():
                self._classify(i, j, k0, k, int(m1[j]), int(m2[j]), bool(exceeded[j]),
                               skipped_tx, up, down, dropped_at)
        self.seen[i] = latest
        self.prev_k[i], self.prev_next[i] = k, next_k

    def _classify(self, i: int, j: int, k0: int, k: int, m1: int, m2: int, exceeded: bool,
                  skipped_tx: bool, up: BoolArray, down: BoolArray,
                  dropped_at: Mapping[tuple[int, int], np.ndarray]) -> None:
        relevant = bool(self.violated[k0:k + 1, i].any()
                        or self.violated[m1 + 1:m2 + 1, j].any())
        if j in dropped_at.get((k0, i), ()):
            kind, why = "fault", "its delivery at the previous transmission was dropped"
        elif down[k0:k + 1, i].any() or down[m1:m2 + 1, j].any() or not up[j]:
            kind, why = "fault", "sender or receiver down in between"
        elif exceeded or skipped_tx or relevant:
            kind = "assumption"
            why = (f"receiver advanced {m2 - m1} own steps (window exceeded)" if exceeded
                   else "the planned transmission was never judged (report lost)" if skipped_tx
                   else "a report of the sender (k..k') or of the receiver in the window "
                        "broke the model")
            if not relevant:
                self.lost_without_violation += 1
        else:
            kind, why = "law", "every assumption held: the range policy lost it"
        self.lost[kind] += 1
        if len(self.listed) < LISTED:
            self.listed.append({"step": k, "sender": i, "receiver": j, "class": kind,
                                "why": why})

    def summary(self) -> dict[str, Any]:
        """The ``realtime_model`` entry of summary.json."""
        held = not any(self.counts.values())
        return {"realtime_model": {
            "latency_bound": self.L, "latency_bound_ms": self.L / self.speed * 1e3,
            "declared_drift": self.drift.tolist(), "assumptions_held": held,
            "violations": dict(self.counts),
            "lateness_ms": percentiles_ms(self.lateness), "tick_lag_ms":
                percentiles_ms(self.tick_lag),
            "window_exceeded": self.window_exceeded, "lost_edges": dict(self.lost),
            "lost_without_violation": self.lost_without_violation, "lost": self.listed}}


VIOLATION_SHARE = 0.01  # reports that broke an assumption, beyond which a run is no model's


def advice(aligned: bool, unpacked: bool = False) -> str:
    """What makes a run that shows the machine show the model; ``aligned``: every agent of
    the run ticks at phase 0, so the whole team's reports come at once; ``unpacked``: every
    agent has a process (and a Zenoh session) of its own."""
    ways = ["a lower --speed"]
    if aligned:
        ways.append("--phases spread (the whole team ticks at one instant now)")
    if unpacked:
        ways.append("--agents-per-process (one Zenoh session per agent now)")
    return f"use {', '.join(ways)} or a quieter machine"


def representative(model: dict[str, Any], reports: int, latency: str | None,
                   aligned: bool = False, unpacked: bool = False) -> tuple[bool, str | None]:
    """Whether a run's numbers show the real-time model rather than this machine, and why
    not: more than VIOLATION_SHARE of its ``reports`` broke an assumption (late, early,
    skipped or stale: ``model`` is summary.json's ``realtime_model``), or its report
    latency swamps the period (``latency``: rtworld.latency_warning's text, or None);
    ``aligned``, ``unpacked``: see ``advice``."""
    v = model["violations"]
    broken = sum(v[k] for k in ("late_reports", "early_reports", "skipped_reports",
                                "stale_reports"))
    if reports and broken / reports > VIOLATION_SHARE:
        kinds = ", ".join(f"{k.removesuffix('_reports')} {n}" for k, n in v.items()
                          if n and k != "clock_behind")
        return False, (f"the real-time model's assumptions broke on {broken / reports:.1%} of "
                       f"the reports ({broken} of {reports}: {kinds}; more than "
                       f"{VIOLATION_SHARE:.0%}): its numbers show this machine, not the "
                       f"model; {advice(aligned, unpacked)}")
    return latency is None, latency


def model_line(model: dict[str, Any]) -> str:
    """One line for ``swarm run --clock realtime``: the bound, the violations, the losses."""
    v = {k: n for k, n in model["violations"].items() if n}
    held = "every assumption held" if model["assumptions_held"] else \
        "violations: " + ", ".join(f"{k} {n}" for k, n in v.items())
    lost = model["lost_edges"]
    return (f"real-time model (L = {model['latency_bound']:g} model s = "
            f"{model['latency_bound_ms']:.3g} ms): {held}; lost edges: fault {lost['fault']}, "
            f"assumption {lost['assumption']}, law {lost['law']}")
