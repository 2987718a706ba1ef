"""What a run of the emulator does around its clock, under either clock (``emulate``).

The channel (this process) hosts the router (a Python Zenoh session in router mode, on
tcp/127.0.0.1:PORT by default, a free port per run), spawns the agent processes in start
windows and an optional observer (``python -m rangeswarm.viz --connect ... --run ...``),
waits for their ready tokens, runs its clock (channel.lockstep or channel.realtime) and
writes the run directory as it goes. ``Launch`` holds the shared part: the run's keys,
credentials, TLS and ready ids, the children, the signals (SIGINT/SIGTERM end in
``Interrupted``), the observer's wind-down and the summary's common members. Whatever
happens (completion, a signal, a dead agent), every child is stopped and the completed
steps end up in trace.npz and summary.json.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import socket
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from rangeswarm.channel.procs import Children, process_blocks, python_module
from rangeswarm.engine.steplog import StepLog
from rangeswarm.net.auth import Credentials, Tls, process_user
from rangeswarm.net.bridge import router_config
from rangeswarm.net.ready import ReadyIds, agent_token
from rangeswarm.runs.provenance import provenance
from rangeswarm.runs.trace import Trace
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
    """Seconds to wait for: ready tokens, one round of reports (a hung agent; lockstep),
    agents leaving after the run, the observer's exit."""

    ready: float = 60.0
    step: float = 30.0
    agents_exit: float = 5.0
    observer_exit: float = 30.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class Setup:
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
    bundle: bool = True  # packed processes use the bundled wire (lockstep)
    keys: Keys | None = None  # the run's message keys (None: no tags)
    tls: bool = False  # a TLS endpoint with a certificate made for the run

    def blocks(self, n: int) -> list[tuple[int, ...]]:
        return process_blocks(n, self.per_process)

    def bundle_blocks(self, n: int) -> list[str] | None:
        """The blocks whose bundles the channel takes: the packed processes' (none with one
        agent per process); None (any) for agents started elsewhere."""
        if not self.spawn:
            return None
        return [block_name(b[0], b[-1]) for b in self.blocks(n) if len(b) > 1 and self.bundle]


class Launch:
    """One run's shared part: ``clock`` is "lockstep" or "realtime" (then ``drift``, the
    agents' clock drifts, goes to their command lines)."""

    def __init__(self, scenario: Scenario, out: Path, setup: Setup, clock: str,
                 drift: Sequence[float] | None = None) -> None:
        self.scenario, self.out, self.setup = scenario, out, setup
        self.run, self.timeouts = setup.run, setup.timeouts
        self.signum: int | None = None
        self.error: Exception | None = None
        self.reason = "completed"
        self.waited_observer = False  # the observer already had its time after the end
        self.origin = provenance("emulator", clock)  # summary.json: who ran, from when
        blocks, spawn = setup.blocks(scenario.n), setup.spawn
        # spawned processes declare their ready tokens under secret ids (net.ready)
        ready = self.ready_ids = ReadyIds.generate([*map(process_user, blocks), "viz"]) \
            if spawn else ReadyIds({})
        self.creds = Credentials.generate(self.run, blocks, realtime=clock == "realtime",
                                          ready=ready) if setup.auth and spawn else None
        self.tls = Tls.generate() if setup.tls and spawn else None
        self.tokens = [agent_token(self.run, i, ready.get(process_user(b)))
                       for b in blocks for i in b]
        self._pinned = digest_env(to_toml(scenario))  # the children check scenario.toml
        self.children = Children(out / "logs", setup.keys, self._child_env, drift)
        self.steplog = StepLog(out, scenario)  # steps.bin (and scenario.toml, for the children)

    async def main(self) -> Trace:
        """The run: the clock's ``body`` under the signals (a signal ends it: reason
        interrupted), then, whatever happened, the clock's ``write`` of the run directory."""
        try:
            with self.signals():
                await self.body()
        except asyncio.CancelledError:
            if self.signum is None:
                raise
            self.reason = "interrupted"
        finally:
            trace = self.write()
        return trace

    async def body(self) -> None:
        """The clock's part: router, children, clock, wind-down (it stops the children)."""
        raise NotImplementedError

    def write(self) -> Trace:
        """trace.npz and summary.json (the steps completed), once the children are gone."""
        raise NotImplementedError

    def _child_env(self, user: str) -> dict[str, str]:
        creds, tls = self.creds, self.tls
        return (creds.env(user) if creds else {}) | (tls.env() if tls else {}) | \
            self.ready_ids.env(user) | self._pinned

    def _on_signal(self, signum: int, task: asyncio.Task[Any]) -> None:
        if self.signum is None:
            self.signum = signum
            task.cancel()

    @contextlib.contextmanager
    def signals(self) -> Iterator[None]:
        """SIGINT and SIGTERM cancel the current task (from the main thread only)."""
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

    def open_router(self) -> zenoh.Session:
        """The router session on the run's endpoint (TLS, credentials and access control)."""
        config = router_config(self.setup.listen, self.setup.zenoh_config)
        if self.tls is not None:
            self.tls.router(config)
        if self.creds is None:
            return zenoh.open(config)
        with self.creds.router(config) as secured:  # usrpwd and access control
            return zenoh.open(secured)

    def start_observer(self) -> None:
        setup = self.setup
        if setup.observer is not None:
            self.children.start_observer(setup.observer_cmd, setup.listen, self.run,
                                         setup.observer)

    async def start_agents(self, ready: Callable[[Sequence[int]], bool],
                           change: Callable[[], Any]) -> None:
        """The agent processes through the start window (Children.start_agents)."""
        setup = self.setup
        await self.children.start_agents(
            self.scenario.n, setup.listen, self.run, self.out / "scenario.toml",
            setup.express, setup.per_process, setup.bundle, ready, change, START_WINDOW,
            self.timeouts.ready)

    async def wait_observer(self) -> None:
        """After a complete clock and the EndRecord: the observer's time to finish
        (asynchronously, so that a signal still stops everything at once)."""
        self.waited_observer = True
        if not await self.children.wait_observer(self.timeouts.observer_exit):
            log.warning("channel: observer still running %g s after the end; stopping it",
                        self.timeouts.observer_exit)

    def stop_children(self) -> None:
        """Stop every child; an observer interrupted mid-run gets a moment to record its
        queue."""
        self.children.stop(observer_drain=0.0 if self.waited_observer else 0.5)

    def extras(self) -> dict[str, Any]:
        """summary.json's members of either clock (the recording read back, if any)."""
        extra: dict[str, Any] = {
            "engine": "emulator", "provenance": self.origin, "run": self.run,
            "reason": self.reason,
            "authenticated": {"credentials": self.creds is not None,
                              "messages": self.setup.keys is not None}}
        if self.setup.observer is not None:
            extra["recording"] = recording_status(self.children, self.scenario.steps,
                                                  self.setup.observer, self.out)
        return extra


