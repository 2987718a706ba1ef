"""The channel's Zenoh shell: the lockstep clock around a ``World``.

Round k (k = 0..K): collect one Report from every agent (r[k], u[k-1], step-k
transmissions), close step k-1 (world.advance, step log, telemetry), then put step k on
the air (world.transmit) and send every agent its Delivery. A packed process's agents
report in one ReportBundle on ``report/<a>-<b>`` (rangeswarm.wire.bundle) and get one
DeliveryBundle on ``deliver/<a>-<b>``: the round remembers which agents came in which
bundle, and a bundle is taken or refused as a whole. Malformed reports (rejected by the
Inbox) and well-formed but unexpected ones (wrong step, duplicate, wrong position) are
counted and logged, and the clock goes on. With ``keys`` (rangeswarm.wire.mac, the default of
``swarm run``) every report must carry the tag of its agent's (or block's) key, and every
delivery and telemetry record goes out sealed; bundles are taken only on the blocks the
launcher made (none in a run of one agent per process).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from rangeswarm.channel.faults import FaultDriver
from rangeswarm.engine.core import StepRow, Transmissions
from rangeswarm.engine.steplog import StepLog
from rangeswarm.engine.world import World
from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.net.bridge import Inbox, Liveliness, publisher
from rangeswarm.net.keys import key
from rangeswarm.net.ready import agent_token, viz_token
from rangeswarm.spec.scenario import to_toml
from rangeswarm.wire.bundle import ReportBundle, decode_report_bundle, parse_block
from rangeswarm.wire.mac import Keys, sealer
from rangeswarm.wire.messages import Report, WireError, check_sender, decode_report, key_agent
from rangeswarm.wire.telemetry import EndRecord, StartRecord

log = logging.getLogger("channel")
MOVE_TOLERANCE = 1e-9  # relative tolerance of the actuator bound ||u|| <= gamma


class StartTimeout(RuntimeError):
    """Not every process declared its ready token in time."""


class AgentLost(RuntimeError):
    """An agent's liveliness token went before its final report (it died or hung up)."""


class StepTimeout(RuntimeError):
    """Some agents, alive, sent no report for a round in time (a hung agent)."""


@dataclass(frozen=True)
class AgentGone:
    """Queued with the reports once the death of agent ``agent``, whose liveliness token
    went, is confirmed (``ChannelShell.confirm_death``): ``why``."""

    agent: int
    why: str


@dataclass(frozen=True)
class BlockReports:
    """A ReportBundle that came on ``swarm/<run>/report/<block>``."""

    block: str
    bundle: ReportBundle


@dataclass
class Round:
    """The reports of one round, as arrays over agents."""

    positions: np.ndarray  # (N, 2) r[k] as reported
    controls: np.ndarray  # (N, 2) u[k-1]
    sent: np.ndarray  # (N,)
    ranges: np.ndarray  # (N,)
    next_k: np.ndarray  # (N,)
    got: np.ndarray  # (N,) whose report arrived
    bundled: np.ndarray  # (N,) whose report came in a bundle
    bundles: list[tuple[str, np.ndarray]]  # (block, ids) of the bundles taken

    @staticmethod
    def empty(n: int) -> Round:
        return Round(np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n, dtype=np.bool_),
                     np.zeros(n), np.full(n, NO_NEXT, dtype=np.int64),
                     np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_), [])


def _unfit(at: int, k: int, duplicate: bool, down: bool, late: bool) -> tuple[str, str]:
    """Why a well-formed report (or bundle) of step ``at`` does not fit round k, as
    (kind, reason), or ("", "") if it fits: the first of wrong step, already reported,
    from a down agent, a transmission after the last step."""
    return (("wrong_step", f"step {at}, expected {k}") if at != k
            else ("duplicate", "duplicate") if duplicate
            else ("down", "from an agent that is down") if down
            else ("late_transmission", "transmission after the last step") if late
            else ("", ""))


