"""The channel's model of the world (docs/semantics.md §2): true positions, who hears whom, energy.

``World`` is pure state and numpy, no zenoh: the shell feeds it one round of agent
reports at a time. Per step the one judge (``rangeswarm.engine.judge``, the real-time
clock's too) applies the shared laws to the whole round at once: delivery on the true
positions r[k], the loss fault, the energy and the lost edges on sparse reach sets; the
world keeps the energy ledger and integrates r[k+1] = r[k] + T u[k]. Nothing per step is
N x N: a step costs about O(N log N + deliveries); ``Transmissions.heard`` builds the dense
matrix only when asked for (telemetry, tests).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rangeswarm.engine.judge import Judge
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.model.spatial import Deliveries
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.bundle import encode_delivery_bundles
from rangeswarm.wire.messages import Delivery, encode_sparse_deliveries
from rangeswarm.wire.telemetry import StepRecord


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


class World:
    """The ground truth of one run: positions, the delivery rule and the energy ledger."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n = scenario.n
        self.k = 0
        self.positions = scenario.positions()
        self.judge = Judge(scenario)
        self.energy_total = np.zeros(self.n)  # the ledger: energy charged so far, per agent
        self._air: Transmissions | None = None
        # faults (rangeswarm.model.faults): who is up (the shell crashes and restarts agents)
        self.up = np.ones(self.n, dtype=np.bool_)

    def transmit(self, sent: BoolArray, ranges: FloatArray, next_k: IntArray) -> Transmissions:
        """Step k on the air: deliver every transmission on the true positions r[k].

        sent (N,), ranges (N,) the planned ranges (ignored where silent), next_k (N,).
        Agents that are down (``up`` False) neither transmit nor receive; a loss fault
        drops deliveries exactly as ``rangeswarm.engine.sim`` does (still paid, not acked).
        """
        if self._air is not None:
            raise RuntimeError(f"step {self.k}: transmit called twice")
        everyone = bool(self.up.all())
        sent = sent & self.up  # a new array, kept in the Transmissions
        v = self.judge.judge(self.k, self.positions, sent, ranges, self.up)
        self.energy_total += v.energy
        self._air = Transmissions(
            k=self.k, positions=self.positions.copy(), sent=sent,
            ranges=np.where(sent, ranges, np.nan), next_k=next_k.copy(),
            pairs=v.pairs, energy=v.energy, lost=v.lost, dropped=v.dropped,
            up=None if everyone else self.up.copy(),
        )
        return self._air

    def advance(self, controls: FloatArray) -> StepRow:
        """Close step k with every agent's control u[k]: move to r[k+1] and return the row."""
        if self._air is None:
            raise RuntimeError(f"step {self.k}: advance before transmit")
        controls = np.where(self.up[:, None], controls, 0.0)  # a down agent is still
        nxt = self.positions + self.scenario.T * controls
        row = StepRow(self._air, controls, nxt)
        self.positions = nxt
        self.k += 1
        self._air = None
        return row

