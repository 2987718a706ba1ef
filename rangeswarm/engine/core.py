"""The channel's core, the same under both clocks (docs/semantics.md §2, §4 and §6): the
judge of transmissions and the settled step rows it yields.

``Judge.judge`` takes the transmissions of one step on the positions the channel knows:
lockstep passes a whole round (every sender of step k on the true positions r[k]),
real time one report on arrival (one sender of its own step k on the latest reported
positions). Either way it applies the same laws: who is within range
(``spatial.sparse_delivery``, or ``spatial.one_sender`` for a single sender: the same
pairs and bits), who is up, the loss fault's drops (the lockstep law keyed by step k,
sender and receiver, so the order in which reports arrive does not matter), the energy
epsilon d^alpha, and the lost edges against each sender's previous reach, kept sparse.
Pure numpy, no Zenoh, no clock. ``Transmissions`` and ``StepRow`` are a settled step as
both clocks hand it on (to the step log, the telemetry and the trace).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rangeswarm.model.faults import dropped_deliveries
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray, transmit_energy
from rangeswarm.model.spatial import (
    Deliveries,
    lost_edges,
    one_sender,
    sender_block,
    sparse_delivery,
)
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.bundle import encode_delivery_bundles
from rangeswarm.wire.messages import Delivery, encode_sparse_deliveries
from rangeswarm.wire.telemetry import StepRecord

LOSS_ROWS = 32  # steps whose loss decisions are kept (real-time senders are a few apart)


@dataclass(frozen=True)
class Verdict:
    """What happened to one step's transmissions."""

    in_range: Deliveries  # every up receiver within range (lost edges count these)
    pairs: Deliveries  # what was delivered: ``in_range`` less the loss fault's drops
    dropped: IntArray | None  # (N,) deliveries of each sender dropped (None: no loss)
    drops: BoolArray | None  # (len(in_range),) which pairs of ``in_range`` were dropped
    energy: FloatArray  # (N,) charged
    lost: IntArray  # (N,) edges each sender lost against its previous reach


class Judge:
    """Delivery, loss, energy and lost edges of a run, under either clock."""

    def __init__(self, scenario: Scenario) -> None:
        self.n = scenario.n
        self.seed, self.loss = scenario.seed, scenario.faults.loss
        # per-agent parameter arrays, as the simulator passes them (bitwise equal energy)
        self.epsilon = np.full(self.n, scenario.energy.epsilon)
        self.alpha = np.full(self.n, scenario.energy.alpha)
        self._reached = np.zeros(0, dtype=np.int64)  # sorted keys i * N + j, last reach of i
        self._loss_rows: OrderedDict[int, BoolArray] = OrderedDict()

    def judge(self, k: int, positions: FloatArray, sent: BoolArray, ranges: FloatArray,
              up: BoolArray) -> Verdict:
        """Step k's transmissions: ``sent`` (N,) who transmits (only agents that are up),
        ``ranges`` (N,) with which (ignored where silent), on ``positions`` (N, 2); a
        receiver that is down hears nothing. Updates each sender's reach."""
        rng = np.where(sent, ranges, 0.0)
        senders = np.flatnonzero(sent)
        if senders.size == 1:
            i = int(senders[0])
            j, dist = one_sender(positions, i, float(rng[i]))
            in_range = Deliveries(np.full(j.size, i, dtype=np.int64), j, dist, self.n)
        else:
            in_range = sparse_delivery(positions, rng, sent)
        if not up.all():
            in_range = subset(in_range, up[in_range.receiver])
        pairs, dropped, drops = in_range, None, None
        if self.loss > 0.0:
            drops = self._drops(k)[in_range.sender, in_range.receiver]
            pairs = subset(in_range, ~drops)
            dropped = np.bincount(in_range.sender[drops], minlength=self.n).astype(np.int64)
        energy = transmit_energy(rng, sent, self.epsilon, self.alpha)
        lost, self._reached = lost_edges(self._reached, in_range, sent)  # geometric
        return Verdict(in_range, pairs, dropped, drops, energy, lost)

    def reach(self, i: int) -> IntArray:
        """The receivers (sorted, up and in range) of i's latest judged transmission."""
        a, b = sender_block(self._reached, i, self.n)
        out: IntArray = self._reached[a:b] - i * self.n
        return out

    def _drops(self, k: int) -> BoolArray:
        """The loss law's decisions of step k, (N, N) [sender, receiver], computed once."""
        rows = self._loss_rows
        if k in rows:
            rows.move_to_end(k)
        else:
            rows[k] = dropped_deliveries(self.seed, k, self.n, self.loss)
            if len(rows) > LOSS_ROWS:
                rows.popitem(last=False)
        return rows[k]


