"""The channel's truth under the real-time clock, without Zenoh (docs/emulator.md).

``RtWorld.on_report`` takes one agent's report of its own step k as it arrives: the
reported position becomes that agent's latest true position, and its transmission goes
to the one judge of both clocks (rangeswarm.engine.core) on the latest positions: it is
delivered to every j != i that is up and within d_i (inclusive, the distance as
``hypot``), charged epsilon d_i^alpha and acknowledged; lost edges are the agents reached
at i's previous transmission and not now (geometric, as in lockstep). Faults
(rangeswarm.model.faults): a seeded loss drops deliveries (still paid, not acked,
counted in ``dropped``); a seeded delay holds each delivery (``Outgoing.delay``, model
seconds) and the ack until its last delivery; a crashed agent is down (silent,
deaf, still) until a fresh process of it reports again. Arrays are indexed by each agent's
own step, so they have the shapes of a lockstep Trace; latencies are kept per report and
per delivery. Nothing is N x N: a report costs O(N) (the judge's one-sender path), and who
heard whom, the dropped deliveries and the delivery latencies are kept sparse, per
delivery (the dense (K, N, N) views are built only when asked for). ``assume``
(rangeswarm.engine.rtassume) counts what breaks the real-time model's assumptions and
classifies every lost edge.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from rangeswarm.engine.core import Judge, StepRow, Transmissions
from rangeswarm.engine.rtassume import RtAssumptions, advice, percentiles_ms
from rangeswarm.model.faults import delivery_delays
from rangeswarm.model.laws import BoolArray
from rangeswarm.model.spatial import Deliveries
from rangeswarm.runs.trace import Trace
from rangeswarm.runs.tracefile import SparseDelivered
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.realtime import RtAck, RtMessage, RtReport


class Outgoing(NamedTuple):
    """A message to publish to agent ``to`` after ``delay`` model seconds: a delivery of
    ``sender``'s own-step-``k`` transmission, or its ack (``to == sender``). (A named tuple:
    several are made per report, and a frozen dataclass costs three times as much.)"""

    to: int
    message: RtMessage | RtAck
    delay: float
    sender: int
    k: int


class RtWorld:
    def __init__(self, scenario: Scenario, speed: float = 1.0) -> None:
        self.scenario = scenario
        self.assume = RtAssumptions(scenario, speed)
        n, K = scenario.n, scenario.steps
        self.n, self.K = n, K
        self.latest = np.array([a.position for a in scenario.agents], dtype=np.float64)
        self.positions = np.full((K + 1, n, 2), np.nan)
        self.positions[0] = self.latest
        self.controls = np.zeros((K, n, 2))
        self.sent = np.zeros((K, n), dtype=np.bool_)
        self.ranges = np.full((K, n), np.nan)
        self.energy = np.zeros((K, n))
        self._heard: list[list[np.ndarray]] = [[] for _ in range(K)]  # keys i*N+j per step
        self.lost = np.zeros((K, n), dtype=np.int64)
        self.dropped = np.zeros((K, n), dtype=np.int64)
        self.dropped_at: dict[tuple[int, int], np.ndarray] = {}  # (k, i): receivers dropped
        self.down = np.zeros((K + 1, n), dtype=np.bool_)  # own steps without a process
        # (the trace's ``up`` is its complement)
        self.send_time = np.full((K + 1, n), np.nan)  # agent's stamp, s since the epoch
        self.latency = np.full((K + 1, n), np.nan)  # arrival - send stamp, s
        # (k, i * N + j): publication of i's own-step-k delivery to j - i's stamp, s
        self.delivery_latencies: dict[tuple[int, int], float] = {}
        self.last_k = np.full(n, -1, dtype=np.int64)
        self.judge = Judge(scenario)
        self.up = np.ones(n, dtype=np.bool_)  # has a process that reports
        # set by the fault driver: down for good (no restart to come); a fresh process of
        # a crashed agent is on its way (its first report is awaited)
        self.gone = np.zeros(n, dtype=np.bool_)
        self.resuming = np.zeros(n, dtype=np.bool_)
        self.resumed_at = np.full(n, np.inf)  # wall time the fresh process was started
        self.ignored = 0  # stale or duplicate reports
        self.final_copies = 0  # copies of final reports already received
        self.skipped = np.zeros(n, dtype=np.int64)  # own steps never reported (lost)
        self.delayed = 0  # deliveries held by the latency fault
        self.t0 = 0.0
        f = scenario.faults
        self._latency, self._jitter = f.latency, f.jitter
        # announced speed bounds (docs/policies.md, section 8.7): each agent's, from its
        # latest report (gamma: none), sent with the acks once any agent announces, with
        # the own step of that report
        self.gamma = scenario.gamma
        self.bound = np.full(n, scenario.gamma)
        self.announcing = False

    @property
    def final(self) -> bool:
        return bool(((self.last_k >= self.K) | self.gone).all())

    def resume(self, i: int, since: float) -> None:
        """A fresh process of crashed agent i was started at wall time ``since``."""
        self.resuming[i], self.resumed_at[i] = True, since

    def takes(self, rep: RtReport) -> bool:
        """Whether a report is news: a later step of an agent that is up, or of the fresh
        process of a crashed one, sent after that process started (the killed process's
        reports still queued, under load seconds of them, are not its fresh successor's)."""
        i = rep.agent
        return rep.k > self.last_k[i] and bool(
            self.up[i] or (self.resuming[i] and rep.t >= self.resumed_at[i]))

    def on_report(self, rep: RtReport, arrival: float, t0: float, crash: bool = False
                  ) -> list[Outgoing]:
        """Record the report; return what to publish. ``crash``: the agent is killed right
        after this report (it carries its last control; its transmission is discarded)."""
        i, k = rep.agent, rep.k
        self.t0 = t0
        if k == self.last_k[i] == self.K:
            self.final_copies += 1  # a copy of the final report (agents.realtime repeats it)
            return []
        if not self.takes(rep):
            self.ignored += 1  # a duplicate, reordered, or from a killed process
            if k < self.last_k[i] and self.up[i]:
                self.assume.stale(i, k)
            return []
        if self.up[i]:
            self.skipped[i] += int(k - self.last_k[i] - 1)
            self.assume.skipped(i, int(self.last_k[i]) + 1, k)
        else:  # a fresh process after a crash, joining at its own step k: still meanwhile
            self.up[i], self.resuming[i] = True, False
            self.down[k:, i] = False
            self.assume.forget(i)
        self.assume.moved(i, max(0, int(self.last_k[i])), k, self.latest[i], rep.position,
                          rep.bound)
        if rep.bound is not None:
            self.announcing = True
        self.bound[i] = self.gamma if rep.bound is None else min(self.gamma, rep.bound)
        self.last_k[i] = k
        self.latest[i] = rep.position
        self.positions[k, i] = rep.position
        if rep.control is not None and k > 0 and not self.down[k - 1, i]:
            self.controls[k - 1, i] = rep.control
        self.send_time[k, i] = rep.t - t0
        self.latency[k, i] = arrival - rep.t
        self.assume.report(i, k, rep.t, arrival, t0)
        if crash:
            self.up[i] = False
            self.down[k:, i] = True
            self.positions[k + 1:, i] = rep.position
            return []
        if rep.range is None or k >= self.K:
            return []
        return self._transmit(rep, i, k)

    def _transmit(self, rep: RtReport, i: int, k: int) -> list[Outgoing]:
        assert rep.range is not None
        d = rep.range
        sent = np.zeros(self.n, dtype=np.bool_)
        sent[i] = True
        prev = self._reach_mask(self.judge.reach(i)) if self.assume.prev_k[i] >= 0 else None
        # the one judge, on the latest positions (docs/emulator.md)
        v = self.judge.judge(k, self.latest, sent, np.full(self.n, d), self.up)
        reach = self._reach_mask(v.in_range.receiver)
        self.sent[k, i] = True
        self.ranges[k, i] = d
        self.energy[k, i] = v.energy[i]
        self.lost[k, i] = v.lost[i]
        self.assume.transmitted(i, k, rep.next_k, reach, prev, self.last_k, self.up, self.down,
                                self.dropped_at)
        to, to_dist = v.pairs.receiver, v.pairs.distance
        if v.drops is not None and v.drops.any():  # a loss fault: paid, not delivered
            self.dropped[k, i] = np.count_nonzero(v.drops)
            self.dropped_at[(k, i)] = v.in_range.receiver[v.drops]
        self._heard[k].append(i * self.n + to)
        msg = RtMessage(i, k, rep.position, rep.next_k)
        ack = RtAck(k, to, to_dist, *((self.bound[to], np.maximum(self.last_k[to], 0))
                                      if self.announcing else (None, None)))
        if self._latency > 0.0 or self._jitter > 0.0:
            delay = delivery_delays(self.scenario.seed, i, k, self.n, self._latency,
                                    self._jitter)
            self.delayed += int(to.size)
            return [Outgoing(int(j), msg, float(delay[j]), i, k) for j in to] + [
                Outgoing(i, ack, float(delay[to].max()) if to.size else 0.0, i, k)]
        return [Outgoing(j, msg, 0.0, i, k) for j in to.tolist()] + [
            Outgoing(i, ack, 0.0, i, k)]

    def _reach_mask(self, receivers: np.ndarray) -> BoolArray:
        mask = np.zeros(self.n, dtype=np.bool_)
        mask[receivers] = True
        return mask

    def lose(self, i: int) -> None:
        """Agent i died unexpectedly: down for good from the own step after its last report
        (silent, deaf, still)."""
        k = int(self.last_k[i]) + 1
        self.up[i], self.gone[i], self.resuming[i] = False, True, False
        self.down[k:, i] = True
        self.positions[k:, i] = self.latest[i]

    def published(self, out: Outgoing, now: float) -> None:
        """Record the publication time of a delivery (wall clock ``now``)."""
        if out.to != out.sender:
            self.delivery_latencies[(out.k, out.sender * self.n + out.to)] = (
                now - self.t0 - self.send_time[out.k, out.sender])

    def row(self, k: int) -> StepRow:
        """Own step k as a settled step row (once every agent is past it), the form the
        lockstep world yields: for the step log and the telemetry alike (the real-time
        row has no ``next_k`` and no acked distances: zeros)."""
        i, j = np.divmod(self.heard_keys(k), self.n)
        air = Transmissions(k, self.positions[k], self.sent[k], self.ranges[k],
                            np.zeros(self.n, dtype=np.int64),
                            Deliveries(i, j, np.zeros(i.size), self.n), self.energy[k],
                            self.lost[k], self.dropped[k], ~self.down[k])
        return StepRow(air, self.controls[k], self.positions[k + 1])

    def heard_keys(self, k: int) -> np.ndarray:
        """The sorted keys i * N + j of own step k's deliveries (j received i's message)."""
        keys = self._heard[k]
        return np.sort(np.concatenate(keys)) if keys else np.zeros(0, dtype=np.int64)

    def delivered_sparse(self, steps: int | None = None) -> SparseDelivered:
        """Who heard whom over the own steps 0..steps-1 (default: all), sparse."""
        return SparseDelivered.from_steps(self.n, [self.heard_keys(k)
                                                   for k in range(self.K if steps is None
                                                                  else steps)])

    @property
    def delivered(self) -> BoolArray:
        """(K, N, N) [k, i, j]: j received i's own-step-k transmission (dense, on demand)."""
        return self.delivered_sparse().dense()

    def dropped_sparse(self, steps: int | None = None) -> SparseDelivered:
        """The deliveries the loss fault dropped, as keys i * N + j per own step."""
        per: list[list[int]] = [[] for _ in range(self.K if steps is None else steps)]
        for (k, i), js in self.dropped_at.items():
            if k < len(per):
                per[k] += (i * self.n + js).tolist()
        return SparseDelivered.from_steps(self.n, [np.sort(np.array(s, dtype=np.int64))
                                                   for s in per])

    @property
    def dropped_to(self) -> BoolArray:
        """(K, N, N) [k, i, j]: the loss fault dropped i -> j (dense, on demand)."""
        return self.dropped_sparse().dense()

    def delivery_latency(self, delivered: SparseDelivered) -> np.ndarray:
        """(D,) the latency of each delivery of ``delivered``, in its order (NaN: not
        published, e.g. held when the run ended)."""
        step = np.repeat(np.arange(delivered.counts.size), delivered.counts)
        get = self.delivery_latencies.get
        return np.array([get((int(k), int(key)), np.nan)
                         for k, key in zip(step, delivered.keys, strict=True)])

    @property
    def completed(self) -> int:
        """Own steps every live agent has completed (the trace's K when partial); an agent
        that is down counts as complete (it is still: its rows are filled)."""
        return self._min_step(self.up)

    @property
    def settled(self) -> int:
        """Like ``completed``, but an agent whose fresh process is on its way holds it at
        its crash step: its rows after the step it joins at are not known yet."""
        return self._min_step(self.up | self.resuming)

    def _min_step(self, counted: BoolArray) -> int:
        done = np.where(counted, self.last_k, self.K)
        return int(max(0, min(self.K, int(done.min()))))

    def trace(self) -> Trace:
        s = self.completed
        return Trace(self.scenario, self.positions[:s + 1].copy(), self.controls[:s].copy(),
                     self.sent[:s].copy(), self.ranges[:s].copy(), self.energy[:s].copy(),
                     self.delivered_sparse(s),  # type: ignore[arg-type]  # kept sparse
                     self.lost[:s].copy(), self.dropped[:s].copy(), ~self.down[:s])

    def extra_arrays(self) -> dict[str, np.ndarray | SparseDelivered]:
        """The arrays only the real-time clock writes (rangeswarm.runs.tracefile.EXTRAS)."""
        s = self.completed
        return {"send_time": self.send_time[:s + 1].copy(),
                "latency": self.latency[:s + 1].copy(),
                "delivery_latency": self.delivery_latency(self.delivered_sparse(s)),
                "dropped_to": self.dropped_sparse(s)}

    def latency_summary(self) -> dict[str, Any]:
        """Percentiles (ms) of the report latency (all reports, transmissions) and of the
        delivery latency (sender's stamp to the channel's publication, holds included)."""
        pct = percentiles_ms
        sent = np.zeros_like(self.latency, dtype=np.bool_)
        sent[:self.K] = self.sent
        return {"latency_ms": pct(self.latency),
                "transmission_latency_ms": pct(self.latency[sent]),
                "delivery_latency_ms": pct(np.fromiter(self.delivery_latencies.values(),
                                                       dtype=np.float64))}


# An agent acts half a period after it transmits (agents.realtime.SETTLE): a report latency
# above a quarter period leaves no time for the way back, the run then shows the machine
# more than the model.
LATENCY_SHARE = 0.25


def latency_warning(latency_ms: dict[str, Any], period_s: float,
                    aligned: bool = False, unpacked: bool = False) -> str | None:
    """Why the run is not representative of the real-time model (None if it is): the
    report latency's p90 is a large share of the step period (``aligned``,
    ``unpacked``: rtassume.advice)."""
    if not latency_ms.get("count"):
        return None
    share = latency_ms["p90"] / (1e3 * period_s)
    if share <= LATENCY_SHARE:
        return None
    return (f"report latency p90 {latency_ms['p90']:.3g} ms is {share:.0%} of the step period "
            f"{1e3 * period_s:.3g} ms (more than {LATENCY_SHARE:.0%}): the run shows this "
            f"machine's delays more than the model; {advice(aligned, unpacked)}")
