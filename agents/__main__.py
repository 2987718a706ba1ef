"""Agent processes: ``python -m rangeswarm.agents [--clock lockstep|realtime] --connect EP
--scenario FILE --id N [N ...] [--run RUN] [--zenoh-config CFG]`` (the command-line contract
of docs/deploy.md). ``--clock realtime`` runs the agents on their own wall-clock timers
(agents/realtime.py); the rest of this page is the lockstep clock.

A thin shell around ``AgentState``: a Zenoh client session; each delivery is handled on the
Zenoh thread that brings it (``Relay``: validate, law, encode, publish, no hop into the event
loop), and asyncio, under one TaskGroup, waits for the agents to finish and watches the
channel's liveliness (the agents leave when the channel goes). Several ids pack that many
independent agents into one process: each has its own state, schedule, held messages and
ready token; they share the session and, per block of consecutive ids a..b, one bundled
report and one bundled delivery per step (agents/packed.py, rangeswarm.wire.bundle;
``--no-bundle``: one subscriber and publisher per agent, as a process with one agent has).
SIGINT/SIGTERM end it cleanly; the session is always closed. Malformed or out-of-step
deliveries are counted, logged on stderr and ignored. Without ``--run`` the agents take the
run key from the liveliness token ``swarm/<run>/alive/channel`` of the channel they connect
to. Every report goes out with its tag and every delivery is checked for the channel's
(rangeswarm.wire.mac), with the keys found in the environment (``RANGESWARM_KEYS`` from the
launcher, or a deployment's ``RANGESWARM_RUN_KEY``); the final report carries the count of
refused deliveries by kind.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np
import zenoh

from rangeswarm.agents import realtime
from rangeswarm.agents.guard import run_guarded
from rangeswarm.agents.packed import Outbox, block_decoder
from rangeswarm.agents.state import AgentCore, ProtocolError, make_state
from rangeswarm.model.policies import PolicyError
from rangeswarm.net.bridge import Direct, Liveliness, client_config, publisher
from rangeswarm.net.keys import key
from rangeswarm.net.ready import agent_token, own_secret
from rangeswarm.net.runtime import AGENT_ENV
from rangeswarm.net.runtime import apply as apply_runtime
from rangeswarm.spec.pin import load_pinned
from rangeswarm.spec.scenario import ScenarioError
from rangeswarm.wire.bundle import DeliveryBundle, block_name, id_blocks
from rangeswarm.wire.mac import Keys, Sealer, sealer
from rangeswarm.wire.messages import (
    Delivery,
    PlainDelivery,
    Report,
    decode_delivery,
    decode_plain_delivery,
)
from rangeswarm.wire.realtime import RtStart

log = logging.getLogger("agents")
LINGER = 10.0  # s to wait after the final report for the channel to retire its token


class ChannelGone(Exception):
    """The channel's liveliness token disappeared: the run is over for this agent."""


