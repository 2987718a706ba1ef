"""The emulator's child processes: the agents (one or several per process) and an
optional observer.

Children are started with ``subprocess`` (fork + exec, nothing of this interpreter runs in
the child, so the Zenoh session of the channel is never forked) in a new session, so that
a terminal's Ctrl-C reaches only the launcher, which then stops them in order. Each
child's stderr goes to ``<run>/logs/<name>.log``; a failure reports the exit code and the
last lines of that log.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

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


class Children:
    """Starts, watches and stops the run's child processes."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.agents: list[Child] = []
        self.observer: Child | None = None

    def _spawn(self, name: str, args: Sequence[str]) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name.replace(' ', '-')}.log"
        with open(log_path, "wb") as err:
            proc = subprocess.Popen(list(args), stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=err,
                                    start_new_session=True, env=os.environ.copy())
        return Child(name, proc, log_path)

    def start_agents(self, n: int, connect: str, run: str, scenario_path: Path,
                     express: bool, per_process: int = 1) -> None:
        """Agents 0..n-1, ``per_process`` consecutive ids in each process (the last one
        may hold fewer)."""
        if per_process < 1:
            raise ValueError(f"agents per process: must be >= 1, got {per_process}")
        for first in range(0, n, per_process):
            ids = tuple(range(first, min(n, first + per_process)))
            name = f"agent {ids[0]}" if len(ids) == 1 else f"agents {ids[0]}-{ids[-1]}"
            child = self._spawn(name, [
                sys.executable, "-m", "agents", "--connect", connect, "--run", run,
                "--id", *map(str, ids), "--scenario", str(scenario_path),
                "--express" if express else "--no-express",
            ])
            child.ids = ids
            self.agents.append(child)

    def start_observer(self, cmd: Sequence[str], connect: str, run: str,
                       extra: Sequence[str]) -> None:
        self.observer = self._spawn("observer", [*cmd, "--connect", connect, "--run", run,
                                                 *extra])

    async def watch(self, finished: Callable[[int], bool], grace: float = 2.0) -> None:
        """Raise ChildFailed as soon as an agent process dies before the final reports of
        its agents.

        A process that exits 0 believes its agents are done; their final reports may still
        be in flight, so it fails only if they have not arrived ``grace`` seconds later.
        """
        while True:
            now = time.monotonic()
            for child in self.agents:
                rc = child.proc.poll()
                if rc is None or all(finished(i) for i in child.ids):
                    continue
                if rc != 0:
                    raise child.failure(f"exited with code {rc}")
                child.exited_at = child.exited_at or now
                if now - child.exited_at > grace:
                    raise child.failure("exited (code 0) before its final report")
            if self.observer is not None and self.observer.exited_at is None:
                rc = self.observer.proc.poll()
                if rc is not None:
                    self.observer.exited_at = now
                    if rc != 0:
                        raise self.observer.failure(f"exited with code {rc}")
            await asyncio.sleep(POLL)

    async def wait_agents(self, timeout: float) -> bool:
        """Give agents ``timeout`` seconds to leave by themselves (after a complete run)."""
        return await _wait_all(self.agents, timeout)

    async def wait_observer(self, timeout: float) -> bool:
        return await _wait_all([self.observer] if self.observer else [], timeout)

    def stop(self, term_timeout: float = 1.0) -> None:
        """SIGTERM every child still running, SIGKILL what is left after ``term_timeout``."""
        children = [*self.agents, *([self.observer] if self.observer else [])]
        running = [c for c in children if c.proc.poll() is None]
        for c in running:
            _signal(c.proc, signal.SIGTERM)
        deadline = time.monotonic() + term_timeout
        for c in running:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal(c.proc, signal.SIGKILL)
        for c in running:
            c.proc.wait()


async def _wait_all(children: list[Child], timeout: float) -> bool:
    """Whether every child exited within ``timeout`` seconds (polled, cancellable)."""
    deadline = time.monotonic() + timeout
    while any(c.proc.poll() is None for c in children):
        if time.monotonic() >= deadline:
            return False
        await asyncio.sleep(POLL)
    return True


def _signal(proc: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(sig)
