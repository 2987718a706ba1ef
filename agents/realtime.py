"""One agent on its own wall-clock timer (``swarm run --clock realtime``; docs/emulator.md).

``python -m rangeswarm.agents.realtime --connect EP --run RUN --id I --scenario FILE``. After the
channel's ``RtStart`` (epoch t0, speed X), tick k is due at ``t0 + k * (T / X) * (1 +
drift)`` on this process's clock, with no barrier. At tick k the agent publishes its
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
A restart after a crash (``--epoch --speed --resume-step --resume-position``): a fresh
process with no memory, at its true position, joining at the current own step of its clock.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import zenoh

from rangeswarm.agents.guard import run_guarded
from rangeswarm.agents.rtplan import Pending, replan
from rangeswarm.agents.state import AgentState
from rangeswarm.model.policies import PolicyError
from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.net.bridge import Inbox, Liveliness, client_config, publisher
from rangeswarm.net.keys import key
from rangeswarm.spec.scenario import Scenario, ScenarioError, load
from rangeswarm.wire.mac import NO_MAC, Keys, Sealer, sealer
from rangeswarm.wire.realtime import (
    RtAck,
    RtEnd,
    RtMessage,
    RtReport,
    RtStart,
    decode_end,
    decode_incoming,
    decode_start,
)

log = logging.getLogger("agents.realtime")
LINGER = 10.0
REJOIN = 10.0  # s to wait for a channel whose token went (a channel restart)
REPEAT = 0.5  # s between copies of the final report until the channel's RtEnd
SETTLE = 0.5  # fraction of a period between transmitting and acting
_EMPTY = RtAck(-1, np.zeros(0, dtype=np.int64), np.zeros(0))  # no ack received yet


class RtAgent(AgentState):
    """AgentState driven by its own ticks instead of lockstep deliveries (no networking)."""

    def __init__(self, scenario: Scenario, agent: int) -> None:
        super().__init__(scenario, agent)
        self.heard_now = np.zeros(self.n, dtype=np.bool_)  # messages since the last act
        self.ack: RtAck | None = None
        self.ignored = 0
        self.final: bytes | None = None  # the step-K report, as published
        # the real-time model (docs/policies.md, section 8) for the policy
        drifts = np.array([a.drift for a in scenario.agents], dtype=np.float64)
        self._age = np.zeros(1, dtype=np.int64)
        self._ack_position = np.zeros((1, 2))
        self._step = np.zeros(1, dtype=np.int64)
        self._seen = np.full((1, self.n), -1, dtype=np.int64)  # held_step when it transmitted
        self.plan_extra = {"ack_age": self._age, "ack_position": self._ack_position,
                           "latency": np.array([scenario.latency_bound]),
                           "drift": drifts[agent:agent + 1], "team_drift": drifts[None, :],
                           "step": self._step, "seen_step": self._seen}
        # the latest ack received: its own step, the position then, the ack
        self.last_ack: tuple[int, np.ndarray, RtAck] | None = None
        self.pending: Pending | None = None  # a plan made without its ack (agents.rtplan)
        self.unacked: dict[int, np.ndarray] = {}  # own transmissions after last_ack: r_i[k]
        self.replans = 0  # plans made again from a late ack

    def transmit(self, t: float) -> RtReport:
        """The report of the current own step k (the transmission, if scheduled)."""
        k = self.k
        if self.sends(k):
            nxt = self.next_of[k]
            self.pending = None  # too late now: this transmission uses the plan it has
            self._seen[0] = self.held_step  # what the channel had surely handled (F8')
            return RtReport(self.agent, k, t, self.position, self.control, self.plan,
                            -1 if nxt == NO_NEXT else nxt)
        return RtReport(self.agent, k, t, self.position, self.control)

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
        for old in [x for x in self.unacked if x <= k]:
            del self.unacked[old]

    def act(self) -> None:
        """u_i[k] from the held messages valid at the own step k, move, plan; k += 1."""
        k = self.k
        u = self.control_at(k)
        if self.sends(k) and self.next_of[k] != NO_NEXT:
            if self.ack is not None and self.ack.k == k:
                self._newer_ack(k, self.position, self.ack)
            elif len(self.unacked) < 1024:
                self.unacked[k] = self.position
            # without this step's ack: the latest one received, its age and position
            k_a, self._ack_position[0], ack = self.last_ack or (k + 1, self.position, _EMPTY)
            self._age[0], self._step[0] = k - k_a, k
            d_k = self.plan
            self.plan_next(ack.receivers, ack.distance, np.flatnonzero(self.heard_now), u,
                           self.next_of[k] - k)
            if k_a != k and self.policy.plans_without_ack:
                self.pending = Pending(k, self.position, u, self.next_of[k] - k, d_k)
        self.ack = None
        self.heard_now[:] = False
        self.advance(u)


async def tick_loop(agent: RtAgent, inbox: Inbox[RtMessage | RtAck], start: RtStart,
                    pub: zenoh.Publisher, drift: float, seal: Sealer = NO_MAC,
                    refused: Callable[[], tuple[tuple[str, int], ...]] = tuple) -> None:
    """Tick until the own step K; the step-K report carries ``refused()``."""
    period = agent.T / start.speed * (1.0 + drift)

    async def drain() -> None:
        while True:
            agent.on_message(await inbox.get())

    drainer = asyncio.create_task(drain())
    try:
        while True:
            due = start.t0 + agent.k * period
            await asyncio.sleep(max(0.0, due - time.time()))
            report = agent.transmit(time.time())
            if agent.done:
                report = replace(report, refused=refused())
            wire = seal.seal(report.to_wire())
            pub.put(wire)
            if agent.done:
                agent.final = wire
                return
            await asyncio.sleep(max(0.0, due + SETTLE * period - time.time()))
            agent.act()
    finally:
        drainer.cancel()


def join_step(start: RtStart, T: float, drift: float, resume_step: int, steps: int,
              now: float) -> int:
    """The own step a restarted agent joins at: the next tick of its clock at or after
    ``now``, not before ``resume_step``, at most K."""
    period = T / start.speed * (1.0 + drift)
    return min(steps, max(resume_step, math.ceil((now - start.t0) / period)))


async def run(connect: str, run_name: str, i: int, scenario_path: str, drift: float,
              start_given: RtStart | None = None,
              resume: tuple[int, np.ndarray] | None = None) -> int:
    scenario = load(scenario_path)
    if not 0 <= i < scenario.n:
        print(f"agents.realtime: error: --id {i} outside 0..{scenario.n - 1}", file=sys.stderr)
        return 2
    agent = RtAgent(scenario, i)
    try:  # the message keys, set by the launcher (channel.procs)
        keys = Keys.from_env()
    except ValueError as exc:
        print(f"agents.realtime: error: {exc}", file=sys.stderr)
        return 2
    own = sealer(keys, str(i), key(run_name, "rt", "deliver", i))
    first = sealer(keys, "all", key(run_name, "rt", "start"))
    last = sealer(keys, "all", key(run_name, "rt", "end"))
    loop = asyncio.get_running_loop()
    # checked on arrival (``early``): a flood of forged messages takes no room in the queues
    inbox: Inbox[RtMessage | RtAck] = Inbox(
        loop, lambda b, _: decode_incoming(own.open(b), scenario.n, scenario.steps), 4096,
        f"agent {i}", early=True)
    starts: Inbox[RtStart] = Inbox(loop, lambda b, _: decode_start(first.open(b)), 4,
                                   f"agent {i}", early=True)
    ends: Inbox[RtEnd] = Inbox(loop, lambda b, _: decode_end(last.open(b)), 4, f"agent {i}",
                               early=True)
    alive = Liveliness(loop)
    with zenoh.open(client_config(connect)) as session:
        channel_key = key(run_name, "alive", "channel")
        declared = [
            session.liveliness().declare_subscriber(channel_key, alive.callback, history=True),
            session.declare_subscriber(key(run_name, "rt", "deliver", i), inbox.handler()),
            session.declare_subscriber(key(run_name, "rt", "start"), starts.handler()),
            session.declare_subscriber(key(run_name, "rt", "end"), ends.handler()),
        ]
        pub = publisher(session, key(run_name, "rt", "report", i))
        token = session.liveliness().declare_token(key(run_name, "ready", "agent", i))
        start = start_given or await starts.get()
        if resume is not None:  # a fresh process after a crash: no memory, true position
            agent.resume(join_step(start, scenario.T, drift, resume[0], scenario.steps,
                                   time.time()), resume[1])
        def refused() -> tuple[tuple[str, int], ...]:
            counts = inbox.kinds + starts.kinds + ends.kinds
            counts["out_of_step"] += agent.ignored
            return tuple(sorted((k, v) for k, v in counts.items() if v))

        ticks = asyncio.create_task(tick_loop(
            agent, inbox, start, pub, drift,
            sealer(keys, str(i), key(run_name, "rt", "report", i)), refused))
        gone = asyncio.create_task(_watch_channel(alive, channel_key, agent))
        end = asyncio.create_task(ends.get())
        await asyncio.wait({ticks, gone, end}, return_when=asyncio.FIRST_COMPLETED)
        if not ticks.done():
            ticks.cancel()
            log.warning("agent %d: channel %s at step %d", i,
                        "ended the run" if end.done() else "gone", agent.k)
            return 3
        ticks.result()
        repeat = asyncio.create_task(_repeat_final(agent, pub))
        await asyncio.wait({gone, end}, timeout=LINGER, return_when=asyncio.FIRST_COMPLETED)
        for t in (gone, end, repeat):
            t.cancel()
        bad = inbox.rejected + agent.ignored
        if bad:
            log.warning("agent %d: %d malformed or stale messages ignored", i, bad)
        del declared, token
    return 0


async def _repeat_final(agent: RtAgent, pub: zenoh.Publisher) -> None:
    """Publish the final report again every REPEAT s until the channel ends the run: it
    is lost if it went out while the router was away (a channel restart); the channel
    counts the copies it did not need."""
    assert agent.final is not None
    while True:
        await asyncio.sleep(REPEAT)
        pub.put(agent.final)


async def _watch_channel(alive: Liveliness, channel_key: str, agent: RtAgent) -> None:
    """Return once the channel's token went and did not come back within REJOIN s (a
    channel restart brings it back)."""
    while True:
        while channel_key not in alive.gone or channel_key in alive.alive:
            await alive.wait_change()
        log.warning("agent %d: channel token gone at step %d; waiting for it", agent.agent,
                    agent.k)
        try:
            async with asyncio.timeout(REJOIN):
                while channel_key not in alive.alive:
                    await alive.wait_change()
        except TimeoutError:
            return


def hex_pair(text: str) -> np.ndarray:
    """X,Y as two floats, each decimal or float.hex (exact)."""
    try:
        x, y = (float.fromhex(v) if "0x" in v.lower() else float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}") from None
    return np.array([x, y])


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rangeswarm.agents.realtime", description=__doc__)
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--scenario", required=True)
    p.add_argument("--drift", type=float, default=0.0,
                   help="relative clock drift: the period is (T / speed) * (1 + drift)")
    p.add_argument("--epoch", type=float, help="a restart: the run's epoch t0 (no RtStart)")
    p.add_argument("--speed", type=float, help="a restart: the run's speed")
    p.add_argument("--resume-step", type=int, help="a restart: join at this own step or later")
    p.add_argument("--resume-position", type=hex_pair, metavar="X,Y",
                   help="a restart: the true position (float.hex pair)")
    args = p.parse_args(argv)
    start = resume = None
    if args.epoch is not None or args.speed is not None:
        if args.epoch is None or args.speed is None or not args.speed > 0:
            p.error("--epoch and --speed (> 0) go together")
        start = RtStart(args.epoch, args.speed)
    if args.resume_step is not None:
        if args.resume_position is None or start is None:
            p.error("--resume-step needs --resume-position, --epoch and --speed")
        resume = (args.resume_step, args.resume_position)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(name)s: %(message)s")

    return run_guarded(
        lambda: run(args.connect, args.run, args.id, args.scenario, args.drift, start, resume),
        (ScenarioError, PolicyError, zenoh.ZError), f"agents.realtime: error: agent {args.id}")


if __name__ == "__main__":
    raise SystemExit(main())
