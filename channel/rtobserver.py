"""Telemetry of a real-time run for the observer (``python -m rangeswarm.viz``), as in lockstep.

``RtTelemetry`` publishes on ``swarm/<run>/telemetry`` the StartRecord, one StepRecord per
own step k as soon as every agent is past it (``RtWorld.settled`` > k: rows of the trace
are final then), an EventRecord per fault event, and the EndRecord. Records wait in a
queue while nobody matches the key (the observer's session reconnecting after a channel
restart), so the recording misses nothing.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from typing import Any

import zenoh

from rangeswarm.engine.core import StepRow
from rangeswarm.engine.rtworld import RtWorld
from rangeswarm.wire.mac import NO_MAC, Sealer
from rangeswarm.wire.telemetry import EndRecord, EventRecord, StartRecord


class RtTelemetry:
    def __init__(self, world: RtWorld) -> None:
        self.world = world
        self.pub: zenoh.Publisher | None = None
        self.seal: Sealer = NO_MAC  # set by the router: the telemetry key's tag
        self.queue: deque[bytes] = deque()
        self.steps = 0  # StepRecords queued so far

    def start(self, run: str, scenario_toml: str) -> None:
        self._put(StartRecord(run, scenario_toml, "realtime").to_wire())

    def event(self, e: dict[str, Any]) -> None:
        """A fault event of ``channel.rtfaults`` (kind, agent, step, time, extra fields)."""
        extra = {k: v for k, v in e.items() if k not in ("kind", "agent", "step")}
        who = "channel" if e["agent"] is None else f"agent {e['agent']}"
        text = f"{e['kind']} ({who}) " + ", ".join(f"{k} {v}" for k, v in extra.items())
        self._put(EventRecord(e["kind"], int(e["step"]), e["agent"], text).to_wire())

    def advance(self, upto: int | None = None) -> None:
        """Queue the StepRecords of the own steps every agent is past (or up to ``upto``)."""
        w = self.world
        for k in range(self.steps, w.settled if upto is None else upto):
            self.row(w.row(k))

    def row(self, row: StepRow) -> None:
        """Queue the StepRecord of the next own step, whose settled row is ``row``."""
        assert row.air.k == self.steps, (row.air.k, self.steps)
        self._put(row.telemetry(self.world.scenario.T).to_wire(), flush=False)
        self.steps += 1

    def end(self, reason: str) -> None:
        self.advance(self.world.completed)
        self._put(EndRecord(self.world.completed, reason).to_wire())

    def _put(self, payload: bytes, flush: bool = True) -> None:
        self.queue.append(self.seal.seal(payload))
        if flush:
            self.flush()

    async def drain(self, timeout: float) -> bool:
        """Flush until the queue is empty (the observer back after a channel restart);
        False if it is not within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            self.flush()
            if not self.queue or time.monotonic() > deadline:
                return not self.queue
            await asyncio.sleep(0.05)

    def flush(self) -> None:
        """Publish what is queued if the observer is there (else keep it)."""
        if self.pub is None or not self.queue:
            return
        status: Any = self.pub.matching_status  # a MatchingStatus (the stub says bool)
        if not status.matching:
            return
        while self.queue:
            self.pub.put(self.queue.popleft())
