"""The channel's Zenoh shell: the lockstep clock around a ``World``.

Round k (k = 0..K): collect one Report from every agent (r[k], u[k-1], step-k
transmissions), close step k-1 (world.advance, step log, telemetry), then put step k on
the air (world.transmit) and send every agent its Delivery. Malformed reports (rejected by
the Inbox) and well-formed but unexpected ones (wrong step, duplicate, wrong position) are
counted and logged, and the clock goes on.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from channel.bridge import Inbox, Liveliness, key, publisher
from channel.steplog import StepLog
from channel.world import StepRow, World
from rangeswarm.scenario import to_toml
from rangeswarm.schedules import NO_NEXT
from rangeswarm.telemetry import EndRecord, StartRecord, StepRecord
from rangeswarm.wire import Report, decode_report

log = logging.getLogger("channel")


class StartTimeout(RuntimeError):
    """Not every process declared its ready token in time."""


class AgentLost(RuntimeError):
    """An agent's liveliness token went before its final report (it died or hung up)."""


class StepTimeout(RuntimeError):
    """Some agents, alive, sent no report for a round in time (a hung agent)."""


@dataclass
class Round:
    """The reports of one round, as arrays over agents."""

    positions: np.ndarray  # (N, 2) r[k] as reported
    controls: np.ndarray  # (N, 2) u[k-1]
    sent: np.ndarray  # (N,)
    ranges: np.ndarray  # (N,)
    next_k: np.ndarray  # (N,)

    @staticmethod
    def empty(n: int) -> Round:
        return Round(np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n, dtype=np.bool_),
                     np.zeros(n), np.full(n, NO_NEXT, dtype=np.int64))