def _agents_in(item: Report | BlockReports | AgentGone) -> int:
    """How many agents' reports a decoded message holds (the Inbox's wake-up weight)."""
    return item.bundle.ids.size if isinstance(item, BlockReports) else 1


class ChannelShell:
    """Declarations of the channel's session and the clock that uses them."""

    def __init__(self, session: zenoh.Session, run: str, n: int,
                 loop: asyncio.AbstractEventLoop, express: bool = True,
                 keys: Keys | None = None, gamma: float = math.inf,
                 blocks: Sequence[str] | None = None,
                 tokens: Sequence[str] | None = None, viz: str | None = None) -> None:
        self.run, self.n = run, n
        # the ready tokens that count (channel.ready): agent i's, the recorder's; any
        # other token (another session's, of the same name or not) is ignored
        self.tokens = list(tokens) if tokens is not None else \
            [agent_token(run, i) for i in range(n)]
        self.viz_token = viz or viz_token(run)
        self._agent_of = {t: i for i, t in enumerate(self.tokens)}
        self.keys, self.max_control = keys, gamma * (1.0 + MOVE_TOLERANCE)
        self.blocks = None if blocks is None else frozenset(blocks)  # bundles allowed
        self._bundled = np.zeros(n, dtype=np.bool_)  # agents that report in bundles only
        for b in self.blocks or ():
            first, last = parse_block(b, n) or (0, -1)
            self._bundled[first:last + 1] = True
        self.refused_by_agents: Counter[str] = Counter()  # from the final reports
        # room for floods: without --auth anyone may publish on the report keys, and an
        # honest report dropped here would stall its round until the step timeout
        self.reports: Inbox[Report | BlockReports | AgentGone] = Inbox(
            loop, self._decode, 64 * n + 8192, "channel", early=True, weight=_agents_in)
        self.unfit: Counter[str] = Counter()  # well-formed reports that did not fit, by kind
        self.ready = Liveliness(loop, self._token_gone)
        self.faults: FaultDriver | None = None  # set by run_clock
        self.tolerate_deaths = False  # a dead agent is down, the run goes on (emulate)
        # why agent i, whose token went, is dead ("": it is not, or it finished or
        # failed); called when the token goes, awaited in a task
        self.confirm_death: Callable[[int], Awaitable[str]] = self._after_grace
        self._checks: set[asyncio.Task[None]] = set()
        self.ignored = 0  # well-formed reports that did not fit the round
        self.taken: Counter[str] = Counter()  # reports and bundles used, by kind
        self.finished = np.zeros(n, dtype=np.bool_)  # sent its final (round K) report
        self.step = 0  # completed steps
        self._decl: list[Any] = [
            session.liveliness().declare_subscriber(key(run, "ready", "**"),
                                                    self.ready.callback, history=True),
            session.declare_subscriber(key(run, "report", "*"), self.reports.handler()),
        ]
        self._alive: Any = session.liveliness().declare_token(key(run, "alive", "channel"))
        self.deliver = [publisher(session, key(run, "deliver", j), express) for j in range(n)]
        self._seal = [sealer(keys, str(j), key(run, "deliver", j)) for j in range(n)]
        self._session, self._express = session, express
        self.deliver_block: dict[str, zenoh.Publisher] = {}  # bundled deliveries, by block
        self.telemetry = publisher(session, key(run, "telemetry"), express)
        self._seal_telemetry = sealer(keys, "telemetry", key(run, "telemetry"))
        self._watched = False  # telemetry has subscribers, as told by Zenoh
        self._decl.append(self.telemetry.declare_matching_listener(self._on_matching))

    def alive(self, i: int) -> bool:
        """Whether agent i's own ready token is declared."""
        return self.tokens[i] in self.ready.alive

    def _token_gone(self, name: str) -> None:
        """An agent's ready token went: queue the news for the clock (liveness)."""
        i = self._agent_of.get(name)
        if i is not None and self.tolerate_deaths and not self.finished[i]:
            self._confirm(i)

    def _confirm(self, i: int) -> None:
        """Ask ``confirm_death`` about agent i now, while the process that held the token
        is still agent i's (a scheduled restart replaces it once the token is gone, and a
        question asked later would be about the fresh one), in a task (the answer may take
        a little); a death is queued for the clock."""
        check = self.confirm_death(i)

        async def confirm() -> None:
            if why := await check:
                with contextlib.suppress(asyncio.QueueFull):
                    self.reports.queue.put_nowait(AgentGone(i, why))

        task = asyncio.get_running_loop().create_task(confirm())
        self._checks.add(task)
        task.add_done_callback(self._checks.discard)
        # a task cancelled before it ran (the run's end) never awaited the check: close it
        task.add_done_callback(lambda _: getattr(check, "close", lambda: None)())

    def _decode(self, payload: bytes, key_expr: str) -> Report | BlockReports:
        """A report (on ``report/<i>``) or a bundle (on ``report/<a>-<b>``), checked in this
        order (a rejected one is counted under the first check it fails): the key (bad_id:
        no such agent or block; unexpected_bundle: a block the launcher did not make;
        unexpected_report: an agent of a bundled block on its own key), the
        tag (forged), the wire schema (garbage, wrong_type, non_finite, bad_id, duplicate: an
        id twice in a bundle), the actuator bound (too_far: ||u|| > gamma, i.e. a move longer
        than gamma T), the identity (impersonation: another agent's key or an id outside the
        key's block)."""
        tail = key_expr.rsplit("/", 1)[-1]
        if "-" in tail:
            return self._decode_bundle(payload, key_expr, tail)
        own = key_agent(key_expr, self.n)
        if self._bundled[own]:
            raise WireError(f"report on {tail}: agent {tail} reports in its block's bundle",
                            "unexpected_report")
        r = decode_report(sealer(self.keys, tail, key_expr).open(payload), self.n)
        if r.control is not None and math.hypot(*r.control) > self.max_control:
            raise WireError(f"u: a move longer than gamma T: |u| = {math.hypot(*r.control)}",
                            "too_far")
        check_sender(r.agent, own, key_expr)
        return r

    def _decode_bundle(self, payload: bytes, key_expr: str, tail: str) -> BlockReports:
        """``_decode`` of a bundle: the same checks, vectorized over its agents."""
        block = parse_block(tail, self.n)
        if block is None:
            raise WireError(f"key {key_expr}: no such block of agents", "bad_id")
        if self.blocks is not None and tail not in self.blocks:
            raise WireError(f"bundle on {tail}: no process runs that block",
                            "unexpected_bundle")
        b = decode_report_bundle(sealer(self.keys, tail, key_expr).open(payload), self.n)
        if b.controls is not None:
            move = np.hypot(b.controls[:, 0], b.controls[:, 1])
            if (move > self.max_control).any():
                raise WireError(f"u: a move longer than gamma T: |u| = {move.max()}",
                                "too_far")
        if b.ids[0] < block[0] or b.ids[-1] > block[1]:
            raise WireError(f"reports of agents outside block {tail} on its key",
                            "impersonation")
        return BlockReports(tail, b)

    @property
    def rejected(self) -> dict[str, int]:
        """Rejected and ignored reports by kind (summary.json "rejected")."""
        counts = self.reports.kinds + self.unfit
        if self.reports.dropped:
            counts["queue_full"] = self.reports.dropped
        return dict(sorted(counts.items()))

    @property
    def malformed(self) -> int:
        return self.reports.rejected + self.reports.dropped + self.ignored

    def ready_keys(self, viz: bool) -> set[str]:
        return set(self.tokens) | ({self.viz_token} if viz else set())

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
        ``grace`` seconds: its final report may still be on its way, or its token back)."""
        while True:
            lost = [i for i, t in enumerate(self.tokens) if t in self.ready.gone
                    and not self.finished[i] and not self.alive(i)]
            if lost:
                await asyncio.sleep(grace)
                lost = [i for i in lost if not self.finished[i] and not self.alive(i)]
                if lost:
                    raise AgentLost(f"agents {lost} left before their final report (liveliness "
                                    "token gone: the process died or lost the router)")
                continue
            await self.ready.wait_change()

    async def collect(self, k: int, final: bool, timeout: float,
                      down: np.ndarray | None = None) -> Round:
        """Round k's reports from every agent not ``down`` (an agent that dies meanwhile
        is told to the fault driver and no longer waited for)."""
        rnd = Round.empty(self.n)
        got = rnd.got
        down = np.zeros(self.n, dtype=np.bool_) if down is None else down
        queue = self.reports.queue
        missing = self.n - int(np.count_nonzero(down))
        try:
            async with asyncio.timeout(timeout):
                while missing > 0:
                    if queue.empty():  # wake up once the round may be in
                        self.reports.want(missing)
                        item = await queue.get()
                    else:
                        item = queue.get_nowait()
                    if isinstance(item, Report):
                        missing -= self._take(item, k, final, rnd, down)
                    elif isinstance(item, BlockReports):
                        if self._take_bundle(item, k, final, rnd, down):
                            missing -= item.bundle.ids.size
                    else:  # AgentGone: ``down`` may change
                        self._gone(item, k)
                        missing = self.n - int(np.count_nonzero(got | down))
        except TimeoutError:
            absent = np.flatnonzero(~(got | down)).tolist()
            raise StepTimeout(f"round {k}: no report after {timeout:g} s from agents "
                              f"{absent}") from None
        return rnd

    def _gone(self, item: AgentGone, k: int) -> None:
        """Agent i's death, confirmed in round k: tell the fault driver."""
        if not self.finished[item.agent] and self.faults is not None:
            self.faults.died(item.agent, k, item.why)

    async def _after_grace(self, agent: int, grace: float = 0.2) -> str:
        """Default ``confirm_death``: dead unless its final report arrives or its token is
        back within ``grace`` (the token and the report travel on different subscribers)."""
        await asyncio.sleep(grace)
        return "" if self.finished[agent] or self.alive(agent) else \
            f"its liveliness token went and was not back {grace:g} s later"

    def _take(self, r: Report, k: int, final: bool, rnd: Round, down: np.ndarray) -> bool:
        """Store a report in the round; False (counted, logged) if it does not fit."""
        got = rnd.got
        kind, problem = _unfit(r.k, k, bool(got[r.agent]), bool(down[r.agent]),
                               final and r.sends)
        if problem:
            self.ignored += 1
            self.unfit[kind] += 1
            log.warning("channel: ignored report of agent %d: %s", r.agent, problem)
            return False
        got[r.agent] = True
        self.taken["report"] += 1
        self.finished[r.agent] = final
        if final:
            self.refused_by_agents.update(dict(r.refused))
        rnd.positions[r.agent] = r.position
        if r.control is not None:
            rnd.controls[r.agent] = r.control
        if r.range is not None:
            rnd.sent[r.agent], rnd.ranges[r.agent] = True, r.range
            rnd.next_k[r.agent] = r.next_k
        return True

    def _take_bundle(self, item: BlockReports, k: int, final: bool, rnd: Round,
                     down: np.ndarray) -> bool:
        """Store a whole bundle in the round; False (counted once, logged) if any of its
        reports does not fit (same kinds as ``_take``)."""
        b, ids = item.bundle, item.bundle.ids
        kind, problem = _unfit(b.k, k, bool(rnd.got[ids].any()), bool(down[ids].any()),
                               final and bool(b.sends.any()))
        if problem:
            self.ignored += 1
            self.unfit[kind] += 1
            log.warning("channel: ignored bundle %s: %s", item.block, problem)
            return False
        rnd.got[ids] = rnd.bundled[ids] = True
        self.taken["bundle"] += 1
        rnd.bundles.append((item.block, ids))
        self.finished[ids] = final
        if final:
            self.refused_by_agents.update(dict(b.refused))
        rnd.positions[ids] = b.positions
        if b.controls is not None:
            rnd.controls[ids] = b.controls
        rnd.sent[ids], rnd.ranges[ids] = b.sends, b.ranges
        rnd.next_k[ids] = b.next_k
        return True

    def _publish(self, air: Transmissions, rnd: Round) -> None:
        """Step k's deliveries: one per agent that did not report in a bundle, one bundle
        per bundle taken."""
        single = np.flatnonzero(~rnd.bundled)
        if single.size:
            for j, payload in zip(single.tolist(), air.wire(single), strict=True):
                self.deliver[j].put(self._seal[j].seal(payload))
        if not rnd.bundles:
            return
        blocks = [block for block, _ in rnd.bundles]
        for block, payload in zip(blocks, air.bundles([ids for _, ids in rnd.bundles]),
                                  strict=True):
            if block not in self.deliver_block:
                self.deliver_block[block] = publisher(
                    self._session, key(self.run, "deliver", block), self._express)
            self.deliver_block[block].put(
                sealer(self.keys, block, key(self.run, "deliver", block)).seal(payload))

    def publish_start(self, scenario_toml: str) -> None:
        self.telemetry.put(self._seal_telemetry.seal(
            StartRecord(self.run, scenario_toml).to_wire()))

    def publish_end(self, reason: str) -> None:
        self.telemetry.put(self._seal_telemetry.seal(EndRecord(self.step, reason).to_wire()))

    def _check_positions(self, k: int, rnd: Round, truth: np.ndarray) -> None:
        bad = np.flatnonzero(np.any(rnd.positions != truth, axis=1) & rnd.got)
        if bad.size:
            self.ignored += int(bad.size)
            self.unfit["off_truth"] += int(bad.size)
            log.warning("channel: step %d: agents %s report positions off the truth", k,
                        bad.tolist())

    def _on_matching(self, status: Any) -> None:
        self._watched = bool(status.matching)

    def _observed(self) -> bool:
        """Whether anyone subscribes to the telemetry: the matching listener's last word
        when it said yes (a query per step cost about 30 us), else asked again, in case
        its news is late (zenoh 1.10 returns a MatchingStatus object here, typed as bool
        in its stubs)."""
        if self._watched:
            return True
        status = self.telemetry.matching_status
        return bool(getattr(status, "matching", status))

    def _complete(self, row: StepRow, steplog: StepLog, T: float) -> None:
        steplog.append(row)
        self.step += 1
        if self._observed():
            self.telemetry.put(self._seal_telemetry.seal(row.telemetry(T).to_wire()))

    async def run_clock(self, world: World, steplog: StepLog,
                        progress: Callable[[int, int], None], step_timeout: float,
                        faults: FaultDriver | None = None) -> None:
        """Rounds 0..K; returns when step K-1 is on disk. Step k-1 is written (step log,
        telemetry, progress) after step k's deliveries are out, while the agents compute:
        off the round trip's critical path, in the same loop iteration."""
        s = world.scenario
        self.faults = faults = faults or FaultDriver(s)
        faults.t0 = time.time()  # fault events count from the clock's start
        self.publish_start(to_toml(s))
        for k in range(s.steps + 1):
            await faults.begin_round(k, world)
            rnd = await self.collect(k, k == s.steps, step_timeout, faults.down)
            row = world.advance(rnd.controls) if k > 0 else None
            self._check_positions(k, rnd, world.positions)
            faults.apply(k, world)
            if k < s.steps:
                air = world.transmit(rnd.sent, rnd.ranges, rnd.next_k)
                faults.on_air(air)
                self._publish(air, rnd)
            if row is not None:
                self._complete(row, steplog, s.T)
                progress(k, s.steps)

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
        for p in [*self.deliver, *self.deliver_block.values(), self.telemetry]:
            p.undeclare()  # type: ignore[no-untyped-call]
