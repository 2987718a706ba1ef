"""The emulator's child processes under either clock: the agents (one or several per
process) and an optional observer.

Children are started with ``subprocess`` (fork + exec, nothing of this interpreter runs in
the child, so the Zenoh session of the channel is never forked) in a new session, so that
a terminal's Ctrl-C reaches only the launcher, which then stops them in order. Each
child's stderr goes to ``<run>/logs/<name>.log``; a failure reports the exit code and the
last lines of that log.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import shutil
import signal
import site
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Generator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rangeswarm.model.policies import POLICY_ROOT_ENV, policy_root
from rangeswarm.net.auth import process_user
from rangeswarm.net.lifeline import PARENT_ENV
from rangeswarm.wire.bundle import block_name
from rangeswarm.wire.mac import KEYS_ENV, RUN_KEY_ENV, Keys
from rangeswarm.wire.realtime import RtStart

log = logging.getLogger("channel")


def python_module(module: str) -> list[str]:
    """``python -P -m MODULE``: the launcher's interpreter, without the working directory
    (or the script's) on sys.path, so that a ``msgpack.py`` or ``numpy.py`` lying in the
    directory a run is started from never runs in a child. The project's own package comes
    from ``child_pythonpath``."""
    return [sys.executable, "-P", "-m", module]


def package_dir() -> Path:
    """The folder of the launcher's own rangeswarm package (installed, or a checkout's)."""
    import rangeswarm

    return Path(rangeswarm.__file__).absolute().parent


def _installed(package: Path) -> bool:
    """Whether the package lies in a site-packages folder (found by any child as is)."""
    sites = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    return package.resolve().parent in sites


PATH_DIR = "python-path"  # in the logs folder, while the children run: see package_path


def package_path(folder: Path) -> str | None:
    """``folder`` (in the run's private logs folder, mode 0700), made to hold only a link
    ``rangeswarm`` to the launcher's package: on a child's path it brings that package and
    nothing else (never the checkout root, where a planted ``numpy.py`` would run in every
    child); None when the package is installed in site-packages."""
    package = package_dir()
    if _installed(package):
        return None
    link = folder / "rangeswarm"
    if not link.is_symlink():
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        link.symlink_to(package.resolve(), target_is_directory=True)
    return str(folder)


def child_pythonpath(current: str | None, folder: Path) -> str | None:
    """PYTHONPATH of a child: the launcher's package alone first (``package_path``), then
    what the launcher had (None: none at all)."""
    parts = [p for p in (package_path(folder), current) if p]
    return os.pathsep.join(parts) if parts else None


POLL = 0.05  # seconds between liveness checks of the children (off the step path)


class ChildFailed(RuntimeError):
    """A child process that failed to start or died before its work was done."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    exited_at: float | None = None
    ids: tuple[int, ...] = ()  # the agents this process runs

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return "(no stderr log)"
        return "\n".join("    " + line for line in text[-lines:]) or "    (stderr empty)"

    def failure(self, why: str) -> ChildFailed:
        return ChildFailed(f"{self.name} (pid {self.proc.pid}) {why}; last stderr lines:\n"
                           f"{self.tail()}")


def process_blocks(n: int, per_process: int) -> list[tuple[int, ...]]:
    """The agent ids of each process: ``per_process`` consecutive ids (the last one may
    hold fewer)."""
    if per_process < 1:
        raise ValueError(f"agents per process: must be >= 1, got {per_process}")
    return [tuple(range(first, min(n, first + per_process)))
            for first in range(0, n, per_process)]


class Children:
    """Starts, watches and stops the run's child processes. ``keys``: the run's message
    keys (rangeswarm.wire.mac); each child gets those of its own labels in its environment.
    ``drift``: the agents' clock drifts under the real-time clock (None: lockstep); once
    its epoch is set (``start``), a (re)spawned real-time agent is told it on its command
    line."""

    def __init__(self, log_dir: Path, keys: Keys | None = None,
                 env: Callable[[str], dict[str, str]] | None = None,
                 drift: Sequence[float] | None = None) -> None:
        self.log_dir = log_dir
        self.env = env  # extra environment of a child by Zenoh user (auth credentials)
        self.keys = keys
        self.drift = drift
        self.start: RtStart | None = None
        self.agents: list[Child] = []
        self.observer: Child | None = None
        # the recorder (observer) may die once the clock runs: the run goes on without it
        self.clock_started = False
        self.steps_done: Callable[[], int] = lambda: 0
        self.observer_lost: tuple[int, int] | None = None  # (exit code, steps done then)
        # the EndRecord is out: the recorder's exit from then on is its normal end
        self.observer_ended = False
        self.observer_stopped = False  # still running at stop(): signalled

    def labels(self, ids: Sequence[int]) -> list[str]:
        """The key labels of the process running ``ids``: each agent's, its block's (the
        bundles), and under the real-time clock the one of what the channel sends every
        agent (start, end)."""
        block = [block_name(ids[0], ids[-1])] if len(ids) > 1 else []
        return [*map(str, ids), *block, *(["all"] if self.drift is not None else [])]

    def read_back(self, rrd: Path, run_dir: Path, timeout: float = 120.0
                  ) -> tuple[int, str | None] | None:
        """What the recording ``rrd`` holds of the run in ``run_dir``: (steps, what it lacks
        or None), read by a child ``python -m rangeswarm.viz.readback`` (None if it failed:
        its stderr is logged)."""
        self.log_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:
            done = subprocess.run([*python_module("rangeswarm.viz.readback"), str(rrd),
                                   str(run_dir)], stdin=subprocess.DEVNULL,
                                  capture_output=True, text=True, timeout=timeout,
                                  env=self._env())
            held = json.loads(done.stdout) if done.returncode == 0 else None
        except (subprocess.TimeoutExpired, json.JSONDecodeError, OSError) as exc:
            held, done = None, None
            log.warning("channel: the recording could not be read back: %s", exc)
        finally:
            shutil.rmtree(self.log_dir / PATH_DIR, ignore_errors=True)
        if held is None:
            if done is not None:
                log.warning("channel: the recording could not be read back: %s",
                            done.stderr.strip()[-500:])
            return None
        return int(held["recorded_steps"]), held["lacks"]

    def _env(self, labels: Sequence[str] = (), user: str | None = None) -> dict[str, str]:
        """A child's environment: the launcher's, without its keys, with its own keys
        (``labels``), credentials (``user``), the launcher's package and its lifeline."""
        env = os.environ.copy()
        env.pop(KEYS_ENV, None)
        env.pop(RUN_KEY_ENV, None)  # never the master key: each child gets its own keys
        if self.keys is not None and labels:
            env |= self.keys.env(labels)
        # dotted-path policies resolve against the launcher's directory (or its own
        # RANGESWARM_POLICY_ROOT), also in children started isolated
        env[POLICY_ROOT_ENV] = str(policy_root())
        path = child_pythonpath(env.get("PYTHONPATH"), self.log_dir / PATH_DIR)
        if path is not None:
            env["PYTHONPATH"] = path
        env[PARENT_ENV] = str(os.getpid())  # the child leaves when this process dies
        if self.env is not None and user is not None:
            env |= self.env(user)
        return env

    def _spawn(self, name: str, args: Sequence[str], labels: Sequence[str] = (),
               user: str | None = None) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        log_path = self.log_dir / f"{name.replace(' ', '-')}.log"
        env = self._env(labels, user)
        with open(log_path, "wb") as err:
            proc = subprocess.Popen(list(args), stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=err,
                                    start_new_session=True, env=env)
        return Child(name, proc, log_path)

    async def start_agents(
            self, n: int, connect: str, run: str, scenario_path: Path, express: bool,
            per_process: int, bundle: bool, ready: Callable[[Sequence[int]], bool],
            change: Callable[[], Awaitable[None]], window: int, timeout: float) -> None:
        """Agents 0..n-1, ``per_process`` consecutive ids in each process (the last one may
        hold fewer; ``bundle``: packed processes use the bundled wire), with at most
        ``window`` processes starting at a time: the next one is spawned when one of them
        is ``ready`` (re-checked after each ``change()``).
        Hundreds of Python processes importing at once on a few cores starve the router's
        liveliness lease (then 1 s: a run of 200 failed that way at step 0); a window keeps the
        cores as busy and the lease safe. Raises ChildFailed for a process not ready
        ``timeout`` seconds after its start; one that dies is ``watch``'s business."""
        starting: list[tuple[Child, float]] = []
        for ids in self._blocks(n, connect, run, scenario_path, express, per_process, bundle):
            while True:
                starting = [(c, t) for c, t in starting if not ready(c.ids)]
                if len(starting) < window:
                    break
                child, since = starting[0]
                if time.monotonic() - since > timeout:
                    raise child.failure(f"not ready {timeout:g} s after its start")
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(change(), POLL)
            starting.append((self._start_block(ids), time.monotonic()))

    def _blocks(self, n: int, connect: str, run: str, scenario_path: Path, express: bool,
                per_process: int, bundle: bool) -> list[tuple[int, ...]]:
        self._agent_args = (connect, run, scenario_path, express)
        self._bundle = bundle
        return process_blocks(n, per_process)

    def _start_block(self, ids: tuple[int, ...]) -> Child:
        name = f"agent {ids[0]}" if len(ids) == 1 else f"agents {ids[0]}-{ids[-1]}"
        child = self._spawn(name, self._agent_cmd(ids), self.labels(ids), process_user(ids))
        child.ids = ids
        self.agents.append(child)
        return child

    def _agent_cmd(self, ids: Sequence[int]) -> list[str]:
        connect, run, scenario_path, express = self._agent_args
        cmd = [*python_module("rangeswarm.agents"), "--connect", connect, "--run", run,
               "--id", *map(str, ids), "--scenario", str(scenario_path)]
        if self.drift is None:
            return [*cmd, "--express" if express else "--no-express",
                    *([] if self._bundle else ["--no-bundle"])]
        epoch = [] if self.start is None else [
            f"--epoch={self.start.t0!r}", f"--speed={self.start.speed!r}"]
        return [*cmd, "--clock", "realtime", "--drift", *(repr(self.drift[i]) for i in ids),
                *epoch, *([] if self._bundle else ["--no-bundle"])]

    def _process_of(self, i: int) -> int:
        """Index in ``agents`` of the process that runs agent i."""
        return next(p for p, child in enumerate(self.agents) if i in child.ids)

    def kill_agent(self, i: int) -> None:
        """SIGKILL the process of agent i (a scheduled crash: one agent per process) and
        reap it."""
        proc = self.agents[self._process_of(i)].proc
        _signal(proc, signal.SIGKILL)
        proc.wait()

    def died(self, i: int, back: Callable[[], bool] = lambda: False,
             wait: float = 1.0) -> Awaitable[str]:
        """Agent i's token went: why it is dead (its process was killed by a signal, or
        hangs without its link: then it is SIGKILLed, to be surely silent), or "" if it is
        not: it exited by itself (code 0: done; else a failure that ``watch`` reports), or
        its token is ``back`` (a lease that lapsed and recovered: the process runs on). The
        process is the one that runs agent i at the call, i.e. call it when the token goes:
        by the time the answer is awaited, a restart may have given agent i a fresh
        process, which the old token's news must not touch."""
        return _Death(self.agents[self._process_of(i)].proc, wait, back)

    def restart_agent(self, i: int, k: int, position: Sequence[float],
                      announced: int | None = None) -> None:
        """A fresh agent i resuming at step k at the given true position (exact: hex) and,
        under a send policy, told the next_k it announced last (``announced``)."""
        told = [] if announced is None else ["--resume-next", str(announced)]
        child = self._spawn(f"agent {i} restart {k}", [
            *self._agent_cmd((i,)), "--resume-step", str(k),
            "--resume-position=" + ",".join(float(x).hex() for x in position), *told],
            self.labels((i,)), process_user((i,)))
        child.ids = (i,)
        self.agents[self._process_of(i)] = child

    def start_observer(self, cmd: Sequence[str], connect: str, run: str,
                       extra: Sequence[str]) -> None:
        self.observer = self._spawn("observer", [*cmd, "--connect", connect, "--run", run,
                                                 *extra], ["telemetry"], user="viz")

    async def watch(self, finished: Callable[[int], bool], grace: float = 2.0) -> None:
        """Raise ChildFailed as soon as an agent process dies before the final reports of
        its agents.

        ``finished(i)``: agent i is done or known to be down (crashed). A process that exits
        0 believes its agents are done; their final reports may still be in flight, so it
        fails only if they have not arrived ``grace`` seconds later. A process killed by a
        signal gets the same grace: its liveliness tokens' DELETE tells the clock it is down.
        """
        while True:
            now = time.monotonic()
            for child in self.agents:
                rc = child.proc.poll()
                if rc is None or all(finished(i) for i in child.ids):
                    continue
                if rc > 0:
                    raise child.failure(f"exited with code {rc}")
                child.exited_at = child.exited_at or now
                if now - child.exited_at > grace:
                    raise child.failure(f"exited (code {rc}) before its final report")
            if self.observer is not None and self.observer.exited_at is None:
                rc = self.observer.proc.poll()
                if rc is not None:
                    self.observer.exited_at = now
                    if not self.clock_started:
                        raise self.observer.failure(f"exited with code {rc} before the run "
                                                    "started")
                    if self.observer_ended and rc == 0:
                        continue  # it had the EndRecord: done, not lost
                    self.observer_lost = (rc, self.steps_done())
                    log.warning("channel: the recorder (observer) exited with code %d after "
                                "%d steps; the run goes on without it", rc,
                                self.observer_lost[1])
            await asyncio.sleep(POLL)

    async def wait_agents(self, timeout: float) -> bool:
        """Give agents ``timeout`` seconds to leave by themselves (after a complete run)."""
        return await _wait_all(self.agents, timeout)

    async def wait_observer(self, timeout: float) -> bool:
        return await _wait_all([self.observer] if self.observer else [], timeout)

    def stop(self, term_timeout: float = 1.0, observer_timeout: float = 1.6,
             observer_drain: float = 0.5) -> None:
        """SIGTERM every agent still running, SIGKILL what is left after ``term_timeout``.
        The observer, which has the EndRecord by now, first gets ``observer_drain`` seconds
        to record what it still has queued and exit by itself, then SIGTERM, and is killed
        ``observer_timeout`` seconds after the start of the stop: everything is gone within
        2 s (the observer flushes its file every 0.2 s, so a kill loses little)."""
        running = [c for c in self.agents if c.proc.poll() is None]
        for c in running:
            _signal(c.proc, signal.SIGTERM)
        start = time.monotonic()
        observer = self.observer if self.observer and self.observer.proc.poll() is None \
            else None
        if observer is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                observer.proc.wait(observer_drain)
            if observer.proc.poll() is None:
                self.observer_stopped = True
            _signal(observer.proc, signal.SIGTERM)
            running.append(observer)
        for c in running:
            wait = observer_timeout if c is observer else term_timeout
            try:
                c.proc.wait(max(0.0, start + wait - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal(c.proc, signal.SIGKILL)
        for c in running:
            c.proc.wait()
        shutil.rmtree(self.log_dir / PATH_DIR, ignore_errors=True)  # no child needs it now


@dataclass(frozen=True)
class _Death:
    """``Children.died`` of one process, checked when awaited (never awaited: no check)."""

    proc: subprocess.Popen[bytes]
    wait: float
    back: Callable[[], bool]

    def __await__(self) -> Generator[Any, None, str]:
        return _died(self.proc, self.wait, self.back).__await__()


async def _died(proc: subprocess.Popen[bytes], wait: float, back: Callable[[], bool]) -> str:
    deadline = time.monotonic() + wait
    stopped = False
    while proc.poll() is None and time.monotonic() < deadline:
        if back():
            return ""  # its token was declared again: the link recovered, the agent lives
        if stopped := _stopped(proc.pid):
            break
        await asyncio.sleep(0.005)
    if proc.returncode is None:
        if not stopped and back():
            return ""
        _signal(proc, signal.SIGKILL)
        proc.wait()
        return ("its process was stopped (SIGSTOP or a debugger): killed by the launcher"
                if stopped else f"its process still ran {wait:g} s later without its token "
                "(hung or cut off): killed by the launcher")
    if proc.returncode < 0:
        return f"its process was killed by {_signame(-proc.returncode)}"
    return ""


def _signame(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


async def _wait_all(children: list[Child], timeout: float) -> bool:
    """Whether every child exited within ``timeout`` seconds (polled, cancellable)."""
    deadline = time.monotonic() + timeout
    while any(c.proc.poll() is None for c in children):
        if time.monotonic() >= deadline:
            return False
        await asyncio.sleep(POLL)
    return True


def _stopped(pid: int) -> bool:
    """Whether the process is stopped (SIGSTOP, a debugger): hung, not about to exit."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[:1] in (["T"], ["t"])


def _signal(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(sig)
