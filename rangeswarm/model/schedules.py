"""Send schedules (docs/semantics.md §5): the steps kappa_1 < kappa_2 < ... at which an agent
transmits.

Three kinds, as in the scenario file:
- ``Every(every=p, offset=o)``: steps o, o+p, o+2p, ...
- ``At(steps=(k0, k1, ...))``: explicit steps; after the last one the agent is silent.
- ``Random(low=a, high=b, offset=o)``: first at o, then intervals drawn uniformly from the
  integers a..b by the agent's own generator, the stream ``(agent,)`` of the scenario's
  root seed (rangeswarm.model.streams), one draw per transmission, in order.

A schedule is state-free: ``send_steps`` lists an agent's steps below a horizon plus the
first one at or beyond it, so that the last transmission inside the run knows its
``next_k``. The simulator and the agent processes both use it.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rangeswarm.model import streams
from rangeswarm.model.checks import ScenarioError, integer
from rangeswarm.model.laws import BoolArray, IntArray

NO_NEXT = np.iinfo(np.int64).max  # ``next_k`` of a transmission that is the agent's last


@dataclass(frozen=True)
class Every:
    every: int = 1
    offset: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "every", integer(self.every, "every", 1))
        object.__setattr__(self, "offset", integer(self.offset, "offset", 0))


@dataclass(frozen=True)
class At:
    steps: tuple[int, ...]

    def __post_init__(self) -> None:
        if isinstance(self.steps, str | bytes) or not isinstance(self.steps, Sequence):
            raise ScenarioError("at: must be a list of steps")
        steps = tuple(integer(k, f"at[{j}]") for j, k in enumerate(self.steps))
        if any(k < 0 for k in steps) or any(b <= a for a, b in itertools.pairwise(steps)):
            raise ScenarioError(f"at: steps must be non-negative and strictly increasing: "
                                f"{steps}")
        object.__setattr__(self, "steps", steps)


@dataclass(frozen=True)
class Random:
    low: int
    high: int
    offset: int = 0

    def __post_init__(self) -> None:
        low = integer(self.low, "random[0]", 1)
        high = integer(self.high, "random[1]", 1)
        if high < low:
            raise ScenarioError(f"random: need a <= b, got [{low}, {high}]")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "offset", integer(self.offset, "offset", 0))


Schedule = Every | At | Random


def agent_rng(seed: int, agent: int) -> np.random.Generator:
    """The random generator of one agent: a child of the scenario's root seed."""
    return streams.rng(seed, agent)


def send_steps(schedule: Schedule, seed: int, agent: int, horizon: int) -> IntArray:
    """An agent's transmission steps below ``horizon``, plus the first one >= horizon if any."""
    match schedule:
        case Every(every=p, offset=o):
            last = o + p * max(0, -(-(horizon - o) // p))
            return np.arange(o, last + 1, p, dtype=np.int64)
        case At(steps=listed):
            arr = np.asarray(listed, dtype=np.int64)
            beyond = np.flatnonzero(arr >= horizon)
            return arr if beyond.size == 0 else arr[: beyond[0] + 1]
        case Random(low=a, high=b, offset=o):
            count = max(0, -(-(horizon - o) // a))
            intervals = agent_rng(seed, agent).integers(a, b + 1, size=count)
            steps = np.concatenate(([o], o + np.cumsum(intervals))).astype(np.int64)
            beyond = np.flatnonzero(steps >= horizon)
            return steps if beyond.size == 0 else steps[: beyond[0] + 1]
    raise TypeError(f"not a schedule: {schedule!r}")


def next_after(steps: IntArray) -> dict[int, int]:
    """Map each transmission step to the agent's next one (NO_NEXT after the last)."""
    nxt = np.append(steps[1:], NO_NEXT)
    return {int(k): int(n) for k, n in zip(steps, nxt, strict=True)}


def schedule_table(
    schedules: list[Schedule], seed: int, horizon: int
) -> tuple[BoolArray, IntArray]:
    """Send table of a team: ``sent`` (K, N) bool and ``next_k`` (K, N) int64.

    ``next_k[k, i]`` is the next transmission step of i after k (NO_NEXT if none); it is
    meaningful where ``sent[k, i]``.
    """
    n = len(schedules)
    sent = np.zeros((horizon, n), dtype=np.bool_)
    next_k = np.full((horizon, n), NO_NEXT, dtype=np.int64)
    for i, schedule in enumerate(schedules):
        steps = send_steps(schedule, seed, i, horizon)
        nxt = np.append(steps[1:], NO_NEXT)
        inside = steps < horizon
        sent[steps[inside], i] = True
        next_k[steps[inside], i] = nxt[inside]
    return sent, next_k
