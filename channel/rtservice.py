"""The real-time channel's handling of each report on arrival, without Zenoh: the world's
judgement (``RtWorld.on_report``), deliveries held by a latency fault on the event loop's
timers, crash faults at their own step, and what the report tells (its send stamp, the
final report's refusal counts). The link and the clock are injected: the channel process
publishes through its router session on the wall clock; the tests run the same service
on a virtual clock with a memory link."""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Callable

import numpy as np

from rangeswarm.channel.rtfaults import RtFaults
from rangeswarm.engine.rtworld import Outgoing, RtWorld
from rangeswarm.wire.realtime import RtReport

Send = Callable[[Outgoing], None]  # publish a delivery or an ack now
Crash = Callable[[int, int, int], None]  # (agent, own step, restart step or -1): kill it


class RtService:
    def __init__(self, world: RtWorld, faults: RtFaults, speed: float, send: Send,
                 clock: Callable[[], float], crash: Crash | None = None) -> None:
        self.world, self.faults, self.speed = world, faults, speed
        self._send_now, self.clock, self._crash = send, clock, crash
        self.t0 = float("nan")  # the run's epoch, once the clock started
        self.held: dict[int, asyncio.TimerHandle] = {}  # deliveries held by a latency fault
        self._hid = 0
        self.stamped = np.zeros(world.n)  # send stamp of each agent's last report
        # the next_k of each agent's last transmission (-1: none yet, or "none"), which a
        # restarted process is told under a send policy (rangeswarm.model.faults)
        self.announced = np.full(world.n, -1, dtype=np.int64)
        self.refused_by_agents: Counter[str] = Counter()  # from the step-K reports

    def on_report(self, rep: RtReport, now: float) -> None:
        """Judge one report that arrived at ``now``; publish (or hold) what it causes."""
        world, faults, i, k = self.world, self.faults, rep.agent, rep.k
        fresh = world.takes(rep)
        rejoin = fresh and bool(world.resuming[i])
        restart = faults.crash_due(i, k) if fresh else None
        outs = world.on_report(rep, now, self.t0, crash=restart is not None)
        if fresh:
            self.stamped[i] = rep.t
            if restart is None and rep.range is not None and k < world.K:  # it transmitted
                self.announced[i] = rep.next_k
            if k == world.K:
                self.refused_by_agents.update(dict(rep.refused))
        if rejoin:
            faults.event("rejoin", i, k, now, position=rep.position.tolist())
        if restart is not None:
            assert self._crash is not None, "crash faults need a launcher that kills"
            self._crash(i, k, restart)
        loop = asyncio.get_running_loop()
        for out in outs:
            if out.delay > 0.0:
                self._hid += 1
                self.held[self._hid] = loop.call_later(out.delay / self.speed, self._release,
                                                       self._hid, out)
            else:
                self._send(out)

    def told(self, i: int) -> int | None:
        """The next_k a fresh process of agent i is told: under a send policy, that of its
        last handled transmission (rangeswarm.model.faults.resumed_send); else None."""
        last = int(self.announced[i])
        return last if self.world.scenario.decides_sends and last >= 0 else None

    def _release(self, hid: int, out: Outgoing) -> None:
        del self.held[hid]
        self._send(out)

    def _send(self, out: Outgoing) -> None:
        self._send_now(out)
        self.world.published(out, self.clock())

    def cancel(self) -> None:
        """Drop the deliveries still held (the run is over)."""
        for h in self.held.values():
            h.cancel()
        self.held.clear()
