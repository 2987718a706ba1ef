"""Random scenarios with a connected initial graph (a directed spanning tree by construction).

Agents are placed uniformly in a square of side ``spacing * sqrt(N)``. In a random order,
each agent after the first picks the nearest earlier agent as its parent, and every parent's
initial range covers its farthest child (times 1 to 1.1): the first agent is then a root
with a directed path to everyone. Childless agents get a range of 0.3 to 1 times the distance
to their nearest neighbour. Everything is drawn from ``SeedSequence(seed)``.
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model import streams
from rangeswarm.model.checks import MAX_INT
from rangeswarm.model.laws import pairwise_distances
from rangeswarm.model.schedules import At, Every, Random, Schedule
from rangeswarm.spec.scenario import AgentSpec, Crash, Scenario

SCHEDULE_KINDS = ("sync", "periodic:A-B", "random:A-B", "at:A-B", "bursty:A-B")


class ScheduleKindError(ValueError):
    """A schedule kind that is not one of SCHEDULE_KINDS."""


def parse_kind(kind: str) -> tuple[str, int, int]:
    """``"random:2-5"`` -> ("random", 2, 5); ``"sync"`` -> ("sync", 1, 1)."""
    name, _, bounds = kind.partition(":")
    if name == "sync" and not bounds:
        return "sync", 1, 1
    if name not in {"periodic", "random", "at", "bursty"} or not bounds:
        known = ", ".join(SCHEDULE_KINDS)
        raise ScheduleKindError(f"schedule kind {kind!r}: expected one of {known}")
    low_s, _, high_s = bounds.partition("-")
    try:
        low, high = int(low_s), int(high_s or low_s)
    except ValueError:
        raise ScheduleKindError(f"schedule kind {kind!r}: bounds must be integers A-B") from None
    if not 1 <= low <= high <= MAX_INT:
        raise ScheduleKindError(f"schedule kind {kind!r}: need 1 <= A <= B <= 2**62")
    return name, low, high


def draw_schedule(kind: str, steps: int, rng: np.random.Generator) -> Schedule:
    """One agent's schedule of the given kind.

    sync: every step. periodic:A-B: a period p drawn from A..B, offset from 0..p-1.
    random:A-B: random intervals A..B (drawn by the agent at run time), random offset.
    at:A-B: an explicit list with gaps drawn from A..B. bursty:A-B: explicit bursts of 2 to
    5 consecutive steps separated by silences of A..B steps.
    """
    name, low, high = parse_kind(kind)
    if name == "sync":
        return Every(1, 0)
    if name == "periodic":
        p = int(rng.integers(low, high + 1))
        return Every(p, int(rng.integers(0, p)))
    if name == "random":
        return Random(low, high, int(rng.integers(0, low)))
    out: list[int] = []
    k = int(rng.integers(0, low))
    while k < steps:
        if name == "at":
            out.append(k)
            k += int(rng.integers(low, high + 1))
        else:
            burst = int(rng.integers(2, 6))
            out.extend(range(k, min(k + burst, steps)))
            k += burst + int(rng.integers(low, high + 1))
    return At(tuple(out))


def random_scenario(
    agents: int,
    seed: int,
    schedule: str = "sync",
    policy: str = "alg1",
    steps: int = 300,
    T: float | None = None,
    gamma: float = 1.0,
    spacing: float = 1.5,
    name: str | None = None,
) -> Scenario:
    """A valid random scenario; T defaults to ``default_T(N)`` (the paper needs T < 1/N)."""
    if agents < 1:
        raise ValueError("agents: need at least 1")
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    side = spacing * np.sqrt(agents)
    pos = rng.uniform(0.0, side, size=(agents, 2))
    dist = pairwise_distances(pos)
    order = rng.permutation(agents)
    reach = np.zeros(agents)
    for m in range(1, agents):
        child = order[m]
        earlier = order[:m]
        parent = earlier[np.argmin(dist[child, earlier])]
        reach[parent] = max(reach[parent], dist[parent, child])
    reach *= rng.uniform(1.0, 1.1, size=agents)
    np.fill_diagonal(dist, np.inf)
    nearest = dist.min(axis=1) if agents > 1 else np.ones(1)
    leaf = nearest * rng.uniform(0.3, 1.0, size=agents)
    ranges = np.where(reach > 0.0, reach, leaf)
    specs = tuple(
        AgentSpec(
            position=(float(pos[i, 0]), float(pos[i, 1])),
            range=float(max(ranges[i], 1e-6)),
            send=draw_schedule(schedule, steps, rng),
        )
        for i in range(agents)
    )
    return Scenario(
        name=name or f"random-n{agents}-s{seed}",
        steps=steps,
        T=T if T is not None else default_T(agents),
        gamma=gamma,
        seed=seed,
        policy=policy,
        agents=specs,
    )


def default_T(agents: int) -> float:
    """The sampling period of a random scenario unless given: min(0.1, 0.5 / N)."""
    return min(0.1, 0.5 / agents)


def consensus_time(agents: int, gamma: float, spacing: float = 1.5) -> float:
    """The consensus time scale of a random scenario, ``t_c = spacing sqrt(N) / gamma``: the
    time an agent moving at the control bound takes to cross the placement square. A scale
    for the horizon (``steps = "3tc"``, docs/stress.md), not a prediction: small teams
    converge in a few t_c, large ones within about one."""
    return spacing * float(np.sqrt(agents)) / gamma


def draw_crashes(agents: int, steps: int, count: int, down: int, seed: int) -> tuple[Crash, ...]:
    """``count`` distinct agents, each down from a step drawn from 0..K-1 for ``down`` steps
    (0: for good; also for good when the restart would fall after step K), drawn from
    the stream ``(streams.CRASH,)``: the scenario's own draws stay as
    they are without crashes."""
    if not 0 <= count <= agents:
        raise ValueError(f"crashes: need 0 <= crashes <= N = {agents}, got {count}")
    if down < 0:
        raise ValueError(f"down: must be >= 0, got {down}")
    if count == 0:
        return ()
    rng = streams.rng(seed, streams.CRASH)
    who = np.sort(rng.choice(agents, size=count, replace=False))
    at = rng.integers(0, steps, size=count)
    return tuple(
        Crash(int(a), int(k), int(k) + down if down and int(k) + down <= steps else None)
        for a, k in zip(who, at, strict=True)
    )