class Relay:
    """The process's agents on the wire. Each delivery is handled on the Zenoh thread that
    brings it (``rangeswarm.net.bridge.Direct``: validate, ``AgentState.on_delivery``, encode,
    publish), with no hop into the event loop; the loop learns only that every agent is
    done (``finished``) or that handling failed (the exception, on ``finished``). One
    subscriber and publisher per agent, or (``bundle``) one pair per block of consecutive
    ids, whose reports an Outbox gathers into one ReportBundle per round."""

    def __init__(self, session: zenoh.Session, run: str, states: Sequence[AgentCore],
                 express: bool, bundle: bool, keys: Keys | None = None) -> None:
        loop = asyncio.get_running_loop()
        self.states = {st.agent: st for st in states}
        self.lock = threading.Lock()  # one agent step at a time, whichever thread runs it
        self.finished: asyncio.Future[None] = loop.create_future()
        self.ignored = dict.fromkeys(self.states, 0)  # out-of-step deliveries, per agent
        self._left = sum(not st.done for st in states)
        self._first: list[tuple[AgentCore, Callable[[Report], None]]] = []
        self.handlers: dict[str, Direct[Any]] = {}
        self.declared: list[object] = []  # keep referenced: a dropped one is undeclared
        n, steps = states[0].n, states[0].steps
        if not bundle:
            for st in states:
                label, report_key = str(st.agent), key(run, "report", st.agent)
                pub = publisher(session, report_key, express)
                send = self._sender(pub, sealer(keys, label, report_key))
                opener = sealer(keys, label, key(run, "deliver", st.agent))
                self._wire(session, key(run, "deliver", st.agent), f"agent {st.agent}",
                           partial(_open_delivery, opener, n, st.plain),
                           partial(self._step, st, send),
                           pub)
                self._first.append((st, send))
            return
        for first, last in id_blocks(list(self.states)):
            name = block_name(first, last)
            report_key = key(run, "report", name)
            pub = publisher(session, report_key, express)
            seal = sealer(keys, name, report_key)
            outbox = Outbox(range(first, last + 1), partial(_put_sealed, pub, seal), steps,
                            self.refused)
            self._wire(session, key(run, "deliver", name), f"agents {name}",
                       block_decoder(first, last, n, sealer(keys, name, key(run, "deliver", name))),
                       partial(self._split, outbox.put), pub)
            self._first += [(self.states[i], outbox.put) for i in range(first, last + 1)]

    def _sender(self, pub: zenoh.Publisher, seal: Sealer) -> Callable[[Report], None]:
        """Publish a report (the final one with the process's refusal counts), sealed."""
        steps = next(iter(self.states.values())).steps

        def send(r: Report) -> None:
            if r.k >= steps:
                r = replace(r, refused=self.refused())
            pub.put(seal.seal(r.to_wire()))

        return send

    def refused(self) -> tuple[tuple[str, int], ...]:
        """The deliveries this process refused so far, by kind (``out_of_step`` for the
        well-formed ones that did not fit an agent's step)."""
        counts: Counter[str] = Counter()
        for h in self.handlers.values():
            counts.update(h.rejections.kinds)
        counts["out_of_step"] += sum(self.ignored.values())
        return tuple(sorted((k, v) for k, v in counts.items() if v))

    def _wire(self, session: zenoh.Session, key_expr: str, what: str,
              decode: Callable[[bytes, str], Any], handle: Callable[[Any], None],
              pub: zenoh.Publisher) -> None:
        loop = self.finished.get_loop()
        h = self.handlers[what] = Direct(loop, decode, handle, self.lock, what, self._fail)
        self.declared += [session.declare_subscriber(key_expr, h.handler()), pub]

    def start(self) -> None:
        """Send every agent's first report (round 0, or the round it resumes at)."""
        with self.lock:
            for st, send in self._first:
                send(st.report())
        if not self._left:  # resumed after the last step: nothing more to do
            self._settle(None)

    def _split(self, send: Callable[[Report], None], bundle: DeliveryBundle) -> None:
        for i, d in zip(bundle.ids.tolist(), bundle.split(), strict=True):
            self._step(self.states[i], send, d)

    def _step(self, st: AgentCore, send: Callable[[Report], None],
              d: Delivery | PlainDelivery) -> None:
        """One lockstep step of agent ``st`` (on a Zenoh thread, under the lock)."""
        try:
            report = st.on_delivery(d)
        except ProtocolError as exc:
            self.ignored[st.agent] += 1
            log.warning("agent %d: ignored delivery: %s", st.agent, exc)
            return
        send(report)
        if st.done:
            self._left -= 1
            if not self._left:
                self.finished.get_loop().call_soon_threadsafe(self._settle, None)

    def _fail(self, exc: BaseException) -> None:
        self._settle(exc)

    def _settle(self, exc: BaseException | None) -> None:
        if self.finished.done():
            return
        if exc is None:
            self.finished.set_result(None)
        else:
            self.finished.set_exception(exc)

    def rejected(self) -> list[tuple[str, int]]:
        """Malformed deliveries, per agent or (bundled) per id block."""
        return [(what, h.rejected) for what, h in self.handlers.items()]


def _open_delivery(opener: Sealer, n: int, plain: bool, payload: bytes,
                   _key: str) -> Delivery | PlainDelivery:
    """A delivery, checked and decoded to the form its agent steps on (``plain``)."""
    body = opener.open(payload)
    return decode_plain_delivery(body, n) if plain else decode_delivery(body, n)


def _put_sealed(pub: zenoh.Publisher, seal: Sealer, body: bytes) -> None:
    pub.put(seal.seal(body))


async def watch_channel(alive: Liveliness, channel_key: str) -> None:
    while channel_key not in alive.gone:
        await alive.wait_change()
    raise ChannelGone


class NoChannel(Exception):
    """A start-up failure told in one line: no channel (or several) on the router, or an
    id outside the scenario's team."""