# summary.json's ``recording``: what the run's recording holds, read back from its file the
# way ``swarm review`` reads it, by a short child process (``python -m rangeswarm.viz.readback``:
# the channel itself never imports rerun); without a file, what the recorder's exit says.

def recording_status(children: Children, steps: int, observer: Sequence[str],
                     run_dir: Path) -> dict[str, Any]:
    """Whether the recording holds every step of the run in ``run_dir`` (its steps.bin), else
    what it lacks; judged by the recorder's exit alone when there is no file to read (a
    live view only) or the reader could not run."""
    process = exit_status(children, steps)
    rrd = record_file(observer)
    held = None if rrd is None else children.read_back(rrd, run_dir)
    if held is None:
        return process
    got, lacks = held
    out: dict[str, Any] = {"complete": lacks is None,
                           "recorder_exit": process["recorder_exit"], "recorded_steps": got}
    if lacks is not None:
        why = process.get("lacks")
        out["lacks"] = lacks + (f"; the recorder: {why}" if why else "")
    return out


def record_file(observer: Sequence[str]) -> Path | None:
    """The .rrd an observer's arguments name (``--record FILE``), or None."""
    for j, arg in enumerate(observer):
        if arg == "--record" and j + 1 < len(observer):
            return Path(observer[j + 1])
        if arg.startswith("--record="):
            return Path(arg.partition("=")[2])
    return None


def exit_status(children: Children, steps: int) -> dict[str, Any]:
    """What the recorder's exit says of the recording."""
    obs = children.observer
    rc = obs.proc.returncode if obs is not None else None
    if children.observer_lost is not None:
        rc, done = children.observer_lost
        lacks = (f"at least steps {done}..{steps - 1} (the recorder exited with code {rc} "
                 f"after {done} of {steps} steps)") if done < steps else \
            f"its end (the recorder exited with code {rc} before the end record)"
    elif children.observer_stopped:
        lacks = "possibly its last steps (the recorder was stopped before it had finished)"
    elif rc != 0:
        lacks = f"possibly its last steps (the recorder exited with code {rc})"
    else:
        return {"complete": True, "recorder_exit": 0}
    return {"complete": False, "recorder_exit": rc, "lacks": lacks}
