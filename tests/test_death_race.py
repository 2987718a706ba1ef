"""A crashed agent's late token DELETE must not get its fresh (restarted) process killed.

The lockstep clock learns of a death from the agent's liveliness token and asks the
launcher whether the process died (``Children.died``). The question is about the process
that held the token: a scheduled restart spawns a fresh process for the same agent id once
the token is gone, and the answer must not be taken from (nor the SIGKILL of a hung process
sent to) that fresh one. Driven step by step, no timing involved."""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import zenoh

from rangeswarm.channel.emulator import free_port
from rangeswarm.channel.faults import FaultDriver
from rangeswarm.channel.procs import Children
from rangeswarm.channel.shell import ChannelShell
from rangeswarm.engine.world import World
from rangeswarm.net.bridge import loopback, router_config
from rangeswarm.net.keys import key
from rangeswarm.spec.scenario import Crash, Faults
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.messages import Report

RUN = "rtestdeathrace"


class SleepingChildren(Children):
    """Agent processes that only sleep: real processes to kill, no router needed."""

    def _agent_cmd(self, ids: Sequence[int]) -> list[str]:
        return [sys.executable, "-c", "import time; time.sleep(300)"]


def round_reports(shell: ChannelShell, world: World, k: int) -> None:
    """Round k's reports of every agent, queued as the inbox would (decoded)."""
    for i in range(world.scenario.n):
        shell.reports.queue.put_nowait(Report(i, k, world.positions[i], (0.0, 0.0)))


async def crash_restart_with_token_news(tmp_path: Path) -> tuple[list[int | None], list[str]]:
    s = replace(random_scenario(2, seed=1, steps=8),
                faults=Faults(crashes=(Crash(0, 2, 3),)))
    children = SleepingChildren(tmp_path / "logs")
    children._start_block((0,))
    children._start_block((1,))

    async def respawn(i: int, k: int, position: np.ndarray, announced: int | None) -> None:
        children.restart_agent(i, k, position.tolist(), announced)

    try:
        with zenoh.open(router_config(loopback(free_port()))) as session:
            shell = ChannelShell(session, RUN, s.n, asyncio.get_running_loop())
            try:
                world = World(s)
                faults = shell.faults = FaultDriver(s, children.kill_agent, respawn)
                shell.tolerate_deaths, shell.confirm_death = True, children.died
                faults.apply(2, world)  # the scheduled crash at step 2: agent 0 SIGKILLed
                crashed = children.agents[0].proc
                # its token's DELETE reaches the channel (on the loop, as Zenoh brings it)
                shell.ready._update(key(RUN, "ready", "agent", 0), False)
                await faults.begin_round(3, world)  # restart: a fresh process of agent 0
                fresh = children.agents[0].proc
                assert fresh is not crashed
                for k in (3, 4):  # the rounds go on; the clock takes the token's news
                    round_reports(shell, world, k)
                    await shell.collect(k, False, 30.0, faults.down)
                    await asyncio.gather(*shell._checks)  # the death check has answered
                kinds = [e["kind"] for e in faults.events]
                return [crashed.returncode, fresh.poll()], kinds
            finally:
                shell.close()
    finally:
        children.stop(term_timeout=0.2, observer_timeout=0.2)


def test_late_token_delete_of_a_crashed_agent_spares_its_fresh_process(tmp_path: Path) -> None:
    codes, kinds = asyncio.run(crash_restart_with_token_news(tmp_path))
    assert codes == [-9, None]  # the crashed one was killed, the fresh one still runs
    assert kinds == ["crash", "restart"]  # the DELETE was the crash's echo, not a death
