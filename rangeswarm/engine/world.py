"""The channel's model of the world (docs/semantics.md §2): true positions, who hears whom, energy.

``World`` is pure state and numpy, no zenoh: the shell feeds it one round of agent
reports at a time. Per step the one judge (``rangeswarm.engine.core``, the real-time
clock's too) applies the shared laws to the whole round at once: delivery on the true
positions r[k], the loss fault, the energy and the lost edges on sparse reach sets; the
world keeps the energy ledger and integrates r[k+1] = r[k] + T u[k]. Nothing per step is
N x N: a step costs about O(N log N + deliveries); ``Transmissions.heard`` builds the dense
matrix only when asked for (telemetry, tests).
"""

from __future__ import annotations

import numpy as np

from rangeswarm.engine.core import Judge, StepRow, Transmissions
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.spec.scenario import Scenario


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

