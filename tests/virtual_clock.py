"""The production real-time drivers in one process on a virtual clock, with a memory link.

``VirtualLoop`` is an asyncio event loop whose time is virtual: when nothing is ready it
jumps to the next timer instead of waiting, so ``asyncio.sleep`` and ``call_later`` cost
no wall time and a run is deterministic at any machine load. ``run_virtual`` drives the
channel's ``RtService`` (the very object the channel process uses) and every agent's
``tick_loop`` (the agent process's) on it: agent j takes the tick of its own step k
``lag(j, k)`` after its due time (a busy machine), each report reaches the channel
``transit(j, k)`` model seconds after its tick (in order per agent), each delivery and ack
reaches its agent ``back(j, k)`` after the channel publishes it, all through the wire
codec; ``crash`` kills agents for good at their own steps, and the scenario's own crash
faults kill and restart them (handled by the service as the channel process handles them;
a restart starts a fresh agent at the due time of its own restart step, with a new inbox,
told what the channel process tells a fresh process, and no start-up delay). ``drift``:
the clocks' true drifts (default: the declared ones); ``agent``: how each agent's state
is made (a test agent that misbehaves; default ``RtAgent``). Speed 1, epoch 0.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import heapq
import itertools
import selectors
from collections.abc import Callable
from typing import Any

from rangeswarm.agents.realtime import RtAgent, join_step, tick_loop
from rangeswarm.channel.rtfaults import RtFaults
from rangeswarm.channel.rtservice import RtService
from rangeswarm.engine.rtworld import Outgoing, RtWorld
from rangeswarm.spec.scenario import Crash, Scenario
from rangeswarm.wire.realtime import RtStart, decode_incoming, decode_report

Delay = Callable[[int, int], float]  # (agent, own step) -> model seconds


class _Selector(selectors.BaseSelector):
    """No I/O: a select with a timeout moves the loop's virtual time by it."""

    def __init__(self, loop: VirtualLoop) -> None:
        self._loop, self._keys = loop, {}  # type: ignore[var-annotated]

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        fd = fileobj if isinstance(fileobj, int) else fileobj.fileno()
        key = selectors.SelectorKey(fileobj, fd, events, data)
        self._keys[fd] = key
        return key

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        fd = fileobj if isinstance(fileobj, int) else fileobj.fileno()
        return self._keys.pop(fd)  # type: ignore[no-any-return]

    def select(self, timeout: float | None = None) -> list[Any]:
        if timeout is None:
            raise RuntimeError("virtual clock: nothing left to wait for (a deadlock)")
        self._loop.now += max(0.0, timeout)
        return []

    def get_map(self) -> Any:
        return self._keys


class VirtualLoop(asyncio.SelectorEventLoop):
    def __init__(self) -> None:
        self.now = 0.0
        super().__init__(_Selector(self))

    def time(self) -> float:
        return self.now


def _zero(_j: int, _k: int) -> float:
    return 0.0


class _Late:
    """Agent j's clock on the loop: ticks taken ``lag(j, k)`` after their due time."""

    def __init__(self, loop: VirtualLoop, j: int, lag: Delay) -> None:
        self.loop, self.j, self.lag = loop, j, lag

    def now(self) -> float:
        return self.loop.time()

    def tick(self, k: int, due: float) -> float:
        return due + self.lag(self.j, k)


def run_virtual(s: Scenario, transit: Delay = _zero, back: Delay = _zero,
                drift: list[float] | None = None, lag: Delay = _zero,
                crash: dict[int, int] | None = None, fast: bool = True,
                agent: Callable[..., RtAgent] = RtAgent) -> RtWorld:
    """Run ``s`` under the real-time clock on a virtual clock; the channel's world.
    ``fast``: the agents' float path (RtAgent's), else their numpy rows; ``agent``: makes
    agent j (``agent(s, j, fast)``; a test's agent that breaks a rule)."""
    drifts = [a.drift for a in s.agents] if drift is None else drift
    if crash:
        s = dataclasses.replace(s, faults=dataclasses.replace(
            s.faults, crashes=tuple(Crash(i, k) for i, k in sorted(crash.items()))))
    loop = VirtualLoop()
    try:
        return loop.run_until_complete(_run(loop, s, transit, back, drifts, lag, fast, agent))
    finally:
        loop.close()


