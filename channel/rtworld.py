"""The channel's truth under the real-time clock, without Zenoh (docs/emulator.md).

``RtWorld.on_report`` takes one agent's report of its own step k as it arrives: the
reported position becomes that agent's latest true position, and a transmission is
delivered to every j != i whose latest known position lies within d_i (inclusive, the
distance as ``hypot``), charged epsilon d_i^alpha and acknowledged. Lost edges: agents
reached at i's previous transmission and not now. Arrays are indexed by each agent's own
step, so they have the shapes of a lockstep Trace; latencies are kept per report.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rangeswarm.laws import delivery, pairwise_distances, transmit_energy
from rangeswarm.rtwire import RtAck, RtMessage, RtReport
from rangeswarm.scenario import Scenario
from rangeswarm.trace import Trace


class RtWorld:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        n, K = scenario.n, scenario.steps
        self.n, self.K = n, K
        self.latest = np.array([a.position for a in scenario.agents], dtype=np.float64)
        self.positions = np.full((K + 1, n, 2), np.nan)
        self.positions[0] = self.latest
        self.controls = np.zeros((K, n, 2))
        self.sent = np.zeros((K, n), dtype=np.bool_)
        self.ranges = np.full((K, n), np.nan)
        self.energy = np.zeros((K, n))
        self.delivered = np.zeros((K, n, n), dtype=np.bool_)
        self.lost = np.zeros((K, n), dtype=np.int64)
        self.send_time = np.full((K + 1, n), np.nan)  # agent's stamp, s since the epoch
        self.latency = np.full((K + 1, n), np.nan)  # arrival - send stamp, s
        self.last_k = np.full(n, -1, dtype=np.int64)
        self.prev_reach: list[np.ndarray | None] = [None] * n
        self.ignored = 0  # stale or duplicate reports
        self.skipped = 0  # own steps never reported (a report overtaken or lost)

    @property
    def final(self) -> bool:
        return bool((self.last_k >= self.K).all())

    def on_report(self, rep: RtReport, arrival: float, t0: float
                  ) -> list[tuple[int, RtMessage | RtAck]]:
        """Record the report; return what to publish: (agent, message) pairs."""
        i, k = rep.agent, rep.k
        if k <= self.last_k[i]:
            self.ignored += 1
            return []
        self.skipped += int(k - self.last_k[i] - 1)
        self.last_k[i] = k
        self.latest[i] = rep.position
        self.positions[k, i] = rep.position
        if rep.control is not None and k > 0:
            self.controls[k - 1, i] = rep.control
        self.send_time[k, i] = rep.t - t0
        self.latency[k, i] = arrival - rep.t
        if rep.range is None or k >= self.K:
            return []
        d = rep.range
        only = np.arange(self.latest.shape[0]) == i
        distances = pairwise_distances(self.latest)  # the shared laws, on the latest positions
        reach = delivery(distances, np.where(only, d, 0.0), only)[i]
        dist = distances[i]
        e = self.scenario.energy
        self.sent[k, i] = True
        self.ranges[k, i] = d
        self.energy[k, i] = transmit_energy(np.array(d), np.array(True), e.epsilon, e.alpha)
        self.delivered[k, i] = reach
        prev = self.prev_reach[i]
        if prev is not None:
            self.lost[k, i] = int((prev & ~reach).sum())
        self.prev_reach[i] = reach
        to = np.flatnonzero(reach)
        msg = RtMessage(i, k, rep.position, rep.next_k)
        return [(int(j), msg) for j in to] + [(i, RtAck(k, to, dist[to]))]

    @property
    def completed(self) -> int:
        """Own steps every agent has completed (the trace's K when partial)."""
        return int(max(0, min(self.K, int(self.last_k.min()))))

    def trace(self) -> Trace:
        s = self.completed
        return Trace(self.scenario, self.positions[:s + 1].copy(), self.controls[:s].copy(),
                     self.sent[:s].copy(), self.ranges[:s].copy(), self.energy[:s].copy(),
                     self.delivered[:s].copy(), self.lost[:s].copy())

    def extra_arrays(self) -> dict[str, np.ndarray]:
        s = self.completed
        return {"send_time": self.send_time[:s + 1].copy(), "latency": self.latency[:s + 1].copy()}

    def latency_summary(self) -> dict[str, Any]:
        """Percentiles (ms) of the report latency, of all reports and of transmissions."""
        def pct(x: np.ndarray) -> dict[str, Any]:
            x = x[np.isfinite(x)] * 1e3
            if not x.size:
                return {"count": 0}
            p50, p90, p99 = np.percentile(x, [50, 90, 99])
            return {"count": int(x.size), "p50": float(p50), "p90": float(p90),
                    "p99": float(p99), "max": float(x.max()), "mean": float(x.mean())}
        sent = np.zeros_like(self.latency, dtype=np.bool_)
        sent[:self.K] = self.sent
        return {"latency_ms": pct(self.latency),
                "transmission_latency_ms": pct(self.latency[sent])}
