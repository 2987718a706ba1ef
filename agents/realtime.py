"""Agents on their own wall-clock timers (``swarm run --clock realtime``; docs/emulator.md).

``python -m rangeswarm.agents --clock realtime --connect EP --run RUN --id I [I ...]
--scenario FILE [--drift D [D ...]] [--no-bundle]``: one agent, or several packed in this
process, each with its own timer and drift, its own keys and ready token (one shared
session; a block of consecutive ids also takes the channel's bundles, one put per pass for
all of them, on ``rt/deliver/<a>-<b>``). After the
channel's ``RtStart`` (epoch t0, speed X), tick k of agent i is due at ``t0 + (k + phase_i)
* (T / X) * (1 + drift_i)`` on this process's clock (its scenario's ``phase``), with no
barrier. At tick k the agent publishes its
``RtReport`` (r_i[k], u_i[k-1], and the range and next_k if its schedule transmits at
its own step k), waits half a period for what is on the air (the ack of its
transmission, the others' messages), then computes u_i[k] from the messages it holds (a
message of the sender's step k with next_k, arriving at the own step k', is valid while
the own step < k' + next_k - k), moves and plans its next range from the ack (if the ack
of this step did not come within the half period, the policy is told so: one that
``plans_without_ack`` in the registry, ``safe_rt``, plans without it, the others keep the
range as it was). After its step-K report it
repeats that report every REPEAT s until the channel's ``RtEnd``, and leaves. If the
channel's liveliness token goes (a channel restart), it keeps ticking and waits REJOIN s
for the token to come back (the client session reconnects by itself).
A restart after a crash (``--epoch --speed --resume-step --resume-position``, and under a
send policy ``--resume-next``): a fresh process of one agent with no memory, at its true
position, joining at the current own step of its clock (and transmitting first at the
later of that step and the next_k it announced: rangeswarm.model.faults.resumed_send).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
import zenoh

from rangeswarm.agents.rtplan import Pending, replan, row_plan, scalar_policy
from rangeswarm.agents.state import AgentState
from rangeswarm.model import scalar
from rangeswarm.model.announce import Commitments
from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.model.timing import due_time
from rangeswarm.net.bridge import Direct, Inbox, Liveliness, client_config, publisher
from rangeswarm.net.keys import key
from rangeswarm.net.ready import agent_token, own_secret
from rangeswarm.spec.pin import load_pinned
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.bundle import block_name, id_blocks
from rangeswarm.wire.mac import NO_MAC, Keys, Sealer, sealer
from rangeswarm.wire.realtime import (
    RtAck,
    RtEnd,
    RtMessage,
    RtReport,
    RtStart,
    decode_bundle,
    decode_end,
    decode_incoming_all,
    decode_start,
)

log = logging.getLogger("agents.realtime")
LINGER = 10.0
REJOIN = 10.0  # s to wait for a channel whose token went (a channel restart)
REPEAT = 0.5  # s between copies of the final report until the channel's RtEnd
SETTLE = 0.5  # fraction of a period between transmitting and acting
_EMPTY = RtAck(-1, np.zeros(0, dtype=np.int64), np.zeros(0))  # no ack received yet


class RtAgent(AgentState):
    """AgentState driven by its own ticks instead of lockstep deliveries (no networking).

    ``fast`` (default): the control and, for a policy whose row form plans real-time rows
    (``rtplan.scalar_policy``: every built-in), the plan are computed on plain floats
    (rangeswarm.model.scalar, rtscalar), bitwise the numpy rows (tests/test_rtscalar.py);
    the state is kept in numpy arrays either way."""

    def __init__(self, scenario: Scenario, agent: int, fast: bool = True) -> None:
        super().__init__(scenario, agent)
        self.scalar = fast and scalar_policy(self.policy)
        self.fast = fast
        self.heard_now = np.zeros(self.n, dtype=np.bool_)  # messages since the last act
        self.ack: RtAck | None = None
        self.ignored = 0
        self.final: bytes | None = None  # the step-K report, as published
        # the real-time model (docs/policies.md, section 8) for the policy
        drifts = np.array([a.drift for a in scenario.agents], dtype=np.float64)
        phases = np.array([a.phase for a in scenario.agents], dtype=np.float64)
        self.phase = float(phases[agent])  # its ticks' offset, in own periods
        self._age = np.zeros(1, dtype=np.int64)
        self._ack_position = np.zeros((1, 2))
        self._step = np.zeros(1, dtype=np.int64)
        self._seen = np.full((1, self.n), -1, dtype=np.int64)  # held_step when it transmitted
        self.plan_extra = {"ack_age": self._age, "ack_position": self._ack_position,
                           "latency": np.array([scenario.latency_bound]),
                           "drift": drifts[agent:agent + 1], "team_drift": drifts[None, :],
                           "step": self._step, "seen_step": self._seen,
                           "phase": phases[agent:agent + 1], "team_phase": phases[None, :]}
        # the latest ack received: its own step, the position then, the ack
        self.last_ack: tuple[int, np.ndarray, RtAck] | None = None
        self.pending: Pending | None = None  # a plan made without its ack (agents.rtplan)
        self.unacked: dict[int, np.ndarray] = {}  # own transmissions after last_ack: r_i[k]
        self.replans = 0  # plans made again from a late ack
        # announced speed bounds (rangeswarm.model.announce), if the policy announces
        self.commit = Commitments(self.gamma) if self.policy.announces else None
        if self.commit is not None:
            self._announced = np.full(1, self.gamma)
            self._team_bound = np.full((1, self.n), self.gamma)
            self.plan_extra |= {"announced": self._announced, "team_bound": self._team_bound}

    def transmit(self, t: float) -> RtReport:
        """The report of the current own step k (the transmission, if scheduled)."""
        k = self.k
        bound = None
        if self.commit is not None:  # announced with every report, kept (section 8.7)
            bound = self._announced[0] = self.commit.announce(k)
        if self.sends(k):
            nxt = self.next_step(k)  # a send policy decides it here (agents.state)
            self.pending = None  # too late now: this transmission uses the plan it has
            self._seen[0] = self.held_step  # what the channel had surely handled (F8')
            return RtReport(self.agent, k, t, self.position, self.control, self.plan,
                            -1 if nxt == NO_NEXT else nxt, bound=bound)
        return RtReport(self.agent, k, t, self.position, self.control, bound=bound)

    def on_message(self, m: RtMessage | RtAck) -> None:
        if isinstance(m, RtAck):
            if m.k == self.k and self.sends(m.k) and self.agent not in m.receivers:
                self.ack = m
            elif self.pending is not None and m.k == self.pending.k \
                    and self.agent not in m.receivers:
                self._late_ack(m)
            elif m.k in self.unacked and self.agent not in m.receivers:
                self._newer_ack(m.k, self.unacked[m.k], m)  # too late to plan, newer to track
            else:
                self.ignored += 1
            return
        if m.sender == self.agent or m.k <= self.held_step[m.sender]:
            self.ignored += 1  # own id, or older than what is held (reordering)
            return
        self.held[m.sender] = m.position
        # validity in the receiver's own steps: the sender's interval next_k - k counted
        # from the own step at arrival (equal to next_k without drift; robust with it)
        self.held_until[m.sender] = NO_NEXT if m.next_k < 0 else self.k + m.next_k - m.k
        self.held_step[m.sender] = m.k
        self.heard_now[m.sender] = True

    def _late_ack(self, m: RtAck) -> None:
        """The ack of the transmission planned without it: plan again from it (both plans
        bound every receiver of that transmission: the smaller one)."""
        p = self.pending
        assert p is not None
        self.pending = None
        self._newer_ack(p.k, p.position, m)
        self.plan = min(self.plan, replan(self.policy, p, m, self.n, self.initial_range,
                                          self.T, self.gamma, self.plan_extra))
        self.replans += 1

    def _newer_ack(self, k: int, position: np.ndarray, m: RtAck) -> None:
        """The latest ack received is now the one of the own step k (r_i[k] = position)."""
        self.last_ack = (k, position, m)
        self.send_ack = (m.receivers, m.distance, k)  # what a send policy reads
        for old in [x for x in self.unacked if x <= k]:
            del self.unacked[old]

    def control_at(self, k: int) -> np.ndarray:
        """u_i[k] as a (1, 2) row (``AgentState.control_at``; on floats when ``fast``)."""
        if not self.fast:
            return super().control_at(k)
        held = self.held[(self.held_until > k).nonzero()[0]].tolist()
        p = self.position.tolist()
        return np.array([scalar.control((p[0], p[1]), held, self.gamma)])

    def plan_next(self, acked: np.ndarray, distance: np.ndarray, heard: np.ndarray,
                  u: np.ndarray, delta: int) -> None:
        """``AgentState.plan_next``; on floats by the row form when ``scalar``."""
        if not self.scalar:
            return super().plan_next(acked, distance, heard, u, delta)
        if self._age[0] != 0 and not self.policy.plans_without_ack:
            return  # this step's ack did not come back: the range stays as it was
        plan = row_plan(self, acked, distance, heard, u, delta,
                        self.plan_extra if self.policy.realtime_row else None)
        if plan is None:  # a message heard but no longer held: the numpy row
            return super().plan_next(acked, distance, heard, u, delta)
        self.plan = self.policy.row_range(plan)
        return None

    def act(self) -> None:
        """u_i[k] from the held messages valid at the own step k, move, plan; k += 1."""
        k = self.k
        u = self.control_at(k)
        if self.commit is not None:
            u = self.commit.clip(k, u)
        if self.sends(k) and self.next_of[k] != NO_NEXT:
            if self.ack is not None and self.ack.k == k:
                self._newer_ack(k, self.position, self.ack)
            elif len(self.unacked) < 1024:
                self.unacked[k] = self.position
            # without this step's ack: the latest one received, its age and position
            k_a, self._ack_position[0], ack = self.last_ack or (k + 1, self.position, _EMPTY)
            self._age[0], self._step[0] = k - k_a, k
            if self.commit is not None:  # the receivers' bounds and steps, from that ack
                self._team_bound[0] = self.gamma
                if ack.bound is not None:
                    self._team_bound[0, ack.receivers] = ack.bound
                if k_a == k and ack.steps is not None:  # F8'': the step measured, exactly
                    np.maximum.at(self._seen[0], ack.receivers, ack.steps)
            d_k = self.plan
            self.plan_next(ack.receivers, ack.distance, np.flatnonzero(self.heard_now), u,
                           self.next_of[k] - k)
            if k_a != k and self.policy.plans_without_ack:
                self.pending = Pending(k, self.position, u, self.next_of[k] - k, d_k,
                                       float(self._announced[0]) if self.commit else None)
        self.ack = None
        self.heard_now[:] = False
        self.advance(u)


class Incoming(Protocol):
    """Where an agent's deliveries and acks come from (an Inbox, or a memory link)."""

    async def get(self) -> RtMessage | RtAck: ...


