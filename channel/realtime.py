"""The real-time clock of a run (``emulate(..., clock="realtime")``, ``swarm run --clock
realtime``); channel.launch does what both clocks share.

The agent processes are ``python -m rangeswarm.agents --clock realtime`` (one agent each or
a packed block of consecutive ids, each agent with its own timer and drift). Once every
ready token is in, the channel publishes ``RtStart`` (a common epoch a little ahead, the
speed). From then on there is no barrier: each agent ticks on its own timer and the channel
handles each report on arrival (``RtService`` over ``RtWorld``): deliveries judged against
the latest known positions, acks, energy, latency, and the scenario's faults (``RtFaults``:
loss and held deliveries in the world, crashes as SIGKILLs and fresh processes, channel
restarts as a new router session). When every agent's step-K report is in, the channel
publishes ``RtEnd`` and retires its liveliness token (the agents leave) and writes the run
directory (events.jsonl included).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import heapq
import itertools
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from rangeswarm.channel.launch import EmulationError, Launch, Setup
from rangeswarm.channel.rtfaults import RtFaults
from rangeswarm.channel.rtobserver import RtTelemetry
from rangeswarm.channel.rtrouter import RtRouter
from rangeswarm.channel.rtservice import RtService
from rangeswarm.channel.shell import MOVE_TOLERANCE
from rangeswarm.engine.rtassume import representative
from rangeswarm.engine.rtworld import Outgoing, RtWorld, latency_warning
from rangeswarm.net.bridge import Inbox, Liveliness
from rangeswarm.net.ready import viz_token
from rangeswarm.runs.provenance import write_json
from rangeswarm.runs.trace import Trace, trace_arrays
from rangeswarm.runs.tracefile import write_trace
from rangeswarm.spec.scenario import Scenario, to_toml
from rangeswarm.wire.mac import sealer
from rangeswarm.wire.messages import WireError, check_sender, key_agent
from rangeswarm.wire.realtime import RtReport, RtStart, batch_wire, bundle_wire, decode_report

log = logging.getLogger("channel")
LEAD = 0.3  # s between RtStart and the epoch t0 (every agent has it by then)


def check_drift(drift: Sequence[float] | None, n: int) -> list[float]:
    """Per-agent relative clock drift: none, one value for all, or one per agent, each in
    (-0.5, 0.5) (a period of (T / speed) * (1 + drift))."""
    values = [0.0] if not drift else [float(x) for x in drift]
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise ValueError(f"drift: expected 1 or {n} values, got {len(values)}")
    bad = [x for x in values if not -0.5 < x < 0.5]
    if bad:
        raise ValueError(f"drift: each value must lie in (-0.5, 0.5), got {bad[0]!r}")
    return values


def run_drift(scenario: Scenario, drift: Sequence[float] | None) -> list[float]:
    """The drifts of a run: ``drift`` (validated) if given, else the scenario's."""
    return check_drift(drift or [a.drift for a in scenario.agents], scenario.n)


