"""Agent processes: ``python -m agents --connect EP --scenario FILE --id N [N ...]
[--run RUN] [--zenoh-config CFG]`` (the command-line contract of docs/deploy.md).

A thin shell around ``AgentState``: a Zenoh client session, and under one asyncio
TaskGroup one step loop per agent id (delivery in, law, report out) and a watch on the
channel's liveliness (the agents leave when the channel goes). Several ids pack that many
independent agents into one process: each has its own state, schedule, held messages,
ready token and task; they share the session and, per block of consecutive ids a..b, one
bundled report and one bundled delivery per step (agents/packed.py, rangeswarm.bundle;
``--no-bundle``: one subscriber and publisher per agent, as a process with one agent has).
SIGINT/SIGTERM end it cleanly; the session is always closed. Malformed or out-of-step
deliveries are counted, logged on stderr and ignored. Without ``--run`` the agents take the
run key from the liveliness token ``swarm/<run>/alive/channel`` of the channel they connect
to.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from agents.guard import run_guarded
from agents.packed import Outbox, Splitter
from agents.state import AgentState, ProtocolError
from channel.bridge import Inbox, Liveliness, client_config, key, publisher
from rangeswarm.bundle import block_name, id_blocks
from rangeswarm.scenario import ScenarioError, load
from rangeswarm.wire import Delivery, Report, decode_delivery

log = logging.getLogger("agents")
LINGER = 10.0  # s to wait after the final report for the channel to retire its token


class ChannelGone(Exception):
    """The channel's liveliness token disappeared: the run is over for this agent."""


async def step_loop(state: AgentState, get: Callable[[], Awaitable[Delivery]],
                    send: Callable[[Report], None]) -> int:
    """Send the round-0 report, then one report per delivery; return rejected count."""
    ignored = 0
    send(state.report())
    while not state.done:
        d = await get()
        try:
            report = state.on_delivery(d)
        except ProtocolError as exc:
            ignored += 1
            log.warning("agent %d: ignored delivery: %s", state.agent, exc)
            continue
        send(report)
    return ignored


@dataclass
class Wiring:
    """How each agent of the process gets its deliveries and sends its reports."""

    get: dict[int, Callable[[], Awaitable[Delivery]]] = field(default_factory=dict)
    send: dict[int, Callable[[Report], None]] = field(default_factory=dict)
    declared: list[object] = field(default_factory=list)  # keep referenced
    splitters: list[Splitter] = field(default_factory=list)
    inboxes: dict[int, Inbox[Delivery]] = field(default_factory=dict)

    def rejected(self) -> list[tuple[str, int]]:
        """Malformed or dropped deliveries, per agent or (bundled) per id block."""
        out = [(f"agent {i}", inbox.rejected + inbox.dropped)
               for i, inbox in self.inboxes.items()]
        return out + [(f"agents {block_name(sp.first, sp.last)}",
                       sp.inbox.rejected + sp.inbox.dropped + sp.ignored)
                      for sp in self.splitters]