class Outgoing(Protocol):
    """Where its reports go (a Zenoh publisher, or a memory link)."""

    def put(self, payload: bytes) -> Any: ...


class Clock(Protocol):
    """An agent's clock: ``now()``, and ``tick(k, due)``, when it takes the tick of its own
    step k that is due at ``due``."""

    def now(self) -> float: ...
    def tick(self, k: int, due: float) -> float: ...


class WallClock:
    """The wall clock, ticks on time (a virtual clock in the tests makes them late the way
    a busy machine does)."""

    def now(self) -> float:
        return time.time()

    def tick(self, k: int, due: float) -> float:
        return due


WALL = WallClock()


async def tick_loop(agent: RtAgent, inbox: Incoming | None, start: RtStart, pub: Outgoing,
                    drift: float, seal: Sealer = NO_MAC,
                    refused: Callable[[], tuple[tuple[str, int], ...]] = tuple,
                    clock: Clock = WALL,
                    lock: AbstractContextManager[Any] | None = None) -> None:
    """Tick until the own step K; the step-K report carries ``refused()``. ``inbox``: where
    the agent's messages come from, or None when they are handed to ``agent.on_message``
    elsewhere (on the Zenoh thread that brings them, under ``lock``, which the ticks then
    take too). Each tick and each act is a callback of the loop's timer that is due then
    (one loop iteration each, where a sleeping task takes two)."""
    period = agent.T / start.speed * (1.0 + drift)
    phase = agent.phase
    guard = lock or contextlib.nullcontext()
    loop = asyncio.get_running_loop()
    done: asyncio.Future[None] = loop.create_future()
    timer: list[asyncio.TimerHandle] = []

    def at(when: float, step: Callable[[], None]) -> None:
        timer[:] = [loop.call_later(max(0.0, when - clock.now()), run, step)]

    def run(step: Callable[[], None]) -> None:
        if not done.done():
            try:
                step()
            except Exception as exc:  # raised by the await below
                done.set_exception(exc)

    def wait_tick() -> None:
        due = due_time(start.t0, agent.k, agent.T, start.speed, drift, phase)
        at(clock.tick(agent.k, due), lambda: tick(due))

    def tick(due: float) -> None:
        with guard:
            report = agent.transmit(clock.now())
            if agent.done:
                report = replace(report, refused=refused())
        wire = seal.seal(report.to_wire())
        pub.put(wire)
        if agent.done:
            agent.final = wire
            done.set_result(None)
        else:
            at(due + SETTLE * period, act)

    def act() -> None:
        with guard:
            agent.act()
        wait_tick()

    async def drain() -> None:
        assert inbox is not None
        while True:
            agent.on_message(await inbox.get())

    drainer = asyncio.create_task(drain()) if inbox is not None else None
    try:
        wait_tick()
        await done
    finally:
        for t in timer:
            t.cancel()
        if drainer is not None:
            drainer.cancel()


