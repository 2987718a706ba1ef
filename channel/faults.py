"""Agent crashes in the lockstep emulator, with the simulator's semantics (rangeswarm.model.faults).

``FaultDriver`` is the clock's view of who has a process: a scheduled crash at step s
SIGKILLs the agent right after its round-s report arrived (that report carries u[s-1], its
last act; its step-s transmission is discarded), and the World treats it as down from step
s: silent, deaf, still. A scheduled restart at step r starts a fresh process at the
beginning of round r, told its true position and the step (no memory: its next range is its
initial one, its schedule goes on) and, under a send policy, the ``next_k`` its last
transmission announced (``announced``: the channel delivered it), at which it transmits
first unless that step has passed (rangeswarm.model.faults.resumed_send). An agent that
dies unexpectedly (its liveliness token goes before its final report) is down from the step
whose report was due: the round goes on without it and its missing control counts as
zero. Every fault is an event of the one
schema of both clocks (rangeswarm.runs.events; a death also says ``why``), its ``time``
counted from the clock's start ``t0`` (summary.json's ``epoch``).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from rangeswarm.engine.core import Transmissions
from rangeswarm.engine.world import World
from rangeswarm.runs.events import event
from rangeswarm.spec.scenario import Scenario

log = logging.getLogger("channel")

Kill = Callable[[int], None]  # SIGKILL agent i and reap it
# (agent, step, true position, the next_k it announced last or None)
Respawn = Callable[[int, int, np.ndarray, int | None], Awaitable[None]]


class FaultDriver:
    """Scheduled crashes and restarts, and unexpected deaths, applied round by round."""

    def __init__(self, scenario: Scenario, kill: Kill | None = None,
                 respawn: Respawn | None = None) -> None:
        crashes = scenario.faults.crashes
        if crashes and (kill is None or respawn is None):
            raise ValueError("scheduled crashes need a launcher that owns the agent processes "
                             "(emulate, not serve)")
        self.n, self.steps = scenario.n, scenario.steps
        self._kill, self._respawn = kill, respawn
        self.crash_at: dict[int, list[int]] = {}
        self.restart_at: dict[int, list[int]] = {}
        for c in crashes:
            self.crash_at.setdefault(c.step, []).append(c.agent)
            if c.restart is not None and c.restart < scenario.steps:
                self.restart_at.setdefault(c.restart, []).append(c.agent)
        self.down = np.zeros(self.n, dtype=np.bool_)  # no process expected to report
        # under a send policy, the next_k of each agent's last transmission (-1: none yet),
        # which a restarted process is told
        self.announced = np.full(self.n, -1, dtype=np.int64) \
            if scenario.decides_sends and self.restart_at else None
        self._died: list[int] = []  # unexpected deaths not yet applied to the World
        self._killed = np.zeros(self.n, dtype=np.int64)  # token DELETEs we caused, pending
        self.events: list[dict[str, Any]] = []
        self.t0 = time.time()  # the clock's start (run_clock sets it)

    def _event(self, step: int, kind: str, agent: int, **extra: Any) -> None:
        self.events.append(event(kind, agent, step, time.time() - self.t0, **extra))

    async def begin_round(self, k: int, world: World) -> None:
        """Before round k's reports: start the fresh processes that restart at step k."""
        for i in self.restart_at.get(k, []):
            assert self._respawn is not None
            told = None if self.announced is None or self.announced[i] < 0 \
                else int(self.announced[i])
            await self._respawn(i, k, world.positions[i].copy(), told)
            self.down[i] = False
            self._event(k, "restart", i, position=world.positions[i].tolist(),
                        **({} if told is None else {"announced": told}))

    def on_air(self, air: Transmissions) -> None:
        """Step k's transmissions are out: keep the next_k each transmitter announced."""
        if self.announced is not None:
            np.copyto(self.announced, air.next_k, where=air.sent)

    def died(self, i: int, k: int, why: str = "") -> bool:
        """Agent i's token went during round k (``why``: what the launcher found):
        unexpected death (True), or the echo of a scheduled kill or an already known death
        (False)."""
        if self._killed[i]:
            self._killed[i] -= 1
            return False
        if self.down[i]:
            return False
        self.down[i] = True
        self._died.append(i)
        self._event(k, "died", i, why=why or "its liveliness token went")
        log.warning("channel: agent %d died (liveliness token gone%s) in round %d; down from "
                    "step %d", i, f": {why}" if why else "", k, k)
        return True

    def apply(self, k: int, world: World) -> None:
        """After step k-1 is closed and before step k is on the air: who is up at k."""
        for i in self._died:
            world.up[i] = False
        self._died.clear()
        for i in self.crash_at.get(k, []):
            assert self._kill is not None
            if self.down[i]:  # already dead (unexpectedly): nothing left to kill
                continue
            self.down[i] = True
            self._killed[i] += 1
            self._kill(i)
            world.up[i] = False
            self._event(k, "crash", i)
        for i in self.restart_at.get(k, []):
            world.up[i] = True


async def wait_until(predicate: Callable[[], bool], change: Callable[[], Awaitable[None]],
                     timeout: float) -> bool:
    """Wait until ``predicate()`` holds, re-checking after each ``change()``; False on
    timeout."""
    try:
        async with asyncio.timeout(timeout):
            while not predicate():
                await change()
    except TimeoutError:
        return False
    return True