async def discover_run(session: zenoh.Session, timeout: float) -> str:
    """The run key of the one channel on this router, from its liveliness token."""
    found = Liveliness(asyncio.get_running_loop())
    sub = session.liveliness().declare_subscriber(key("*", "alive", "channel"),
                                                  found.callback, history=True)
    try:
        async with asyncio.timeout(timeout):
            while not found.alive:
                await found.wait_change()
    except TimeoutError:
        raise NoChannel(f"no channel announced a run within {timeout:g} s") from None
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    if len(found.alive) > 1:
        raise NoChannel(f"several runs on this router: {sorted(found.alive)}; give --run")
    return next(iter(found.alive)).split("/")[1]


async def run_agent(connect: str, run: str | None, agent: int | Sequence[int],
                    scenario_path: str, express: bool, zenoh_config: str | None = None,
                    resume: tuple[int, list[float], int | None] | None = None,
                    bundle: bool = True, fast: bool = True) -> int:
    """Run one agent, or several (a sequence of ids) in this process; 0 when all are
    done, 3 when the channel went first. ``resume``: (step, true position, the next_k its
    last transmission announced or None) of a restart after a crash (one agent only).
    ``bundle``: several agents use the bundled wire. ``fast``: built-in policies step on
    plain floats (``agents.state.make_state``)."""
    ids = [agent] if isinstance(agent, int) else list(agent)
    scenario = load_pinned(scenario_path)  # as the launcher wrote it, if it says so
    for i in ids:
        if not 0 <= i < scenario.n:
            raise NoChannel(f"--id {i}: the scenario has agents 0..{scenario.n - 1}")
    if len(set(ids)) != len(ids):
        raise NoChannel(f"--id {' '.join(map(str, ids))}: ids must be distinct")
    if resume is not None and len(ids) != 1:
        raise NoChannel("--resume-step: a restart runs one agent")
    states = [make_state(scenario, i, fast) for i in ids]
    try:  # the message keys, set by the launcher (channel.procs) or the deployment
        keys = Keys.from_env()
    except ValueError as exc:
        raise NoChannel(str(exc)) from None
    if resume is not None:
        states[0].resume(resume[0], np.array(resume[1]), resume[2])
    alive = Liveliness(asyncio.get_running_loop())
    with zenoh.open(client_config(connect, config_file=zenoh_config)) as session:
        if run is None:
            run = await discover_run(session, 60.0)
        channel_key = key(run, "alive", "channel")
        # keep every declaration referenced: a dropped token or subscriber is undeclared
        declared = [
            session.liveliness().declare_subscriber(channel_key, alive.callback, history=True)]
        relay = Relay(session, run, states, express, bundle and len(ids) > 1, keys)
        tokens = [session.liveliness().declare_token(agent_token(run, i, own_secret()))
                  for i in ids]
        gone = False
        try:
            async with asyncio.TaskGroup() as tg:
                watcher = tg.create_task(watch_channel(alive, channel_key))
                relay.start()
                await relay.finished
                # Linger until the channel retires its token, which it does once it holds
                # every final report: closing the session at once could lose the last one.
                await asyncio.wait({watcher}, timeout=LINGER)
                watcher.cancel()
        except* ChannelGone:
            gone = True
        if gone and not all(st.done for st in states):
            who = " ".join(block_name(a, b) if a < b else str(a) for a, b in id_blocks(ids))
            log.warning("agents %s: channel gone at step %d", who, min(st.k for st in states))
            return 3
        for who, bad in relay.rejected():
            if bad:
                log.warning("%s: %d malformed or forged deliveries ignored", who, bad)
        for i, bad in relay.ignored.items():
            if bad:
                log.warning("agent %d: %d out-of-step deliveries ignored", i, bad)
        del declared, tokens, relay
    return 0