def join_step(start: RtStart, T: float, drift: float, resume_step: int, steps: int,
              now: float, phase: float = 0.0) -> int:
    """The own step a restarted agent joins at: the next tick of its clock at or after
    ``now``, not before ``resume_step``, at most K."""
    period = T / start.speed * (1.0 + drift)
    return min(steps, max(resume_step, math.ceil((now - start.t0) / period - phase)))


class Refusal(Exception):
    """A start-up problem told in one line (an id outside the team, a bad key)."""


async def run(connect: str, run_name: str, ids: Sequence[int], scenario_path: str,
              drifts: Sequence[float], start_given: RtStart | None = None,
              resume: tuple[int, np.ndarray, int | None] | None = None,
              bundle: bool = True) -> int:
    """Run the agents ``ids`` (drift ``drifts[x]`` each) until the channel's RtEnd: 0 when
    all are done, 3 when the channel went first. ``resume``: (own step, true position, the
    next_k its last transmission announced or None) of a restart after a crash (one
    agent). ``bundle``: each block a..b of several consecutive ids also takes the
    channel's bundles on ``rt/deliver/<a>-<b>``."""
    scenario = load_pinned(scenario_path)  # as the launcher wrote it, if it says so
    bad = [i for i in ids if not 0 <= i < scenario.n]
    if bad:
        raise Refusal(f"--id {bad[0]} outside 0..{scenario.n - 1}")
    agents = [RtAgent(scenario, i) for i in ids]
    try:  # the message keys, set by the launcher (channel.procs)
        keys = Keys.from_env()
    except ValueError as exc:
        raise Refusal(str(exc)) from None
    first = sealer(keys, "all", key(run_name, "rt", "start"))
    last = sealer(keys, "all", key(run_name, "rt", "end"))
    loop = asyncio.get_running_loop()
    who = " ".join(map(str, ids))
    starts: Inbox[RtStart] = Inbox(loop, lambda b, _: decode_start(first.open(b)), 4,
                                   f"agents {who}", early=True)
    ends: Inbox[RtEnd] = Inbox(loop, lambda b, _: decode_end(last.open(b)), 4,
                               f"agents {who}", early=True)
    failed: asyncio.Future[None] = loop.create_future()  # a message handler's bug

    def fail(exc: BaseException) -> None:
        if not failed.done():
            failed.set_exception(exc)

    locks = [threading.Lock() for _ in agents]  # each agent's state: its ticks, its messages
    inboxes = [_inbox(loop, keys, run_name, a, scenario, lock, fail)
               for a, lock in zip(agents, locks, strict=True)]
    mine = {a.agent: (a, lock) for a, lock in zip(agents, locks, strict=True)}
    bundles = [(b, _bundle_inbox(loop, keys, run_name, b, mine, scenario, fail))
               for b in (id_blocks(ids) if bundle else []) if b[1] > b[0]]
    alive = Liveliness(loop)
    with zenoh.open(client_config(connect)) as session:
        channel_key = key(run_name, "alive", "channel")
        declared = [
            session.liveliness().declare_subscriber(channel_key, alive.callback, history=True),
            session.declare_subscriber(key(run_name, "rt", "start"), starts.handler()),
            session.declare_subscriber(key(run_name, "rt", "end"), ends.handler()),
            *[session.declare_subscriber(key(run_name, "rt", "deliver", a.agent),
                                         box.handler()) for a, box in zip(agents, inboxes,
                                                                          strict=True)],
            *[session.declare_subscriber(key(run_name, "rt", "deliver", block_name(*b)),
                                         box.handler()) for b, box in bundles]]
        pubs = [publisher(session, key(run_name, "rt", "report", a.agent)) for a in agents]
        tokens = [session.liveliness().declare_token(agent_token(run_name, a.agent,
                                                                 own_secret()))
                  for a in agents]
        start = start_given or await starts.get()
        if resume is not None:  # a fresh process after a crash: no memory, true position
            agents[0].resume(join_step(start, scenario.T, drifts[0], resume[0],
                                       scenario.steps, time.time(), agents[0].phase),
                             resume[1], resume[2])

        def refused(x: int) -> Callable[[], tuple[tuple[str, int], ...]]:
            def counts() -> tuple[tuple[str, int], ...]:  # shared inboxes: the first agent's
                c = inboxes[x].rejections.kinds + (sum(
                    (box.rejections.kinds for _, box in bundles), starts.kinds + ends.kinds)
                    if x == 0 else Counter())
                c["out_of_step"] += agents[x].ignored
                return tuple(sorted((k, v) for k, v in c.items() if v))
            return counts

        ticks = asyncio.gather(*[tick_loop(
            a, None, start, pub, drift,
            sealer(keys, str(a.agent), key(run_name, "rt", "report", a.agent)), refused(x),
            lock=lock)
            for x, (a, pub, drift, lock) in enumerate(zip(agents, pubs, drifts, locks,
                                                          strict=True))])
        gone = asyncio.create_task(_watch_channel(alive, channel_key, agents))
        end = asyncio.create_task(ends.get())
        tasks: set[asyncio.Future[Any]] = {ticks, gone, end, failed}
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        if failed.done():
            ticks.cancel()
            failed.result()  # raised: the process fails loudly
        if not ticks.done():
            ticks.cancel()
            log.warning("agents %s: channel %s at step %d", who,
                        "ended the run" if end.done() else "gone", min(a.k for a in agents))
            return 3
        ticks.result()
        repeat = [asyncio.create_task(_repeat_final(a, pub))
                  for a, pub in zip(agents, pubs, strict=True)]
        await asyncio.wait({gone, end}, timeout=LINGER, return_when=asyncio.FIRST_COMPLETED)
        for t in (gone, end, *repeat):
            t.cancel()
        for a, box in zip(agents, inboxes, strict=True):
            if box.rejected + a.ignored:
                log.warning("agent %d: %d malformed or stale messages ignored", a.agent,
                            box.rejected + a.ignored)
        del declared, tokens
    return 0


