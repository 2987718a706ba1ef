"""The bundled wire of a packed agent process (rangeswarm.bundle), agent side.

Each agent keeps its own AgentState and asyncio task; only the publication is gathered and
the delivery shared. Per block of consecutive ids a..b: an ``Outbox`` collects the agents'
reports of a round and publishes one ReportBundle on ``swarm/<run>/report/a-b`` once every
agent of the block has its report of that round, and ``Splitter`` decodes the
DeliveryBundle of ``swarm/<run>/deliver/a-b`` and hands each agent its own Delivery.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence

from channel.bridge import Inbox
from rangeswarm.bundle import DeliveryBundle, ReportBundle, decode_delivery_bundle
from rangeswarm.wire import Delivery, Report, WireError

log = logging.getLogger("agents")


class Outbox:
    """Gathers the reports of one block's agents round by round; ``publish`` gets the
    encoded ReportBundle of a round once all ``ids`` have reported in it."""

    def __init__(self, ids: Sequence[int], publish: Callable[[bytes], None]) -> None:
        self.ids = frozenset(ids)
        self.publish = publish
        self.rounds: dict[int, dict[int, Report]] = {}

    def put(self, report: Report) -> None:
        if report.agent not in self.ids:
            raise ValueError(f"agent {report.agent} is not in this outbox's block")
        got = self.rounds.setdefault(report.k, {})
        got[report.agent] = report
        if len(got) == len(self.ids):
            del self.rounds[report.k]
            self.publish(ReportBundle.gather(list(got.values())).to_wire())


class Splitter:
    """A block's DeliveryBundles -> one bounded queue of Deliveries per agent."""

    def __init__(self, loop: asyncio.AbstractEventLoop, first: int, last: int, n: int) -> None:
        self.first, self.last, self.n = first, last, n
        self.queues = {i: asyncio.Queue[Delivery](64) for i in range(first, last + 1)}
        self.inbox: Inbox[DeliveryBundle] = Inbox(loop, self._decode, 64,
                                                  f"agents {first}-{last}")
        self.ignored = 0  # deliveries dropped: a full queue

    def _decode(self, payload: bytes, key_expr: str) -> DeliveryBundle:
        b = decode_delivery_bundle(payload, self.n)
        if b.ids[0] < self.first or b.ids[-1] > self.last:
            raise WireError(f"deliveries for agents outside block {self.first}-{self.last}",
                            "impersonation")
        return b

    async def run(self) -> None:
        """Forever: split each bundle and queue every agent's Delivery."""
        while True:
            bundle = await self.inbox.get()
            for i, d in zip(bundle.ids.tolist(), bundle.split(), strict=True):
                try:
                    self.queues[i].put_nowait(d)
                except asyncio.QueueFull:
                    self.ignored += 1
                    log.error("agent %d: delivery queue full, dropped a delivery", i)