class RealtimeRun(Launch):
    """One real-time run: the router, the world, the faults (channel.launch: the rest)."""

    def __init__(self, scenario: Scenario, out: Path, setup: Setup, speed: float,
                 drift: list[float], progress: Callable[[int, int], None]) -> None:
        super().__init__(scenario, out, setup, "realtime", drift)
        self.speed, self.drift, self.progress = speed, drift, progress
        self.world = RtWorld(scenario, speed)
        self.faults = RtFaults(scenario, drift, speed)
        self._agent_of = {t: i for i, t in enumerate(self.tokens)}
        self.children.steps_done = lambda: self.world.completed
        self.t0 = float("nan")
        self.tasks: set[asyncio.Task[None]] = set()  # deaths being confirmed
        # faults due at a wall time (restarts of crashed agents, channel restarts), run by
        # the drive at the start of a pass (``_run_due``): (due, order, action)
        self._due: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._wake: _Wake | None = None
        self.window: dict[str, Any] | None = None  # the channel restart being recovered
        self.telemetry: RtTelemetry | None = None
        self.ended = False
        self._encoded: tuple[object, bytes] = (None, b"")  # the last message, on the wire
        self._batch: dict[int, list[tuple[Outgoing, bytes]]] | None = None  # see _publish
        self.inbox: Inbox[RtReport] | None = None
        # the packed processes' blocks, which take one bundle per pass; block_of[i]: the
        # block of agent i (-1: none, or no longer: its process was killed)
        n = scenario.n
        self.blocks = [(b[0], b[-1]) for b in setup.blocks(n) if len(b) > 1] \
            if setup.spawn and setup.bundle else []
        self.block_of = [-1] * n
        for x, (a, b) in enumerate(self.blocks):
            self.block_of[a:b + 1] = [x] * (b + 1 - a)
        self.started = time.time()
        self.service = RtService(self.world, self.faults, speed, self._publish, time.time,
                                 self._crash)

    async def body(self) -> None:
        loop = asyncio.get_running_loop()
        n, K, keys = self.scenario.n, self.scenario.steps, self.setup.keys

        def decode(b: bytes, key_expr: str) -> RtReport:
            own = key_agent(key_expr, n)
            rep = decode_report(sealer(keys, str(own), key_expr).open(b), n, K)
            check_sender(rep.agent, own, key_expr)
            self._check_move(rep)
            return rep

        inbox = self.inbox = Inbox(loop, decode, 1 << 16, "channel")
        ready = Liveliness(loop, self._token_gone)
        if self.setup.observer is not None:
            self.telemetry = RtTelemetry(self.world)
            self.faults.on_event = self.telemetry.event
        router = self.router = RtRouter(self.open_router, self.run, n, ready, inbox,
                                        self.telemetry, keys,
                                        viz_token(self.run, self.ready_ids.get("viz")),
                                        self.blocks)
        try:
            router.open()
            await self._drive(inbox, ready)
        except Exception as exc:  # a child failed (ChildFailed), Zenoh, a full disk
            self.reason, self.error = "failed", exc
        finally:
            self.service.cancel()
            for t in self.tasks:
                t.cancel()
            self._end("interrupted" if self.signum is not None else self.reason)
            self.stop_children()
            router.close()

    async def _drive(self, inbox: Inbox[RtReport], ready: Liveliness) -> None:
        world, children, n, K = self.world, self.children, self.scenario.n, self.scenario.steps
        self.start_observer()
        watch = asyncio.create_task(children.watch(
            lambda i: bool(world.last_k[i] >= K or not world.up[i])))
        tokens, wait = self.tokens, self.timeouts.ready
        await _either(self.start_agents(
            lambda ids: all(tokens[i] in ready.alive or world.gone[i] for i in ids),
            ready.wait_change), watch)
        try:
            async with asyncio.timeout(wait):
                while sum(t in ready.alive for t in tokens) + int(world.gone.sum()) < n:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(0.1):
                            await _either(ready.wait_change(), watch)
                viz = self.router.viz  # (an agent that died meanwhile is gone)
                while self.telemetry is not None and not self.router.viz_ready:
                    await _either(viz.wait_change(), watch)
        except TimeoutError:
            ok = sum(t in ready.alive for t in tokens)
            raise EmulationError(f"only {ok} of {n} agents (and the observer: "
                                 f"{self.router.viz_ready}) ready within "
                                 f"{wait:g} s") from None
        if self.telemetry is not None:
            self.telemetry.start(self.run, to_toml(self.scenario))
        self.t0 = self.faults.t0 = self.service.t0 = time.time() + LEAD
        start = children.start = RtStart(self.t0, self.speed)
        self.router.put_start(start)
        children.clock_started = True  # from now on the recorder may die: no abort
        shown = 0
        queue = inbox.queue
        wake = self._wake = _Wake(queue, watch, max(5.0, 50 * self.scenario.T / self.speed))
        for step, due in self.faults.channel_restart_times():
            self._at(due, functools.partial(self._channel_restart, step))
        try:
            while not world.final:
                rep: Any = await queue.get()  # a report, or one of wake's markers
                self._run_due(time.time())
                if rep is _Wake.DUE:
                    continue
                marker = None if isinstance(rep, RtReport) else rep
                self._batch = {}  # what this pass publishes, by receiver: one put each
                while marker is None:  # every report already queued, each stamped as taken
                    now = wake.last = time.time()
                    self.service.on_report(rep, now)
                    if self.window is not None:
                        self._recovered(now)
                    if queue.empty() or world.final:
                        break
                    rep = queue.get_nowait()
                    marker = None if isinstance(rep, RtReport) else rep
                self._put_batch()
                if marker is not None:
                    wake.fail(marker, world.last_k.tolist())
                self._settle(world.settled)
                if world.completed != shown:
                    shown = world.completed
                    self.progress(shown, K)
        finally:
            wake.cancel()
        self._end("completed")
        self.router.retire(K)
        await children.wait_agents(self.timeouts.agents_exit)
        if self.telemetry is not None and not await self.telemetry.drain(10.0):
            log.warning("channel: %d telemetry records never reached the observer",
                        len(self.telemetry.queue))
        await self.wait_observer()
        watch.cancel()

    def _end(self, reason: str) -> None:
        """The EndRecord for the observer, once."""
        if self.telemetry is not None and not self.ended:
            self.ended = True
            self.children.observer_ended = True  # its exit from now on is no loss
            with contextlib.suppress(zenoh.ZError):
                self.telemetry.end(reason)

    def _crash(self, i: int, k: int, restart: int) -> None:
        """A crash fault at agent i's own step k: SIGKILL its process, and restart a fresh
        one at the due time of its own step ``restart`` (-1: down for good)."""
        world, faults = self.world, self.faults
        self.children.kill_agent(i)
        if (x := self.block_of[i]) >= 0:  # the block's process is gone: per agent from now on
            a, b = self.blocks[x]
            self.block_of[a:b + 1] = [-1] * (b + 1 - a)
        faults.killed_at[i] = time.time()
        faults.event("crash", i, k, time.time(), restart=None if restart < 0 else restart)
        if restart < 0:
            world.gone[i] = True
        else:
            self._at(faults.due_time(i, restart),
                     functools.partial(self._respawn, i, restart, world.latest[i].copy()))

    def _publish(self, out: Outgoing) -> None:
        """Publish a delivery or an ack: at once, or (inside a pass over the queued
        reports, outside a channel restart's window) with the pass's other messages to
        the same agent, in order, as one batch (``_put_batch``)."""
        if out.message is not self._encoded[0]:  # one transmission's deliveries share it
            self._encoded = (out.message, out.message.to_wire())
        if self._batch is not None and self.window is None:
            self._batch.setdefault(out.to, []).append((out, self._encoded[1]))
            return
        pub = self.router.pubs[out.to]
        if self.window is not None:
            status: Any = pub.matching_status  # a MatchingStatus (the stub says bool)
            if not status.matching:
                self.window["unmatched_deliveries"] += 1  # nobody subscribed yet: lost
        pub.put(self.router.seals[out.to].seal(self._encoded[1]))

    def _put_batch(self) -> None:
        """One put per agent for what the pass gave it (a batch if more than one), or one
        per packed process (a bundle of its agents'); each delivery's publication time is
        the put's."""
        batch, self._batch = self._batch, None
        router = self.router
        bundles: dict[int, list[tuple[int, list[tuple[Outgoing, bytes]]]]] = {}
        for to, outs in (batch or {}).items():
            if (x := self.block_of[to]) >= 0:
                bundles.setdefault(x, []).append((to, outs))
                continue
            wire = outs[0][1] if len(outs) == 1 else batch_wire([w for _, w in outs])
            router.pubs[to].put(router.seals[to].seal(wire))
            self._published(outs, time.time())
        for x, per in bundles.items():
            wire = bundle_wire([to for to, outs in per for _ in outs],
                               [w for _, outs in per for _, w in outs])
            router.block_pubs[x].put(router.block_seals[x].seal(wire))
            now = time.time()
            for _, outs in per:
                self._published(outs, now)

    def _published(self, outs: list[tuple[Outgoing, bytes]], now: float) -> None:
        for out, _ in outs:
            self.world.published(out, now)

    def _spawn(self, coro: Any) -> None:
        t = asyncio.create_task(coro)
        self.tasks.add(t)
        t.add_done_callback(self._done)

    def _done(self, t: asyncio.Task[None]) -> None:
        self.tasks.discard(t)
        if not t.cancelled() and t.exception() is not None:
            log.error("channel: fault task failed: %r", t.exception())

    def _at(self, due: float, action: Callable[[], None]) -> None:
        """Run ``action`` at the first pass that starts at or after the wall time ``due``,
        or at ``due`` if no report is waiting then (a marker in the queue)."""
        heapq.heappush(self._due, (due, next(self._order), action))
        assert self._wake is not None
        self._wake.at(due)

    def _run_due(self, now: float) -> None:
        """The faults due by ``now``, before the pass handles any report: a report sent
        after a fault's due time is handled after the fault, however far behind the
        channel is (a timer's task would run only after the pass that woke with it, which
        under overload may hold the run's last reports)."""
        while self._due and self._due[0][0] <= now:
            heapq.heappop(self._due)[2]()

    def _respawn(self, i: int, r: int, position: np.ndarray) -> None:
        """A fresh process of agent i, due at its own step r (no memory; under a send
        policy told the next_k of its last transmission, as the lockstep clock's)."""
        self.world.resume(i, time.time())
        told = self.service.told(i)
        self.children.restart_agent(i, r, position.tolist(), told)
        extra: dict[str, Any] = {} if told is None else {"announced": told}
        self.faults.event("restart", i, r, time.time(), position=position.tolist(), **extra)

    def _channel_restart(self, step: int) -> None:
        """The channel restart due at nominal step ``step``: the router session closed and
        opened again, and its window (what it cost) open until ``_recovered``."""
        if self.window is not None:
            self._recovered(time.time(), force=True)
        t = time.time()
        self.router.restart()
        self.window = self.faults.event(
            "channel_restart", None, step, t, reopen_ms=round((time.time() - t) * 1e3, 3),
            unmatched_deliveries=0, lost_reports=-int(self.world.skipped.sum()),
            recovered_s=None, publish=False)
        self.window["_t"] = t
        self.window["_open"] = time.time()

    def _recovered(self, now: float, force: bool = False) -> None:
        """Close the channel restart's window once every live, unfinished agent's report
        sent after the router reopened is in: how long it took and what was lost (reports
        never received)."""
        w, world = self.window, self.world
        assert w is not None
        waiting = world.up & (world.last_k < world.K) & (self.service.stamped <= w["_open"])
        if waiting.any() and not force:
            return
        w["lost_reports"] += int(world.skipped.sum())
        w["recovered_s"] = None if waiting.any() else round(now - w["_t"], 6)
        del w["_t"], w["_open"]
        self.window = None
        if self.telemetry is not None:  # with what it cost, now known
            self.telemetry.event(w)

    def _token_gone(self, name: str) -> None:
        """Liveliness shows a death: the token of a killed agent went (an event); the token
        of an agent that is up and not done went: it may have died (``_confirm``)."""
        i = self._agent_of.get(name)
        if i is None:
            return  # not a token of this run's agents (another session's): ignored
        killed = self.faults.killed_at.pop(i, None)
        now = time.time()
        if killed is not None:
            self.faults.event("token_gone", i, int(self.world.last_k[i]), now,
                              after_kill_ms=round((now - killed) * 1e3, 3))
        elif self.world.up[i] and self.world.last_k[i] < self.world.K:
            back = self.tokens[i]  # this process's token, declared again: it lives
            self._spawn(self._confirm(i, now, self.children.died(
                i, lambda: back in self.router.ready.alive)))

    async def _confirm(self, i: int, gone: float, died: Awaitable[str]) -> None:
        """An unexpected death (killed by a signal, or hung without its link: then it is
        SIGKILLed, as in lockstep): agent i is down for good from its next own step, and
        the run goes on. An agent that exited by itself is left to the children's watch."""
        if (why := await died) and self.world.up[i]:
            self.world.lose(i)
            self.faults.event("died", i, int(self.world.last_k[i]) + 1, gone, why=why)
            log.warning("channel: agent %d died (liveliness token gone) at its own step %d; "
                        "down for good", i, int(self.world.last_k[i]) + 1)

    def _check_move(self, rep: RtReport) -> None:
        """The actuator bound: since its last accepted report an agent moved at most
        gamma T per own step (relative tolerance MOVE_TOLERANCE, as lockstep)."""
        w, s = self.world, self.scenario
        last = int(w.last_k[rep.agent])
        if last < 0 or rep.k <= last:
            return  # the first report, or a stale one (the world counts those)
        (x, y), (lx, ly) = rep.position.tolist(), w.latest[rep.agent].tolist()  # on floats
        gap = math.hypot(x - lx, y - ly)
        bound = s.gamma * s.T * (rep.k - last)
        scale = 1.0 + max(abs(lx), abs(ly))
        if gap > bound * (1.0 + MOVE_TOLERANCE) + MOVE_TOLERANCE * scale:
            raise WireError(f"agent {rep.agent}: moved {gap:.6g} in {rep.k - last} own "
                              f"steps, more than gamma T per step", "too_far")

    def _settle(self, upto: int) -> None:
        """The own steps below ``upto`` that every agent is past: each row built once, for
        the step log and the observer's telemetry alike."""
        steplog, telemetry = self.steplog, self.telemetry
        first = steplog.steps if telemetry is None else min(steplog.steps, telemetry.steps)
        for k in range(first, upto):
            row = self.world.row(k)
            if k >= steplog.steps:
                steplog.append(row)
            if telemetry is not None and k >= telemetry.steps:
                telemetry.row(row)
        if telemetry is not None:
            telemetry.flush()

    def _log_steps(self, upto: int) -> None:
        """Append the own steps below ``upto`` to steps.bin (flushed each step), as the
        lockstep channel does: their rows are final (every agent is past them), and a
        launcher killed without a chance to write (SIGKILL) leaves them on disk."""
        w, steplog = self.world, self.steplog
        for k in range(steplog.steps, upto):
            steplog.append(w.row(k))

    def write(self) -> Trace:
        world, out, inbox = self.world, self.out, self.inbox
        self._log_steps(world.completed)
        self.steplog.close()
        if self.window is not None:
            self._recovered(time.time(), force=True)
        trace = world.trace()
        write_trace(out / "trace.npz", trace_arrays(trace) | world.extra_arrays(), world.n)
        self.faults.write(out, world)
        summary: dict[str, Any] = trace.summary() | world.latency_summary() | self.extras() | {
            "clock": "realtime", "speed": self.speed,
            "drift": self.drift, "period_s": self.scenario.T / self.speed,
            "stale_reports": world.ignored, "skipped_steps": int(world.skipped.sum()),
            "final_report_copies": world.final_copies,
            "malformed_reports": inbox.rejected if inbox else 0,
            "rejected": dict(sorted(inbox.kinds.items())) if inbox else {},
            "rejected_by_agents": dict(sorted(self.service.refused_by_agents.items())),
            "agent_exit_codes": [c.proc.returncode for c in self.children.agents],
            "elapsed_s": time.time() - self.started,
            "epoch": None if not np.isfinite(self.t0) else self.t0,
        } | self.faults.summary(world) | world.assume.summary()
        aligned = not any(a.phase for a in self.scenario.agents)
        unpacked = self.setup.spawn and self.setup.per_process == 1 and world.n > 1
        summary["latency_warning"] = latency_warning(summary["latency_ms"], summary["period_s"],
                                                     aligned, unpacked)
        summary["representative"], summary["representative_reason"] = representative(
            summary["realtime_model"], int((world.last_k + 1).sum()), summary["latency_warning"],
            aligned, unpacked)
        for why in dict.fromkeys([summary["latency_warning"], summary["representative_reason"]]):
            if why:
                log.warning("channel: warning: %s", why)
        write_json(out / "summary.json", summary)
        return trace


