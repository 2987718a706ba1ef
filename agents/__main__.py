"""Agent processes: ``python -m agents --connect EP --scenario FILE --id N [N ...]
[--run RUN] [--zenoh-config CFG]`` (the command-line contract of docs/deploy.md).

A thin shell around ``AgentState``: a Zenoh client session, and under one asyncio
TaskGroup one step loop per agent id (delivery in, law, report out) and a watch on the
channel's liveliness (the agents leave when the channel goes). Several ids pack that many
independent agents into one process: each has its own state, schedule, held messages,
subscriber, publisher, ready token and task; they share only the session.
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
from collections.abc import Sequence

import numpy as np
import zenoh

from agents.guard import run_guarded
from agents.state import AgentState, ProtocolError
from channel.bridge import Inbox, Liveliness, client_config, key, publisher
from rangeswarm.scenario import ScenarioError, load
from rangeswarm.wire import Delivery, decode_delivery

log = logging.getLogger("agents")
LINGER = 10.0  # s to wait after the final report for the channel to retire its token


class ChannelGone(Exception):
    """The channel's liveliness token disappeared: the run is over for this agent."""


async def step_loop(state: AgentState, inbox: Inbox[Delivery], pub: zenoh.Publisher) -> int:
    """Publish the round-0 report, then one report per delivery; return rejected count."""
    ignored = 0
    pub.put(state.report().to_wire())
    while not state.done:
        d = await inbox.get()
        try:
            report = state.on_delivery(d)
        except ProtocolError as exc:
            ignored += 1
            log.warning("agent %d: ignored delivery: %s", state.agent, exc)
            continue
        pub.put(report.to_wire())
    return ignored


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
                    resume: tuple[int, list[float]] | None = None) -> int:
    """Run one agent, or several (a sequence of ids) in this process; 0 when all are
    done, 3 when the channel went first. ``resume``: (step, true position) of a restart
    after a crash (one agent only)."""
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
    loop = asyncio.get_running_loop()
    inboxes: list[Inbox[Delivery]] = [
        Inbox(loop, lambda b, _: decode_delivery(b, scenario.n), 64, f"agent {i}")
        for i in ids]
    alive = Liveliness(loop)
    with zenoh.open(client_config(connect, config_file=zenoh_config)) as session:
        if run is None:
            run = await discover_run(session, 60.0)
        channel_key = key(run, "alive", "channel")
        # keep every declaration referenced: a dropped token or subscriber is undeclared
        declared = [
            session.liveliness().declare_subscriber(channel_key, alive.callback, history=True),
            *(session.declare_subscriber(key(run, "deliver", i), inbox.handler())
              for i, inbox in zip(ids, inboxes, strict=True)),
        ]
        pubs = [publisher(session, key(run, "report", i), express) for i in ids]
        tokens = [session.liveliness().declare_token(key(run, "ready", "agent", i))
                  for i in ids]
        gone = False
        try:
            async with asyncio.TaskGroup() as tg:
                watcher = tg.create_task(watch_channel(alive, channel_key))
                loops = [tg.create_task(step_loop(st, inbox, pub))
                         for st, inbox, pub in zip(states, inboxes, pubs, strict=True)]
                await asyncio.gather(*loops)
                # Linger until the channel retires its token, which it does once it holds
                # every final report: closing the session at once could lose the last one.
                await asyncio.wait({watcher}, timeout=LINGER)
                watcher.cancel()
        except* ChannelGone:
            gone = True
        if gone and not all(st.done for st in states):
            log.warning("agents %s: channel gone at step %d", ids, min(st.k for st in states))
            return 3
        for i, inbox, steps in zip(ids, inboxes, loops, strict=True):
            bad = inbox.rejected + steps.result()
            if bad:
                log.warning("agent %d: %d malformed or out-of-step deliveries ignored", i, bad)
        del declared, tokens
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
                          args.zenoh_config, resume),
        (ScenarioError, NoChannel, zenoh.ZError), f"agents: error: agent {who}")


if __name__ == "__main__":
    raise SystemExit(main())
