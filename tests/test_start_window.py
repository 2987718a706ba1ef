"""The launcher's start window: at most W agent processes start at once, a process that
never gets ready is reported, and an emulation through a small window is still exact."""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

import rangeswarm.channel.launch
from rangeswarm.channel import emulate
from rangeswarm.channel.procs import ChildFailed, Children
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.compare import compare_traces
from rangeswarm.study.generate import random_scenario

SLEEPER = [sys.executable, "-c", "import time; time.sleep(30)"]


class Sleepers(Children):
    """Children whose 'agents' are sleeping processes, made ready by the test."""

    def _agent_cmd(self, ids: Sequence[int]) -> list[str]:
        return SLEEPER


def run_window(tmp: Path, n: int, window: int, ready: set[int], timeout: float,
               make_ready: bool) -> list[int]:
    """Start n sleepers through the window; return the number of unready processes seen
    at each spawn. ``make_ready``: the test marks the oldest one ready while waiting."""
    children = Sleepers(tmp / "logs")
    unready_at_spawn: list[int] = []
    original = children._start_block

    def spy(ids: tuple[int, ...]) -> object:
        unready_at_spawn.append(sum(1 for c in children.agents if c.ids[0] not in ready))
        return original(ids)

    children._start_block = spy  # type: ignore[method-assign,assignment]

    async def change() -> None:
        await asyncio.sleep(0.01)
        if make_ready:
            waiting = [c.ids[0] for c in children.agents if c.ids[0] not in ready]
            ready.add(waiting[0])

    async def go() -> None:
        await children.start_agents(
            n, "tcp/127.0.0.1:1", "r", tmp / "s.toml", True, 1, True,
            lambda ids: all(i in ready for i in ids), change, window, timeout)

    try:
        asyncio.run(go())
    finally:
        children.stop(term_timeout=0.2)
    return unready_at_spawn


def test_never_more_than_the_window_starts_at_once(tmp_path: Path) -> None:
    seen = run_window(tmp_path, n=7, window=2, ready=set(), timeout=30.0, make_ready=True)
    assert len(seen) == 7 and max(seen) < 2 and seen[:2] == [0, 1]


def test_a_process_that_never_gets_ready_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ChildFailed, match=r"agent 0 .* not ready 0\.3 s after its start"):
        run_window(tmp_path, n=3, window=1, ready=set(), timeout=0.3, make_ready=False)


@pytest.mark.integration
def test_emulation_through_a_window_of_two_equals_the_simulator(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rangeswarm.channel.launch, "START_WINDOW", 2)
    scenario = random_scenario(6, seed=3, schedule="random:1-3", steps=30)
    assert compare_traces(emulate(scenario, tmp_path / "run"), simulate(scenario)) == []