def wire_agents(session: zenoh.Session, run: str, ids: Sequence[int], n: int,
                express: bool, bundle: bool) -> Wiring:
    """Per-agent subscribers and publishers, or (``bundle``) one pair per id block."""
    loop, w = asyncio.get_running_loop(), Wiring()
    if not bundle:
        for i in ids:
            inbox = w.inboxes[i] = Inbox(loop, lambda b, _: decode_delivery(b, n), 64,
                                         f"agent {i}")
            pub = publisher(session, key(run, "report", i), express)
            w.declared += [session.declare_subscriber(key(run, "deliver", i),
                                                      inbox.handler()), pub]
            w.get[i] = inbox.get
            w.send[i] = lambda r, pub=pub: pub.put(r.to_wire())  # type: ignore[misc]
        return w
    for first, last in id_blocks(ids):
        sp = Splitter(loop, first, last, n)
        pub = publisher(session, key(run, "report", block_name(first, last)), express)
        w.declared += [session.declare_subscriber(key(run, "deliver", block_name(first, last)),
                                                  sp.inbox.handler()), pub]
        w.splitters.append(sp)
        outbox = Outbox(range(first, last + 1), pub.put)
        for i in range(first, last + 1):
            w.get[i] = sp.queues[i].get
            w.send[i] = outbox.put
    return w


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
                    resume: tuple[int, list[float]] | None = None,
                    bundle: bool = True) -> int:
    """Run one agent, or several (a sequence of ids) in this process; 0 when all are
    done, 3 when the channel went first. ``resume``: (step, true position) of a restart
    after a crash (one agent only). ``bundle``: several agents use the bundled wire."""
    ids = [agent] if isinstance(agent, int) else list(agent)
    scenario = load(scenario_path)
    for i in ids:
        if not 0 <= i < scenario.n:
            raise NoChannel(f"--id {i}: the scenario has agents 0..{scenario.n - 1}")
    if len(set(ids)) != len(ids):
        raise NoChannel(f"--id {' '.join(map(str, ids))}: ids must be distinct")
    if resume is not None and len(ids) != 1:
        raise NoChannel("--resume-step: a restart runs one agent")
    states = [AgentState(scenario, i) for i in ids]
    secrets = os.environ.pop("RANGESWARM_SECRET", None)  # set by the launcher (channel.procs)
    if secrets:
        parts = secrets.split(",")
        if len(parts) != len(ids):
            raise NoChannel("RANGESWARM_SECRET: expected one secret per agent id")
        for state, part in zip(states, parts, strict=True):
            state.secret = bytes.fromhex(part)
    if resume is not None:
        states[0].resume(resume[0], np.array(resume[1]))
    alive = Liveliness(asyncio.get_running_loop())
    with zenoh.open(client_config(connect, config_file=zenoh_config)) as session:
        if run is None:
            run = await discover_run(session, 60.0)
        channel_key = key(run, "alive", "channel")
        # keep every declaration referenced: a dropped token or subscriber is undeclared
        declared = [
            session.liveliness().declare_subscriber(channel_key, alive.callback, history=True)]
        w = wire_agents(session, run, ids, scenario.n, express, bundle and len(ids) > 1)
        tokens = [session.liveliness().declare_token(key(run, "ready", "agent", i))
                  for i in ids]
        gone = False
        try:
            async with asyncio.TaskGroup() as tg:
                watcher = tg.create_task(watch_channel(alive, channel_key))
                splitters = [tg.create_task(sp.run()) for sp in w.splitters]
                loops = [tg.create_task(step_loop(st, w.get[st.agent], w.send[st.agent]))
                         for st in states]
                await asyncio.gather(*loops)
                for task in splitters:
                    task.cancel()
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
        for who, bad in w.rejected():
            if bad:
                log.warning("%s: %d malformed or dropped deliveries ignored", who, bad)
        for i, steps in zip(ids, loops, strict=True):
            if steps.result():
                log.warning("agent %d: %d out-of-step deliveries ignored", i, steps.result())
        del declared, tokens, w
    return 0


def hex_pair(text: str) -> list[float]:
    """'X,Y' of float.hex() values (exact positions on the command line)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}")
    try:
        return [float.fromhex(x) for x in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents", description=__doc__)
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
    p.add_argument("--resume-step", type=int,
                   help="restart after a crash: resume at this step (set by the launcher)")
    p.add_argument("--resume-position", type=hex_pair, metavar="X,Y",
                   help="restart after a crash: true position (hex floats, exact)")
    args = p.parse_args(argv)
    resume = None
    if args.resume_step is not None:
        if args.resume_position is None:
            p.error("--resume-step needs --resume-position")
        resume = (args.resume_step, args.resume_position)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(name)s: %(message)s")

    who = " ".join(map(str, args.agent))
    return run_guarded(
        lambda: run_agent(args.connect, args.run, args.agent, args.scenario, args.express,
                          args.zenoh_config, resume, args.bundle),
        (ScenarioError, NoChannel, zenoh.ZError), f"agents: error: agent {who}")


if __name__ == "__main__":
    raise SystemExit(main())
