"""The lockstep clock of a run (``emulate``, ``serve``): the barrier loop of
``ChannelShell`` over a ``World``, with crashes as real kills and restarts of the spawned
agent processes; channel.launch does the rest."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from rangeswarm.channel.faults import FaultDriver, wait_until
from rangeswarm.channel.launch import Launch, Setup
from rangeswarm.channel.procs import ChildFailed
from rangeswarm.channel.shell import AgentLost, ChannelShell, StartTimeout, StepTimeout
from rangeswarm.engine.steplog import StepLog, finish, recover
from rangeswarm.engine.world import World
from rangeswarm.net.ready import viz_token
from rangeswarm.runs.atomic import WriteFailed
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Scenario


class LockstepRun(Launch):
    def __init__(self, scenario: Scenario, out: Path, setup: Setup,
                 progress: Callable[[int, int], None]) -> None:
        super().__init__(scenario, out, setup, "lockstep")
        self.progress = progress
        self.ended = False
        self.faults: FaultDriver | None = None
        self.shell: ChannelShell | None = None

    async def body(self) -> None:
        setup, n, steplog = self.setup, self.scenario.n, self.steplog
        self.children.steps_done = lambda: steplog.steps
        with self.open_router() as session:
            shell = self.shell = ChannelShell(
                session, self.run, n, asyncio.get_running_loop(), setup.express, setup.keys,
                self.scenario.gamma, setup.bundle_blocks(n), self.tokens,
                viz_token(self.run, self.ready_ids.get("viz")))
            try:
                await self._drive(shell, steplog)
                await self._wind_down(shell)
            except* (ChildFailed, AgentLost, StartTimeout, StepTimeout,
                     WriteFailed) as group:  # WriteFailed: steps.bin, a full disk
                self.error = group.exceptions[0]
                self.reason = "failed"
            finally:
                self._end(shell)
                self.stop_children()
                shell.close()

    def write(self) -> Trace:
        shell = self.shell
        self.children.stop()
        self.steplog.close()
        if self.reason == "interrupted" and self._clock_done():
            self.reason = "completed"  # the signal came after the last step
        extra = self.extras() | {
            "malformed_reports": shell.malformed if shell else 0,
            "rejected": shell.rejected if shell else {},
            "rejected_by_agents": dict(sorted(shell.refused_by_agents.items()))
            if shell else {},
            "taken": dict(sorted(shell.taken.items())) if shell else {},
            "events": self.faults.events if self.faults else [],
            "epoch": self.faults.t0 if self.faults else None}
        try:
            return finish(self.out, extra)
        except WriteFailed as exc:  # a full disk: steps.bin holds the steps
            self.error = self.error if isinstance(self.error, WriteFailed) else exc
            return recover(self.out)

    def _clock_done(self) -> bool:
        return self.steplog.steps == self.scenario.steps

    async def _drive(self, shell: ChannelShell, steplog: StepLog) -> None:
        setup, children = self.setup, self.children
        self.start_observer()
        faults = self.faults = self._fault_driver(shell)
        shell.tolerate_deaths = setup.spawn
        if setup.spawn:
            shell.confirm_death = lambda i: children.died(i, lambda: shell.alive(i))
        async with asyncio.TaskGroup() as tg:
            # spawned agents: their exit codes and stderr; external ones: their tokens
            watch = tg.create_task(
                children.watch(lambda i: bool(shell.finished[i] or faults.down[i]))
                if setup.spawn else shell.watch_agents())
            if setup.spawn:
                await self.start_agents(lambda ids: all(shell.alive(i) for i in ids),
                                        shell.ready.wait_change)
            await shell.wait_ready(setup.observer is not None or setup.wait_viz,
                                   self.timeouts.ready)
            children.clock_started = True  # from now on the recorder may die: no abort
            await shell.run_clock(World(self.scenario), steplog, self.progress,
                                  self.timeouts.step, faults)
            shell.retire()  # every final report is in: the agents may leave
            watch.cancel()

    def _fault_driver(self, shell: ChannelShell) -> FaultDriver:
        """Crashes kill and restart the spawned agent processes (not possible in serve)."""
        if not self.setup.spawn:
            return FaultDriver(self.scenario)
        children = self.children

        async def respawn(i: int, k: int, position: Any, announced: int | None) -> None:
            if not await wait_until(lambda: not shell.alive(i),
                                    shell.ready.wait_change, self.timeouts.ready):
                raise StartTimeout(f"agent {i}: the crashed process's token is still alive")
            children.restart_agent(i, k, position, announced)

        return FaultDriver(self.scenario, children.kill_agent, respawn)

    async def _wind_down(self, shell: ChannelShell) -> None:
        """After a complete clock: let agents leave, end the telemetry, wait for the
        observer."""
        await self.children.wait_agents(self.timeouts.agents_exit)
        self._end(shell)
        await self.wait_observer()

    def _end(self, shell: ChannelShell) -> None:
        """Publish the EndRecord, once."""
        if self.ended:
            return
        self.ended = True
        reason = "interrupted" if self.signum is not None and not self._clock_done() \
            else self.reason
        with contextlib.suppress(zenoh.ZError):
            shell.publish_end(reason)
