"""``emulate_realtime``: the emulator under a wall-clock (``swarm run --clock realtime``).

The channel hosts the router, spawns the agent processes (``python -m rangeswarm.agents
--clock realtime``, one agent each or a packed block of consecutive ids, each agent with its
own timer and drift) and the observer, if any, waits for their ready tokens and publishes
``RtStart`` (a common epoch a little ahead, the speed). From then on there is no barrier:
each agent ticks on its own timer and the channel handles each report on arrival
(``RtWorld``): deliveries judged against the latest known positions, acks, energy, latency,
and the scenario's faults (``RtFaults``: loss and held deliveries in the world, crashes as
SIGKILLs and fresh processes, channel restarts as a new router session). When every agent's
step-K report is in, the channel publishes ``RtEnd`` and retires its liveliness token (the
agents leave) and writes the run directory (events.jsonl included); on SIGINT/SIGTERM or a
failed child it stops every child and writes the completed steps.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
import uuid
from collections.abc import Awaitable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from rangeswarm.channel.emulator import (
    START_WINDOW,
    VIZ,
    EmulationError,
    Interrupted,
    free_port,
)
from rangeswarm.channel.procs import process_blocks
from rangeswarm.channel.recording import recording_status
from rangeswarm.channel.rtfaults import RtFaults
from rangeswarm.channel.rtobserver import RtTelemetry
from rangeswarm.channel.rtprocs import RtChildren, RtRouter
from rangeswarm.channel.rtservice import RtService
from rangeswarm.channel.shell import MOVE_TOLERANCE
from rangeswarm.engine.rtassume import representative
from rangeswarm.engine.rtworld import Outgoing, RtWorld, latency_warning
from rangeswarm.engine.steplog import StepLog
from rangeswarm.model.policies import resolve
from rangeswarm.net.auth import Credentials, Tls, process_user
from rangeswarm.net.bridge import Inbox, Liveliness, loopback
from rangeswarm.net.ready import ReadyIds, agent_token, viz_token
from rangeswarm.runs.atomic import write_text
from rangeswarm.runs.progress import ProgressBar
from rangeswarm.runs.provenance import now, provenance, write_json
from rangeswarm.runs.rundir import private_dir
from rangeswarm.runs.trace import Trace, trace_arrays
from rangeswarm.runs.tracefile import write_trace
from rangeswarm.spec.pin import digest_env
from rangeswarm.spec.scenario import Scenario, to_toml
from rangeswarm.wire.mac import Keys, sealer
from rangeswarm.wire.messages import WireError
from rangeswarm.wire.realtime import RtReport, RtStart, decode_report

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


def emulate_realtime(scenario: Scenario, out: Path, *, speed: float = 1.0,
                     drift: Sequence[float] | None = None, port: int | None = None,
                     ready_timeout: float = 60.0, quiet: bool = True,
                     observer: Sequence[str] | None = None,
                     observer_cmd: Sequence[str] = VIZ, tls: bool = False,
                     auth: bool = True, macs: bool | None = None,
                     agents_per_process: int = 1) -> Trace:
    """Run ``scenario`` in real time at ``speed`` (period T / speed s); write ``out``.

    ``drift``: per-agent clock drift overriding the scenario's ``agents[i].drift``.
    ``observer``: arguments of an observer (``observer_cmd --connect EP --run RUN
    *observer``, by default ``python -m rangeswarm.viz``) started before the clock, which gets the
    run's telemetry (channel.rtobserver) and records it. ``tls``: a TLS endpoint with a
    certificate made for the run (rangeswarm.net.auth.Tls), trusted by every child; ``auth``
    (default; False is ``--insecure``): per-run Zenoh credentials for every child and the
    allow-list access control on the router (rangeswarm.net.auth.Credentials); ``macs`` (default:
    as ``auth``): every message authenticated with per-run keys (rangeswarm.wire.mac).
    ``agents_per_process``: M agents in each process (ceil(N / M) processes; crash faults
    act on one agent's process and need M = 1). Raises
    Interrupted on SIGINT/SIGTERM (main thread) and EmulationError when a child fails or
    nothing arrives for a while; the run directory holds the completed steps."""
    if not speed > 0 or not np.isfinite(speed):
        raise ValueError(f"speed: must be positive, got {speed!r}")
    drifts = run_drift(scenario, drift)
    if agents_per_process < 1:
        raise ValueError(f"agents per process: must be >= 1, got {agents_per_process}")
    if agents_per_process > 1 and scenario.faults.crashes:
        raise ValueError("agents per process > 1 works without crash faults (they act on "
                         "one agent's process)")
    resolve(scenario.policy)  # a policy that cannot be imported fails here, before any child
    out = private_dir(Path(out), str(out))  # the children read it (rangeswarm.runs.rundir)
    write_text(out / "scenario.toml", to_toml(scenario), mode=0o600)  # the children read it
    job = _Run(scenario, out, speed, drifts, port or free_port(), ready_timeout, quiet,
               Tls.generate() if tls else None, auth,
               Keys.generate() if (auth if macs is None else macs) else None,
               agents_per_process)
    job.observer, job.observer_cmd = observer, observer_cmd
    return asyncio.run(job.main())


class _Run:
    """One real-time run: the router, the children, the world, the faults."""

    def __init__(self, scenario: Scenario, out: Path, speed: float, drift: list[float],
                 port: int, ready_timeout: float, quiet: bool, tls: Tls | None,
                 auth: bool, keys: Keys | None = None, per_process: int = 1) -> None:
        self.scenario, self.out, self.speed, self.drift = scenario, out, speed, drift
        self.ready_timeout, self.quiet, self.tls = ready_timeout, quiet, tls
        self.world = RtWorld(scenario, speed)
        self.faults = RtFaults(scenario, drift, speed)
        self.run, self.listen = "rt" + uuid.uuid4().hex[:12], loopback(port)
        if tls is not None:
            self.listen = self.listen.replace("tcp/", "tls/", 1)
        self.per_process = per_process
        blocks = process_blocks(scenario.n, per_process)
        user_of = {i: process_user(b) for b in blocks for i in b}
        ready = self.ready_ids = ReadyIds.generate([*(process_user(b) for b in blocks), "viz"])
        self.tokens = [agent_token(self.run, i, ready.get(user_of[i])) for i in range(scenario.n)]
        self._agent_of = {t: i for i, t in enumerate(self.tokens)}
        creds = self.creds = Credentials.generate(self.run, blocks, realtime=True,
                                                  ready=ready) if auth else None

        pinned = digest_env(to_toml(scenario))  # the children check scenario.toml

        def child_env(user: str) -> dict[str, str]:
            return (creds.env(user) if creds else {}) | (tls.env() if tls else {}) | \
                ready.env(user) | pinned

        self.keys = keys
        self.children = RtChildren(out / "logs", drift, child_env, keys)
        self.children.steps_done = lambda: self.world.completed
        self.t0 = float("nan")
        self.tasks: set[asyncio.Task[None]] = set()  # restarts on their way
        self.window: dict[str, Any] | None = None  # the channel restart being recovered
        self.observer: Sequence[str] | None = None
        self.observer_cmd: Sequence[str] = VIZ
        self.telemetry: RtTelemetry | None = None
        self.ended = False
        self.ended_waited = False  # the observer had its time after the end
        self.steplog: StepLog | None = None  # steps.bin: own steps every agent is past
        self.service = RtService(self.world, self.faults, speed, self._publish, time.time,
                                 self._crash)

    async def main(self) -> Trace:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        signals: list[int] = []

        def on_signal(signum: int) -> None:
            signals.append(signum)
            task.cancel()

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, on_signal, sig)
        started = time.time()
        reason, error = "completed", None
        n, K = self.scenario.n, self.scenario.steps

        def decode(b: bytes, key_expr: str) -> RtReport:
            tail = key_expr.rsplit("/", 1)[-1]
            if not (tail.isdecimal() and int(tail) < n and tail == str(int(tail))):
                raise WireError(f"key {key_expr}: no such agent", "bad_id")
            rep = decode_report(sealer(self.keys, tail, key_expr).open(b), n, K)
            if rep.agent != int(tail):
                raise WireError(f"report of agent {rep.agent} on {key_expr}",
                                  "impersonation")
            self._check_move(rep)
            return rep

        inbox: Inbox[RtReport] = Inbox(loop, decode, 1 << 16, "channel")
        ready = Liveliness(loop, self._token_gone)
        if self.observer is not None:
            self.telemetry = RtTelemetry(self.world)
            self.faults.on_event = self.telemetry.event
        router = self.router = RtRouter(self.listen, self.run, n, ready, inbox, self.telemetry,
                                        self.tls, self.creds, self.keys,
                                        viz_token(self.run, self.ready_ids.get("viz")))
        self.steplog = StepLog(self.out, self.scenario)
        try:
            router.open()
            await self._drive(inbox, ready)
        except asyncio.CancelledError:
            if not signals:
                raise
            reason = "interrupted"
        except EmulationError as exc:
            reason, error = "failed", exc
        except Exception as exc:  # a child failed (ChildFailed), Zenoh, a full disk
            reason, error = "failed", EmulationError(str(exc))
            error.__cause__ = exc  # the CLI reports a WriteFailed (full disk) as such
        finally:
            self.service.cancel()
            for t in self.tasks:
                t.cancel()
            self._end("interrupted" if signals else reason)
            self.children.stop(observer_drain=0.0 if self.ended_waited else 0.5)
            router.close()
            codes = [c.proc.returncode for c in self.children.agents]
            self._log_steps(self.world.completed)
            self.steplog.close()
            trace = self._write(started, reason, codes, inbox.rejected, dict(inbox.kinds))
        if signals:
            raise Interrupted(signals[0], trace)
        if error is not None:
            error.trace = trace
            raise error
        return trace

    async def _drive(self, inbox: Inbox[RtReport], ready: Liveliness) -> None:
        world, children, n, K = self.world, self.children, self.scenario.n, self.scenario.steps
        if self.observer is not None:
            children.start_observer(self.observer_cmd, self.listen, self.run, self.observer)
        watch = asyncio.create_task(children.watch(
            lambda i: bool(world.last_k[i] >= K or not world.up[i])))
        tokens = self.tokens
        await _either(children.start_agents(  # a window, as in lockstep
            n, self.listen, self.run, self.out / "scenario.toml", True, self.per_process, True,
            lambda ids: all(tokens[i] in ready.alive or world.gone[i] for i in ids),
            ready.wait_change, START_WINDOW, self.ready_timeout), watch)
        try:
            async with asyncio.timeout(self.ready_timeout):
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
                                 f"{self.ready_timeout:g} s") from None
        if self.telemetry is not None:
            self.telemetry.start(self.run, to_toml(self.scenario))
        self.t0 = self.faults.t0 = self.service.t0 = time.time() + LEAD
        start = children.start = RtStart(self.t0, self.speed)
        self.router.put_start(start)
        children.clock_started = True  # from now on the recorder may die: no abort
        if self.faults.channel_restarts:
            self._spawn(self._channel_restarts())
        quiet_limit = max(5.0, 50 * self.scenario.T / self.speed)
        bar, shown = ProgressBar("realtime", enabled=not self.quiet), 0
        while not world.final:
            try:
                async with asyncio.timeout(quiet_limit):
                    rep = await _either(inbox.get(), watch)
            except TimeoutError:
                raise EmulationError(f"no report for {quiet_limit:g} s; agents at steps "
                                     f"{world.last_k.tolist()}") from None
            now = time.time()
            self.service.on_report(rep, now)
            if self.window is not None:
                self._recovered(now)
            if self.telemetry is not None:
                self.telemetry.advance()
                self.telemetry.flush()
            if world.completed != shown:
                shown = world.completed
                bar(shown, K)
                self._log_steps(world.settled)
        self._end("completed")
        self.router.retire(K)
        await children.wait_agents(5.0)
        if self.telemetry is not None and not await self.telemetry.drain(10.0):
            log.warning("channel: %d telemetry records never reached the observer",
                        len(self.telemetry.queue))
        self.ended_waited = True
        if self.observer is not None and not await children.wait_observer(30.0):
            log.warning("channel: observer still running 30 s after the end; stopping it")
        watch.cancel()

    def _end(self, reason: str) -> None:
        """The EndRecord for the observer, once."""
        if self.telemetry is not None and not self.ended:
            self.ended = True
            with contextlib.suppress(zenoh.ZError):
                self.telemetry.end(reason)

    def _crash(self, i: int, k: int, restart: int) -> None:
        """A crash fault at agent i's own step k: SIGKILL its process, and restart a fresh
        one at the due time of its own step ``restart`` (-1: down for good)."""
        world, faults = self.world, self.faults
        self.children.kill_agent(i)
        faults.killed_at[i] = time.time()
        faults.event("crash", i, k, time.time(), restart=None if restart < 0 else restart)
        if restart < 0:
            world.gone[i] = True
        else:
            self._spawn(self._respawn(i, restart, world.latest[i].copy()))

    def _publish(self, out: Outgoing) -> None:
        pub = self.router.pubs[out.to]
        status: Any = pub.matching_status  # a MatchingStatus (the stub says bool)
        if self.window is not None and not status.matching:
            self.window["unmatched_deliveries"] += 1  # nobody subscribed yet: lost
        pub.put(self.router.seals[out.to].seal(out.message.to_wire()))

    def _spawn(self, coro: Any) -> None:
        t = asyncio.create_task(coro)
        self.tasks.add(t)
        t.add_done_callback(self._done)

    def _done(self, t: asyncio.Task[None]) -> None:
        self.tasks.discard(t)
        if not t.cancelled() and t.exception() is not None:
            log.error("channel: fault task failed: %r", t.exception())

    async def _respawn(self, i: int, r: int, position: np.ndarray) -> None:
        """A fresh process of agent i at the due time of its own step r (no memory)."""
        await asyncio.sleep(max(0.0, self.faults.due_time(i, r) - time.time()))
        self.world.resume(i, time.time())
        self.children.restart_agent(i, r, position.tolist())
        self.faults.event("restart", i, r, time.time(), position=position.tolist())

    async def _channel_restarts(self) -> None:
        for step, due in self.faults.channel_restart_times():
            await asyncio.sleep(max(0.0, due - time.time()))
            if self.world.final:
                return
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
        gap = float(np.hypot(*(rep.position - w.latest[rep.agent])))
        bound = s.gamma * s.T * (rep.k - last)
        scale = 1.0 + float(np.max(np.abs(w.latest[rep.agent])))
        if gap > bound * (1.0 + MOVE_TOLERANCE) + MOVE_TOLERANCE * scale:
            raise WireError(f"agent {rep.agent}: moved {gap:.6g} in {rep.k - last} own "
                              f"steps, more than gamma T per step", "too_far")

    def _log_steps(self, upto: int) -> None:
        """Append the own steps below ``upto`` to steps.bin (flushed each step), as the
        lockstep channel does: their rows are final (every agent is past them), and a
        launcher killed without a chance to write (SIGKILL) leaves them on disk."""
        w, steplog = self.world, self.steplog
        assert steplog is not None
        for k in range(steplog.steps, upto):
            steplog.append(w.row(k))

    def _write(self, started: float, reason: str, codes: list[int | None],
               malformed: int, rejected: dict[str, int]) -> Trace:
        world, out = self.world, self.out
        if self.window is not None:
            self._recovered(time.time(), force=True)
        trace = world.trace()
        write_trace(out / "trace.npz", trace_arrays(trace) | world.extra_arrays(), world.n)
        self.faults.write(out, world)
        summary: dict[str, Any] = trace.summary() | world.latency_summary() | {
            "engine": "emulator", "clock": "realtime", "speed": self.speed,
            "drift": self.drift, "period_s": self.scenario.T / self.speed, "reason": reason,
            "stale_reports": world.ignored, "skipped_steps": int(world.skipped.sum()),
            "final_report_copies": world.final_copies,
            "malformed_reports": malformed, "rejected": dict(sorted(rejected.items())),
            "rejected_by_agents": dict(sorted(self.service.refused_by_agents.items())),
            "authenticated": {"credentials": self.creds is not None,
                              "messages": self.keys is not None},
            "agent_exit_codes": codes,
            "elapsed_s": time.time() - started,
            "epoch": None if not np.isfinite(self.t0) else self.t0,
        } | self.faults.summary(world) | world.assume.summary()
        if self.observer is not None:
            summary["recording"] = recording_status(self.children, self.scenario.steps,
                                                    self.observer, out)
        summary["latency_warning"] = latency_warning(summary["latency_ms"], summary["period_s"])
        summary["representative"], summary["representative_reason"] = representative(
            summary["realtime_model"], int((world.last_k + 1).sum()), summary["latency_warning"])
        for why in dict.fromkeys([summary["latency_warning"], summary["representative_reason"]]):
            if why:
                log.warning("channel: warning: %s", why)
        summary["provenance"] = provenance("emulator", "realtime", now(started))
        write_json(out / "summary.json", summary)
        return trace


async def _either(aw: Any, watch: asyncio.Task[None]) -> Any:
    """Await ``aw`` unless the children's watch fails first (its exception is raised)."""
    fut = asyncio.ensure_future(aw)
    done, _ = await asyncio.wait({fut, watch}, return_when=asyncio.FIRST_COMPLETED)
    if fut not in done:
        fut.cancel()
        watch.result()
        raise EmulationError("children watch ended")
    return fut.result()