async def _run(loop: VirtualLoop, s: Scenario, transit: Delay, back: Delay,
               drifts: list[float], lag: Delay, fast: bool,
               make: Callable[..., RtAgent]) -> RtWorld:
    n, K = s.n, s.steps
    world = RtWorld(s, 1.0)
    faults = RtFaults(s, drifts, 1.0)
    faults.t0 = 0.0
    ticks: list[asyncio.Task[None]] = []
    start = RtStart(0.0, 1.0)
    respawns = [0]  # restarts scheduled, not yet started
    respawned = asyncio.Event()

    def crash(i: int, _k: int, restart: int) -> None:  # the process is killed
        ticks[i].cancel()
        if restart < 0:
            world.gone[i] = True
        else:
            respawns[0] += 1
            loop.call_at(faults.due_time(i, restart), respawn, i, restart)

    def respawn(i: int, r: int) -> None:  # a fresh process, as channel.realtime starts one
        respawns[0] -= 1
        world.resume(i, loop.time())
        fresh = make(s, i, fast)
        fresh.resume(join_step(start, s.T, drifts[i], r, K, loop.time(), fresh.phase),
                     world.latest[i].copy(), service.told(i))
        inboxes[i], on_way[i] = asyncio.Queue(), []  # the killed process's queue died with it
        ticks[i] = asyncio.create_task(tick_loop(fresh, inboxes[i], start, Link(i), drifts[i],
                                                 clock=_Late(loop, i, lag)))
        everything.append(ticks[i])
        respawned.set()
    inboxes: list[asyncio.Queue[Any]] = [asyncio.Queue() for _ in range(n)]
    on_way: list[list[tuple[float, int, Any]]] = [[] for _ in range(n)]
    order = itertools.count()

    def send(out: Outgoing) -> None:  # channel -> agent, through the wire codec
        message = decode_incoming(out.message.to_wire(), n, K)
        at = loop.time() + back(out.to, out.k)
        heapq.heappush(on_way[out.to], (at, next(order), message))
        loop.call_at(at, arrive, out.to)  # ties at one instant: in publication order

    def arrive(j: int) -> None:
        inboxes[j].put_nowait(heapq.heappop(on_way[j])[2])

    service = RtService(world, faults, 1.0, send, loop.time, crash)
    service.t0 = 0.0
    arrived = [0.0] * n  # each agent's latest report arrival: one link keeps the order

    class Link:
        def __init__(self, j: int) -> None:
            self.j = j
            self.queue: collections.deque[Any] = collections.deque()

        def put(self, payload: bytes) -> None:  # agent -> channel
            rep = decode_report(payload, n, K)
            at = max(arrived[self.j], loop.time() + transit(self.j, rep.k))
            arrived[self.j] = at
            self.queue.append(rep)  # timers due at one instant may run in any order:
            loop.call_at(at, self.arrive)  # each arrival takes the oldest report

        def arrive(self) -> None:
            service.on_report(self.queue.popleft(), loop.time())

    agents = [make(s, j, fast) for j in range(n)]
    ticks += [asyncio.create_task(tick_loop(a, inboxes[j], start, Link(j), drifts[j],
                                            clock=_Late(loop, j, lag)))
              for j, a in enumerate(agents)]
    everything = list(ticks)  # with the restarted agents' ticks
    while True:  # no timer of its own: a poll would reorder the agents' same-time events
        await asyncio.gather(*everything, return_exceptions=True)
        if not respawns[0] and all(task.done() for task in everything):
            break
        if respawns[0]:
            await respawned.wait()
            respawned.clear()
    for task in everything:
        if not task.cancelled() and task.exception() is not None:
            raise task.exception()  # type: ignore[misc]
    while not world.final or service.held:  # reports and held deliveries on their way
        await asyncio.sleep(s.T)
    return world