def hex_pair(text: str) -> list[float]:
    """'X,Y', each float.hex() (exact positions on the command line) or decimal."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}")
    try:
        return [float.fromhex(x) if "0x" in x.lower() else float(x) for x in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rangeswarm.agents", description=__doc__)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default): one step per delivery; realtime: each agent on "
                   "its own wall-clock timer")
    p.add_argument("--connect", required=True, help="router endpoint, tcp/127.0.0.1:PORT")
    p.add_argument("--scenario", required=True, help="the run's scenario TOML file")
    p.add_argument("--id", "--agent", dest="agent", type=int, nargs="+", required=True,
                   help="agent id(s), 0-based: several ids run that many agents in this "
                   "process")
    p.add_argument("--run", help="run key swarm/<run>/... (default: the channel's)")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file merged into the session's")
    p.add_argument("--express", action=argparse.BooleanOptionalAction, default=True,
                   help="Zenoh express publication of reports (default on)")
    p.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=True,
                   help="several ids: one bundled report and delivery per step for each "
                   "block of consecutive ids (default on)")
    p.add_argument("--scalar", action=argparse.BooleanOptionalAction, default=True,
                   help="built-in policies: step on plain floats, bitwise the numpy laws "
                   "(default on; --no-scalar: numpy one-row arrays)")
    p.add_argument("--zenoh-runtime", metavar="RON",
                   help=f"this process's ZENOH_RUNTIME (default: ${AGENT_ENV}, else one "
                   "worker thread for one subscriber; '' for Zenoh's defaults; "
                   "rangeswarm/net/runtime.py)")
    p.add_argument("--resume-step", type=int,
                   help="restart after a crash: resume at this step (set by the launcher)")
    p.add_argument("--resume-position", type=hex_pair, metavar="X,Y",
                   help="restart after a crash: true position (hex floats, exact)")
    p.add_argument("--resume-next", type=int, metavar="K",
                   help="restart after a crash under a send policy: the next_k its last "
                   "transmission announced (set by the launcher; absent: none yet)")
    p.add_argument("--drift", type=float, nargs="+", metavar="D",
                   help="realtime: relative clock drift, one value or one per id: the "
                   "period is (T / speed) * (1 + drift)")
    p.add_argument("--epoch", type=float, help="realtime restart: the run's epoch t0")
    p.add_argument("--speed", type=float, help="realtime restart: the run's speed")
    args = p.parse_args(argv)
    resume = None
    if args.resume_step is not None:
        if args.resume_position is None:
            p.error("--resume-step needs --resume-position")
        resume = (args.resume_step, args.resume_position, args.resume_next)
    elif args.resume_next is not None:
        p.error("--resume-next needs --resume-step")
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(name)s: %(message)s")
    if args.clock == "realtime":
        return _main_realtime(p, args, resume)
    if args.drift is not None or args.epoch is not None or args.speed is not None:
        p.error("--drift, --epoch and --speed need --clock realtime")
    ids = list(dict.fromkeys(args.agent))
    subscribers = len(id_blocks(ids)) if args.bundle and len(ids) > 1 else len(ids)
    try:
        apply_runtime(args.zenoh_runtime, subscribers)  # before Zenoh starts here
    except ValueError as exc:
        print(f"agents: error: {exc}", file=sys.stderr)
        return 2

    who = " ".join(map(str, args.agent))
    return run_guarded(
        lambda: run_agent(args.connect, args.run, args.agent, args.scenario, args.express,
                          args.zenoh_config, resume, args.bundle, args.scalar),
        (ScenarioError, PolicyError, NoChannel, zenoh.ZError), f"agents: error: agent {who}")


def _main_realtime(p: argparse.ArgumentParser, args: argparse.Namespace,
                   resume: tuple[int, list[float], int | None] | None) -> int:
    """``--clock realtime``: the agents on their own timers (agents/realtime.py)."""
    ids = args.agent
    if len(set(ids)) != len(ids):
        p.error(f"--id {' '.join(map(str, ids))}: ids must be distinct")
    drifts = args.drift or [0.0]
    if len(drifts) == 1:
        drifts = drifts * len(ids)
    if len(drifts) != len(ids):
        p.error(f"--drift: expected 1 or {len(ids)} values, got {len(drifts)}")
    start = None
    if args.epoch is not None or args.speed is not None:
        if args.epoch is None or args.speed is None or not args.speed > 0:
            p.error("--epoch and --speed (> 0) go together")
        start = RtStart(args.epoch, args.speed)
    if resume is not None and (start is None or len(ids) != 1):
        p.error("--resume-step needs --epoch and --speed, and one --id")
    if args.run is None:
        p.error("--clock realtime needs --run")
    at = None if resume is None else (resume[0], np.array(resume[1]), resume[2])
    who = " ".join(map(str, ids))
    try:
        apply_runtime(args.zenoh_runtime, len(ids))  # before Zenoh starts here
    except ValueError as exc:
        print(f"agents: error: {exc}", file=sys.stderr)
        return 2
    return run_guarded(
        lambda: realtime.run(args.connect, args.run, ids, args.scenario, drifts, start, at,
                             args.bundle),
        (ScenarioError, PolicyError, realtime.Refusal, zenoh.ZError),
        f"agents: error: agent {who}")


if __name__ == "__main__":
    raise SystemExit(main())
