"""A discrete-event replay of the real-time clock, in model time, without Zenoh or a clock.

The channel's ``RtWorld`` and the agents' ``RtAgent`` (the very objects a real-time run
uses) driven by a heap of events whose times come from the caller: agent j's tick k at
``due_j(k) + lag(j, k)`` (or as soon as it acted on the previous step), its report at the
channel ``transit(j, k)`` later (not before its previous one: one link keeps the order),
its act half a period after the due time (or at once when the tick was later), and every
delivery and ack ``back(j, k)`` after the channel publishes it (plus the world's own fault
delay). Speed 1, epoch 0: wall seconds are model seconds.
So the timing of a real-time run can be generated (hypothesis) and its trace checked
against the model's bounds with nothing left to the machine's load.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rangeswarm.agents.realtime import SETTLE, RtAgent
from rangeswarm.engine.rtworld import Outgoing, RtWorld
from rangeswarm.model.timing import due_time
from rangeswarm.spec.scenario import Scenario

Delay = Callable[[int, int], float]  # (agent, own step) -> model seconds


def _zero(_j: int, _k: int) -> float:
    return 0.0


@dataclass
class Replay:
    scenario: Scenario
    lag: Delay = _zero  # tick late by this after its due time
    transit: Delay = _zero  # report: tick -> channel
    back: Delay = _zero  # delivery or ack: channel -> agent
    drift: list[float] | None = None  # the clocks' true drifts (default: the declared ones)
    crash: dict[int, int] = field(default_factory=dict)  # agent -> own step: down for good
    t0: float = 0.0
    world: RtWorld = field(init=False)
    agents: list[RtAgent] = field(init=False)

    def __post_init__(self) -> None:
        self.world = RtWorld(self.scenario, 1.0)
        self.agents = [RtAgent(self.scenario, j) for j in range(self.scenario.n)]
        if self.drift is None:
            self.drift = [a.drift for a in self.scenario.agents]
        self._heap: list[tuple[float, int, str, Any]] = []
        self._seq = itertools.count()
        self._dead: set[int] = set()
        self._last: dict[int, float] = {}  # each agent's latest report arrival

    def _at(self, t: float, kind: str, what: Any) -> None:
        heapq.heappush(self._heap, (t, next(self._seq), kind, what))

    def _due(self, j: int, k: int) -> float:
        assert self.drift is not None
        return due_time(self.t0, k, self.scenario.T, 1.0, self.drift[j])

    def run(self) -> RtWorld:
        for j in range(self.scenario.n):
            self._at(self._due(j, 0) + self.lag(j, 0), "tick", j)
        while self._heap:
            t, _, kind, what = heapq.heappop(self._heap)
            if kind in ("tick", "act") and what in self._dead:
                continue
            if kind == "tick":
                agent = self.agents[what]
                k = agent.k
                rep = agent.transmit(t)
                self._last[what] = max(self._last.get(what, t), t + self.transit(what, k))
                self._at(self._last[what], "report", rep)
                if not agent.done:
                    period = self.scenario.T * (1.0 + self.drift[what])  # type: ignore[index]
                    self._at(max(t, self._due(what, k) + SETTLE * period), "act", what)
            elif kind == "act":
                agent = self.agents[what]
                agent.act()
                k = agent.k
                self._at(max(t, self._due(what, k) + self.lag(what, k)), "tick", what)
            elif kind == "report":
                crash = self.crash.get(what.agent) == what.k
                if crash:
                    self._dead.add(what.agent)
                    self.world.gone[what.agent] = True
                for out in self.world.on_report(what, t, self.t0, crash=crash):
                    self._at(t + out.delay + self.back(out.to, out.k), "deliver", out)
            elif what.to not in self._dead:
                out: Outgoing = what
                self.agents[out.to].on_message(out.message)
        return self.world