class _Wake:
    """Ends the drive's wait for reports without a task and a timer per pass: a marker
    put in the report queue when the children's watch ends (its exception is then raised),
    when no report came for ``limit`` s (``last``: the wall time of the latest), or when a
    fault is due (``at``: the drive then runs what is due)."""

    WATCH, QUIET, DUE = object(), object(), object()

    def __init__(self, queue: asyncio.Queue[Any], watch: asyncio.Task[None],
                 limit: float) -> None:
        self.queue, self.watch, self.limit = queue, watch, limit
        self.last = time.time()
        self.loop = asyncio.get_running_loop()
        watch.add_done_callback(lambda _: self._put(self.WATCH))
        self._timer = self.loop.call_later(limit, self._check)
        self._due: list[asyncio.TimerHandle] = []

    def at(self, when: float) -> None:
        """Put DUE in the queue at the wall time ``when``."""
        self._due.append(self.loop.call_later(max(0.0, when - time.time()), self._put,
                                              self.DUE))

    def _put(self, marker: object) -> None:
        with contextlib.suppress(asyncio.QueueFull):  # full: the drive is not waiting
            self.queue.put_nowait(marker)

    def _check(self) -> None:
        quiet = time.time() - self.last
        if quiet >= self.limit:
            self._put(self.QUIET)
        else:
            self._timer = self.loop.call_later(self.limit - quiet, self._check)

    def fail(self, marker: object, steps: list[int]) -> None:
        """Raise what ``marker`` tells (DUE nothing: the next pass runs what is due)."""
        if marker is self.DUE:
            return
        if marker is self.QUIET:
            raise EmulationError(f"no report for {self.limit:g} s; agents at steps {steps}")
        self.watch.result()  # its exception, if it failed
        raise EmulationError("children watch ended")

    def cancel(self) -> None:
        self._timer.cancel()
        for h in self._due:
            h.cancel()


async def _either(aw: Any, watch: asyncio.Task[None]) -> Any:
    """Await ``aw`` unless the children's watch fails first (its exception is raised)."""
    fut = asyncio.ensure_future(aw)
    done, _ = await asyncio.wait({fut, watch}, return_when=asyncio.FIRST_COMPLETED)
    if fut not in done:
        fut.cancel()
        watch.result()
        raise EmulationError("children watch ended")
    return fut.result()