def _inbox(loop: asyncio.AbstractEventLoop, keys: Keys | None, run_name: str, agent: RtAgent,
           scenario: Scenario, lock: threading.Lock,
           fail: Callable[[BaseException], None]) -> Direct[list[RtMessage | RtAck]]:
    """The agent's deliveries and acks (one, or a batch: ``wire.realtime.batch_wire``),
    each checked and handed to ``agent.on_message`` on the Zenoh thread that brings it,
    under ``lock`` (no hop into the event loop, whose wake-up costs more than the message:
    rangeswarm.net.bridge.Direct); a bug there is passed to ``fail`` on the loop."""
    i = agent.agent
    own = sealer(keys, str(i), key(run_name, "rt", "deliver", i))

    def handle(messages: list[RtMessage | RtAck]) -> None:
        for m in messages:
            agent.on_message(m)

    return Direct(loop, lambda b, _: decode_incoming_all(own.open(b), scenario.n,
                                                         scenario.steps),
                  handle, lock, f"agent {i}", fail)


def _bundle_inbox(loop: asyncio.AbstractEventLoop, keys: Keys | None, run_name: str,
                  block: tuple[int, int], mine: dict[int, tuple[RtAgent, threading.Lock]],
                  scenario: Scenario, fail: Callable[[BaseException], None]
                  ) -> Direct[list[tuple[int, RtMessage | RtAck]]]:
    """The bundles of the block a..b (``wire.realtime.bundle_wire``): one put per pass of
    the channel for all the block's agents, checked as a whole (its tag, every receiver in
    the block) and each message handed to its agent's ``on_message`` under that agent's
    lock, on the Zenoh thread that brings it (as ``_inbox``)."""
    name = block_name(*block)
    own = sealer(keys, name, key(run_name, "rt", "deliver", name))

    def handle(items: list[tuple[int, RtMessage | RtAck]]) -> None:
        for j, m in items:
            agent, lock = mine[j]
            with lock:
                agent.on_message(m)

    return Direct(loop, lambda b, _: decode_bundle(own.open(b), block[0], block[1], scenario.n,
                                                   scenario.steps),
                  handle, threading.Lock(), f"agents {name}", fail)


async def _repeat_final(agent: RtAgent, pub: zenoh.Publisher) -> None:
    """Publish the final report again every REPEAT s until the channel ends the run: it
    is lost if it went out while the router was away (a channel restart); the channel
    counts the copies it did not need."""
    assert agent.final is not None
    while True:
        await asyncio.sleep(REPEAT)
        pub.put(agent.final)


async def _watch_channel(alive: Liveliness, channel_key: str,
                         agents: Sequence[RtAgent]) -> None:
    """Return once the channel's token went and did not come back within REJOIN s (a
    channel restart brings it back)."""
    while True:
        while channel_key not in alive.gone or channel_key in alive.alive:
            await alive.wait_change()
        log.warning("agents %s: channel token gone at step %d; waiting for it",
                    " ".join(str(a.agent) for a in agents), min(a.k for a in agents))
        try:
            async with asyncio.timeout(REJOIN):
                while channel_key not in alive.alive:
                    await alive.wait_change()
        except TimeoutError:
            return