class ChannelShell:
    """Declarations of the channel's session and the clock that uses them."""

    def __init__(self, session: zenoh.Session, run: str, n: int,
                 loop: asyncio.AbstractEventLoop, express: bool = True) -> None:
        self.run, self.n = run, n
        self.reports: Inbox[Report] = Inbox(loop, lambda b: decode_report(b, n), 4 * n + 256,
                                            "channel")
        self.ready = Liveliness(loop)
        self.ignored = 0  # well-formed reports that did not fit the round
        self.finished = np.zeros(n, dtype=np.bool_)  # sent its final (round K) report
        self.step = 0  # completed steps
        self._decl: list[Any] = [
            session.liveliness().declare_subscriber(key(run, "ready", "**"),
                                                    self.ready.callback, history=True),
            session.declare_subscriber(key(run, "report", "*"), self.reports.handler()),
        ]
        self._alive: Any = session.liveliness().declare_token(key(run, "alive", "channel"))
        self.deliver = [publisher(session, key(run, "deliver", j), express) for j in range(n)]
        self.telemetry = publisher(session, key(run, "telemetry"), express)

    @property
    def malformed(self) -> int:
        return self.reports.rejected + self.reports.dropped + self.ignored

    def ready_keys(self, viz: bool) -> set[str]:
        want = {key(self.run, "ready", "agent", i) for i in range(self.n)}
        return want | ({key(self.run, "ready", "viz")} if viz else set())

    async def wait_ready(self, viz: bool, timeout: float) -> None:
        want = self.ready_keys(viz)
        try:
            async with asyncio.timeout(timeout):
                while not want <= self.ready.alive:
                    await self.ready.wait_change()
        except TimeoutError:
            missing = sorted(want - self.ready.alive)
            raise StartTimeout(f"not ready after {timeout:g} s: {', '.join(missing)}") from None

    async def watch_agents(self, grace: float = 2.0) -> None:
        """Raise AgentLost when a ready agent's token goes before its final report (after
        ``grace`` seconds: its final report may still be on its way)."""
        tokens = [key(self.run, "ready", "agent", i) for i in range(self.n)]
        while True:
            lost = [i for i, t in enumerate(tokens) if t in self.ready.gone
                    and not self.finished[i]]
            if lost:
                await asyncio.sleep(grace)
                lost = [i for i in lost if not self.finished[i]]
                if lost:
                    raise AgentLost(f"agents {lost} left before their final report (liveliness "
                                    "token gone: the process died or lost the router)")
                continue
            await self.ready.wait_change()

    async def collect(self, k: int, final: bool, timeout: float) -> Round:
        rnd = Round.empty(self.n)
        got = np.zeros(self.n, dtype=np.bool_)
        taken = 0
        try:
            async with asyncio.timeout(timeout):
                while taken < self.n:
                    taken += self._take(await self.reports.get(), k, final, rnd, got)
        except TimeoutError:
            missing = np.flatnonzero(~got).tolist()
            raise StepTimeout(f"round {k}: no report after {timeout:g} s from agents "
                              f"{missing}") from None
        return rnd

    def _take(self, r: Report, k: int, final: bool, rnd: Round, got: np.ndarray) -> bool:
        """Store a report in the round; False (counted, logged) if it does not fit."""
        problem = (f"step {r.k}, expected {k}" if r.k != k
                   else "duplicate" if got[r.agent]
                   else "transmission after the last step" if final and r.sends
                   else "")
        if problem:
            self.ignored += 1
            log.warning("channel: ignored report of agent %d: %s", r.agent, problem)
            return False
        got[r.agent] = True
        self.finished[r.agent] = final
        rnd.positions[r.agent] = r.position
        if r.control is not None:
            rnd.controls[r.agent] = r.control
        if r.range is not None:
            rnd.sent[r.agent], rnd.ranges[r.agent] = True, r.range
            rnd.next_k[r.agent] = r.next_k
        return True

    def publish_start(self, scenario_toml: str) -> None:
        self.telemetry.put(StartRecord(self.run, scenario_toml).to_wire())

    def publish_end(self, reason: str) -> None:
        self.telemetry.put(EndRecord(self.step, reason).to_wire())

    def _check_positions(self, k: int, reported: np.ndarray, truth: np.ndarray) -> None:
        bad = np.flatnonzero(np.any(reported != truth, axis=1))
        if bad.size:
            self.ignored += int(bad.size)
            log.warning("channel: step %d: agents %s report positions off the truth", k,
                        bad.tolist())

    def _observed(self) -> bool:
        """Whether anyone subscribes to the telemetry (zenoh 1.10 returns a MatchingStatus
        object here, typed as bool in its stubs)."""
        status = self.telemetry.matching_status
        return bool(getattr(status, "matching", status))

    def _complete(self, row: StepRow, steplog: StepLog, T: float) -> None:
        steplog.append(row)
        self.step += 1
        if self._observed():
            a = row.air
            self.telemetry.put(StepRecord(
                k=a.k, T=T, positions=a.positions, next_positions=row.next_positions,
                controls=row.controls, sent=a.sent, ranges=a.ranges, energy=a.energy,
                delivered=a.heard, lost=a.lost,
            ).to_wire())

    async def run_clock(self, world: World, steplog: StepLog,
                        progress: Callable[[int, int], None], step_timeout: float) -> None:
        """Rounds 0..K; returns when step K-1 is on disk."""
        s = world.scenario
        self.publish_start(to_toml(s))
        for k in range(s.steps + 1):
            rnd = await self.collect(k, k == s.steps, step_timeout)
            if k > 0:
                self._complete(world.advance(rnd.controls), steplog, s.T)
                progress(k, s.steps)
            self._check_positions(k, rnd.positions, world.positions)
            if k < s.steps:
                air = world.transmit(rnd.sent, rnd.ranges, rnd.next_k)
                for pub, payload in zip(self.deliver, air.wire(), strict=True):
                    pub.put(payload)

    def retire(self) -> None:
        """Undeclare ``swarm/<run>/alive/channel``: called once every final report is in,
        it tells the agents (which linger until then) that their last report arrived."""
        if self._alive is not None:
            self._alive.undeclare()
            self._alive = None

    def close(self) -> None:
        self.retire()
        for d in self._decl:
            d.undeclare()
        for p in [*self.deliver, self.telemetry]:
            p.undeclare()  # type: ignore[no-untyped-call]