@dataclass(frozen=True)
class Transmissions:
    """What happened on the air at step k, for every agent at once."""

    k: int
    positions: FloatArray  # (N, 2) r[k]
    sent: BoolArray  # (N,)
    ranges: FloatArray  # (N,) range transmitted with, NaN where silent
    next_k: IntArray  # (N,) next transmission step of each sender
    pairs: Deliveries  # who heard whom at k (sender, receiver, true distance), sparse
    energy: FloatArray  # (N,) charged at k
    lost: IntArray  # (N,) edges i lost at its step-k transmission
    dropped: IntArray | None = None  # (N,) deliveries of i dropped by a loss fault
    up: BoolArray | None = None  # (N,) who is up at k (None: everyone)

    @property
    def heard(self) -> BoolArray:
        """(N, N) [i, j]: j received i's step-k transmission (built on demand)."""
        return self.pairs.dense()

    def wire(self, receivers: IntArray | None = None) -> list[bytes]:
        """The per-agent delivery messages of ``receivers`` (default: every agent), encoded
        (vectorized; equal to delivery_for)."""
        p = self.pairs
        return encode_sparse_deliveries(self.k, p.sender, p.receiver, p.distance,
                                        self.positions, self.next_k, self.sent, receivers)

    def bundles(self, groups: Sequence[IntArray]) -> list[bytes]:
        """One encoded DeliveryBundle per group of receivers (rangeswarm.wire.bundle)."""
        p = self.pairs
        return encode_delivery_bundles(self.k, p.sender, p.receiver, p.distance,
                                       self.positions, self.next_k, self.sent, groups)

    def delivery_for(self, j: int) -> Delivery:
        """Agent j's delivery message: the messages it received, and its ack if it sent."""
        p = self.pairs
        senders = p.sender[p.receiver == j]  # increasing: pairs are sorted by sender
        acked = distance = None
        if self.sent[j]:
            a, b = np.searchsorted(p.sender, [j, j + 1])
            acked, distance = p.receiver[a:b], p.distance[a:b]
        return Delivery(self.k, senders, self.positions[senders], self.next_k[senders],
                        acked, distance)


@dataclass(frozen=True)
class StepRow:
    """One completed step k: everything the trace records about it."""

    air: Transmissions
    controls: FloatArray  # (N, 2) u[k]
    next_positions: FloatArray  # (N, 2) r[k+1]

    def telemetry(self, T: float) -> StepRecord:
        """The step's telemetry record for viewers and recorders (either clock)."""
        a = self.air
        return StepRecord(k=a.k, T=T, positions=a.positions, next_positions=self.next_positions,
                          controls=self.controls, sent=a.sent, ranges=a.ranges,
                          energy=a.energy, delivered=a.heard, lost=a.lost, dropped=a.dropped,
                          up=a.up)


def subset(pairs: Deliveries, keep: BoolArray) -> Deliveries:
    """The pairs where ``keep`` holds (order kept: still by sender, then receiver)."""
    return Deliveries(pairs.sender[keep], pairs.receiver[keep], pairs.distance[keep], pairs.n)
