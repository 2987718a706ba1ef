"""``emulate``: one run of the Zenoh emulator, from a Scenario to a run directory.

This process is the channel: it hosts the router (a Python Zenoh session in router mode on
tcp/127.0.0.1:PORT, a free port per run), spawns the N agent processes (and an optional
observer, ``python -m rangeswarm.viz --connect ... --run ...``), waits for their ready tokens, runs
the lockstep clock and writes the run directory as it goes. Whatever happens (completion,
SIGINT/SIGTERM, a dead agent), every child is stopped and the completed steps end up in
trace.npz and summary.json.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import signal
import socket
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from rangeswarm.channel.faults import FaultDriver, wait_until
from rangeswarm.channel.procs import ChildFailed, Children, process_blocks, python_module
from rangeswarm.channel.recording import recording_status
from rangeswarm.channel.shell import AgentLost, ChannelShell, StartTimeout, StepTimeout
from rangeswarm.engine.steplog import StepLog, finish, recover
from rangeswarm.engine.world import World
from rangeswarm.model.policies import resolve
from rangeswarm.net.auth import Credentials, Tls, process_user
from rangeswarm.net.bridge import loopback, router_config
from rangeswarm.net.ready import ReadyIds, agent_token, viz_token
from rangeswarm.runs.atomic import WriteFailed
from rangeswarm.runs.progress import ProgressBar
from rangeswarm.runs.provenance import provenance
from rangeswarm.runs.rundir import private_dir
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.engines import require_lockstep
from rangeswarm.spec.pin import digest_env
from rangeswarm.spec.scenario import Scenario, to_toml
from rangeswarm.wire.bundle import block_name
from rangeswarm.wire.mac import Keys

log = logging.getLogger("channel")
VIZ = tuple(python_module("rangeswarm.viz"))
START_WINDOW = max(8, 4 * (os.cpu_count() or 1))  # agent processes starting at once


class EmulationError(RuntimeError):
    """A run that could not complete (a child failed, a start timed out); ``trace`` holds
    the completed steps, also written to the run directory."""

    def __init__(self, message: str, trace: Trace | None = None) -> None:
        super().__init__(message)
        self.trace = trace


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the run; ``trace`` holds the completed steps."""

    def __init__(self, signum: int, trace: Trace | None = None) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum
        self.trace = trace


