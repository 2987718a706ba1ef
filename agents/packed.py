"""The bundled wire of a packed agent process (rangeswarm.wire.bundle), agent side.

Each agent keeps its own AgentState; only the publication is gathered and the delivery
shared. Per block of consecutive ids a..b: an ``Outbox`` collects the agents'
reports of a round and publishes one ReportBundle on ``swarm/<run>/report/a-b`` once every
agent of the block has its report of that round, and ``block_decoder`` decodes the
DeliveryBundle of ``swarm/<run>/deliver/a-b``, whose ``split`` gives each agent its own
Delivery.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from rangeswarm.wire.bundle import DeliveryBundle, ReportBundle, decode_delivery_bundle
from rangeswarm.wire.mac import NO_MAC, Sealer
from rangeswarm.wire.messages import Report, WireError


class Outbox:
    """Gathers the reports of one block's agents round by round; ``publish`` gets the
    encoded ReportBundle of a round once all ``ids`` have reported in it. The final round
    (``final``) carries ``refused()``: the deliveries the process refused, by kind."""

    def __init__(self, ids: Sequence[int], publish: Callable[[bytes], None], final: int = -1,
                 refused: Callable[[], tuple[tuple[str, int], ...]] = tuple) -> None:
        self.ids = frozenset(ids)
        self.publish = publish
        self.final, self.refused = final, refused
        self.rounds: dict[int, dict[int, Report]] = {}

    def put(self, report: Report) -> None:
        if report.agent not in self.ids:
            raise ValueError(f"agent {report.agent} is not in this outbox's block")
        got = self.rounds.setdefault(report.k, {})
        got[report.agent] = report
        if len(got) == len(self.ids):
            del self.rounds[report.k]
            counts = self.refused() if report.k == self.final else ()
            self.publish(ReportBundle.gather(list(got.values()), counts).to_wire())


def block_decoder(first: int, last: int, n: int,
                  mac: Sealer = NO_MAC) -> Callable[[bytes, str], DeliveryBundle]:
    """The decoder of block first..last's DeliveryBundles: the tag (``mac``), the wire's
    validation, and no delivery for an agent outside the block."""

    def decode(payload: bytes, key_expr: str) -> DeliveryBundle:
        b = decode_delivery_bundle(mac.open(payload), n)
        if b.ids[0] < first or b.ids[-1] > last:
            raise WireError(f"deliveries for agents outside block {first}-{last}",
                            "impersonation")
        return b

    return decode