@dataclass(frozen=True)
class Timeouts:
    """Seconds to wait for: ready tokens, one round of reports (a hung agent), agents
    leaving after the run, the observer's exit."""

    ready: float = 60.0
    step: float = 30.0
    agents_exit: float = 5.0
    observer_exit: float = 30.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_key(name: str) -> str:
    """A key-safe run name (letters, digits, '-', '_', '.'): the run directory's name by
    default, so that ``python -m rangeswarm.viz --run <dir name>`` finds a served run."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".")
    return cleaned or "run"


def emulate(
    scenario: Scenario,
    out: Path,
    quiet: bool = True,
    *,
    observer: Sequence[str] | None = None,
    observer_cmd: Sequence[str] = VIZ,
    port: int | None = None,
    run: str | None = None,
    timeouts: Timeouts = Timeouts(),
    progress: Callable[[int, int], None] | None = None,
    express: bool = True,
    auth: bool = True,
    tls: bool = False,
    agents_per_process: int = 1,
    bundle: bool = True,
    macs: bool | None = None,
) -> Trace:
    """Run ``scenario`` on real processes; write ``out`` and return its Trace.

    The channel (this process) listens on tcp/127.0.0.1:``port`` (a free port by default)
    and spawns the agent processes, ``agents_per_process`` agents in each (ceil(N / M)
    processes). observer: extra arguments of an observer to start
    before the clock (None: no observer); it is run as ``observer_cmd --connect EP --run
    RUN *observer`` and must declare the liveliness token ``swarm/<run>/ready/viz``.
    ``progress(done, total)`` is called after each completed step (default: a
    ProgressBar unless quiet). ``express``: Zenoh express publication of reports and
    deliveries (see bench/bench_emulator.py). Raises Interrupted on SIGINT/SIGTERM (when
    called from the main thread) and EmulationError when a child fails; the run
    directory holds the completed steps in both cases. ``auth`` (default; False is
    ``swarm run --insecure``): per-run Zenoh credentials for every child and an allow-list
    access control on the router (rangeswarm.net.auth); ``macs`` (default: as ``auth``): every
    message authenticated with per-run keys (rangeswarm.wire.mac); ``tls``: a TLS endpoint with
    a certificate made for the run (rangeswarm.net.auth). ``bundle``: processes of several agents
    send one bundled report and get one bundled delivery per step (rangeswarm.wire.bundle);
    False: one message per agent each way, as with one agent per process.
    """
    require_lockstep(scenario, "the lockstep clock")
    resolve(scenario.policy)  # a policy that cannot be imported fails here, before any child
    if agents_per_process > 1 and scenario.faults.crashes:
        raise ValueError("agents per process > 1 works without crash faults (they act on "
                         "one agent's process)")
    listen = loopback(port or free_port())
    setup = _Setup(listen.replace("tcp/", "tls/", 1) if tls else listen,
                   run or "r" + uuid.uuid4().hex[:12], spawn=True, observer=observer,
                   observer_cmd=observer_cmd, express=express, timeouts=timeouts, auth=auth,
                   per_process=agents_per_process, bundle=bundle,
                   keys=Keys.generate() if (auth if macs is None else macs) else None)
    # the children read scenario.toml from it: this user's only (rangeswarm.runs.rundir)
    return _execute(scenario, private_dir(Path(out), str(out)), setup, progress, quiet)


def serve(
    scenario: Scenario,
    out: Path,
    listen: str,
    quiet: bool = True,
    *,
    run: str | None = None,
    zenoh_config: str | None = None,
    wait_viz: bool = False,
    timeouts: Timeouts = Timeouts(ready=600.0),
    progress: Callable[[int, int], None] | None = None,
    keys: Keys | None = None,
) -> Trace:
    """The channel alone (docs/deploy.md: ``python -m rangeswarm.channel``): listen on ``listen``,
    wait for the N agents started elsewhere (``python -m rangeswarm.agents --connect ...``), run the
    clock and write ``out``. The run key defaults to ``run_key(out.name)``; agents
    without ``--run`` find it from the channel's liveliness token. An agent whose
    liveliness token goes before its final report ends the run with EmulationError.
    ``wait_viz``: also wait for ``swarm/<run>/ready/viz`` before the clock starts.
    ``keys``: the run's message keys (a master key shared by the deployment, e.g.
    ``rangeswarm.wire.mac.Keys.from_env()``), or None: messages without tags.
    """
    out = Path(out)
    require_lockstep(scenario, "the lockstep clock")
    if scenario.faults.crashes:
        raise EmulationError("scheduled crashes need `emulate` (the launcher kills and "
                             "restarts the agent processes); serve cannot")
    setup = _Setup(listen, run or run_key(out.resolve().name), spawn=False,
                   wait_viz=wait_viz, zenoh_config=zenoh_config, timeouts=timeouts,
                   keys=keys, auth=False)
    return _execute(scenario, out, setup, progress, quiet)


@dataclass(frozen=True)
class _Setup:
    listen: str
    run: str
    spawn: bool  # start the agents here (emulate) or wait for external ones (serve)
    observer: Sequence[str] | None = None
    observer_cmd: Sequence[str] = VIZ
    wait_viz: bool = False
    zenoh_config: str | None = None
    express: bool = True
    timeouts: Timeouts = Timeouts()
    auth: bool = True  # spawned children: per-run credentials and the allow-list
    per_process: int = 1  # agents per spawned process
    bundle: bool = True  # packed processes use the bundled wire
    keys: Keys | None = None  # the run's message keys (None: no tags)

    def blocks(self, n: int) -> list[tuple[int, ...]]:
        return process_blocks(n, self.per_process)

    def bundle_blocks(self, n: int) -> list[str] | None:
        """The blocks whose bundles the channel takes: the packed processes' (none with one
        agent per process); None (any) for agents started elsewhere."""
        if not self.spawn:
            return None
        return [block_name(b[0], b[-1]) for b in self.blocks(n) if len(b) > 1 and self.bundle]


def _execute(scenario: Scenario, out: Path, setup: _Setup,
             progress: Callable[[int, int], None] | None, quiet: bool) -> Trace:
    job = _Run(scenario, out, setup, progress or ProgressBar("emulate", enabled=not quiet))
    trace = asyncio.run(job.main())
    if job.signum is not None:
        raise Interrupted(job.signum, trace)
    if job.error is not None:
        raise EmulationError(str(job.error), trace) from job.error
    return trace


@contextlib.contextmanager
def _open_router(config: zenoh.Config, creds: Credentials | None) -> Iterator[zenoh.Session]:
    if creds is None:
        with zenoh.open(config) as session:
            yield session
        return
    with creds.router(config) as secured:
        session = zenoh.open(secured)
    with session:
        yield session


class _Run:
    def __init__(self, scenario: Scenario, out: Path, setup: _Setup,
                 progress: Callable[[int, int], None]) -> None:
        self.scenario, self.out, self.setup, self.progress = scenario, out, setup, progress
        self.run, self.timeouts = setup.run, setup.timeouts
        self.signum: int | None = None
        self.error: Exception | None = None
        self.reason = "completed"
        self.ended = False
        self.faults: FaultDriver | None = None
        self.waited_observer = False  # the observer already had its time after the end
        self.origin = provenance("emulator", "lockstep")  # summary.json: who ran, from when
        self.steplog: StepLog | None = None

    def _on_signal(self, signum: int, task: asyncio.Task[Any]) -> None:
        if self.signum is None:
            self.signum = signum
            task.cancel()

    @contextlib.contextmanager
    def _signals(self) -> Iterator[None]:
        loop, task = asyncio.get_running_loop(), asyncio.current_task()
        assert task is not None
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig, task)
                installed.append(sig)
            except (ValueError, RuntimeError):  # not the main thread
                pass
        try:
            yield
        finally:
            for sig in installed:
                loop.remove_signal_handler(sig)

    async def main(self) -> Trace:
        steplog = StepLog(self.out, self.scenario)
        setup, n = self.setup, self.scenario.n
        # spawned processes declare their ready tokens under secret ids (channel.ready)
        ready = ReadyIds.generate([*map(process_user, setup.blocks(n)), "viz"]) \
            if setup.spawn else ReadyIds({})
        creds = Credentials.generate(self.run, setup.blocks(n), ready=ready) \
            if setup.auth and setup.spawn else None
        tls = Tls.generate() if setup.listen.startswith("tls/") and setup.spawn else None

        pinned = digest_env(to_toml(self.scenario))  # the children check scenario.toml

        def child_env(user: str) -> dict[str, str]:
            return (creds.env(user) if creds else {}) | (tls.env() if tls else {}) | \
                ready.env(user) | pinned

        tokens = [agent_token(self.run, i, ready.get(process_user(b)))
                  for b in setup.blocks(n) for i in b]

        children = Children(self.out / "logs", setup.keys, child_env)
        children.steps_done = lambda: steplog.steps
        self.steplog = steplog
        shell: ChannelShell | None = None
        try:
            config = router_config(self.setup.listen, self.setup.zenoh_config)
            if tls is not None:
                tls.router(config)
            with self._signals(), _open_router(config, creds) as session:
                shell = ChannelShell(session, self.run, n, asyncio.get_running_loop(),
                                     setup.express, setup.keys, self.scenario.gamma,
                                     setup.bundle_blocks(n), tokens,
                                     viz_token(self.run, ready.get("viz")))
                try:
                    await self._drive(shell, steplog, children)
                    await self._wind_down(shell, children)
                except* (ChildFailed, AgentLost, StartTimeout, StepTimeout,
                         WriteFailed) as group:  # WriteFailed: steps.bin, a full disk
                    self.error = group.exceptions[0]
                    self.reason = "failed"
                finally:
                    self._end(shell)
                    # an observer interrupted mid-run gets a moment to record its queue
                    children.stop(observer_drain=0.0 if self.waited_observer else 0.5)
                    shell.close()
        except asyncio.CancelledError:
            if self.signum is None:
                raise
            self.reason = "interrupted"
        finally:
            children.stop()
            steplog.close()
            if self.reason == "interrupted" and self._clock_done():
                self.reason = "completed"  # the signal came after the last step
            extra = {"engine": "emulator", "provenance": self.origin, "run": self.run,
                     "reason": self.reason,
                     "malformed_reports": shell.malformed if shell else 0,
                     "rejected": shell.rejected if shell else {},
                     "rejected_by_agents": dict(sorted(shell.refused_by_agents.items()))
                     if shell else {},
                     "authenticated": {"credentials": creds is not None,
                                       "messages": setup.keys is not None},
                     "taken": dict(sorted(shell.taken.items())) if shell else {},
                     "events": self.faults.events if self.faults else [],
                     "epoch": self.faults.t0 if self.faults else None}
            if self.setup.observer is not None:
                extra["recording"] = recording_status(
                    children, self.scenario.steps, self.setup.observer, self.out)
            try:
                trace = finish(self.out, extra)
            except WriteFailed as exc:  # a full disk: steps.bin holds the steps
                self.error = self.error if isinstance(self.error, WriteFailed) else exc
                trace = recover(self.out)
        return trace

    def _clock_done(self) -> bool:
        return self.steplog is not None and self.steplog.steps == self.scenario.steps

    async def _drive(self, shell: ChannelShell, steplog: StepLog, children: Children) -> None:
        setup = self.setup
        if setup.observer is not None:
            children.start_observer(setup.observer_cmd, setup.listen, self.run,
                                    setup.observer)
        faults = self.faults = self._fault_driver(shell, children)
        shell.tolerate_deaths = setup.spawn
        if setup.spawn:
            shell.confirm_death = lambda i: children.died(i, lambda: shell.alive(i))
        async with asyncio.TaskGroup() as tg:
            # spawned agents: their exit codes and stderr; external ones: their tokens
            watch = tg.create_task(
                children.watch(lambda i: bool(shell.finished[i] or faults.down[i]))
                if setup.spawn else shell.watch_agents())
            if setup.spawn:
                await children.start_agents(
                    self.scenario.n, setup.listen, self.run, self.out / "scenario.toml",
                    setup.express, setup.per_process, setup.bundle,
                    lambda ids: all(shell.alive(i) for i in ids),
                    shell.ready.wait_change, START_WINDOW, self.timeouts.ready)
            await shell.wait_ready(setup.observer is not None or setup.wait_viz,
                                   self.timeouts.ready)
            children.clock_started = True  # from now on the recorder may die: no abort
            await shell.run_clock(World(self.scenario), steplog, self.progress,
                                  self.timeouts.step, faults)
            shell.retire()  # every final report is in: the agents may leave
            watch.cancel()

    def _fault_driver(self, shell: ChannelShell, children: Children) -> FaultDriver:
        """Crashes kill and restart the spawned agent processes (not possible in serve)."""
        if not self.setup.spawn:
            return FaultDriver(self.scenario)

        async def respawn(i: int, k: int, position: Any) -> None:
            if not await wait_until(lambda: not shell.alive(i),
                                    shell.ready.wait_change, self.timeouts.ready):
                raise StartTimeout(f"agent {i}: the crashed process's token is still alive")
            children.restart_agent(i, k, position)

        return FaultDriver(self.scenario, children.kill_agent, respawn)

    async def _wind_down(self, shell: ChannelShell, children: Children) -> None:
        """After a complete clock: let agents leave, end the telemetry, wait for the
        observer (asynchronously, so that a signal still stops everything at once)."""
        await children.wait_agents(self.timeouts.agents_exit)
        self._end(shell)
        self.waited_observer = True
        if not await children.wait_observer(self.timeouts.observer_exit):
            log.warning("channel: observer still running %g s after the end; stopping it",
                        self.timeouts.observer_exit)

    def _end(self, shell: ChannelShell) -> None:
        """Publish the EndRecord, once."""
        if self.ended:
            return
        self.ended = True
        reason = "interrupted" if self.signum is not None and not self._clock_done() \
            else self.reason
        with contextlib.suppress(zenoh.ZError):
            shell.publish_end(reason)
