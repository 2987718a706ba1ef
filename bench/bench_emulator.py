"""Emulator speed and memory beside its floors, measured side by side in one run.

``python bench/bench_emulator.py [--agents 4 16 64] [--steps 1000 400 200] [--pings 2000]
[--ping-gap 0.002] [--repeats 3] [--base PYTHON] [--per-process 1 8] [--no-record]
[--compare-express] [--compare-runtime] [--compare-security] [--compare-record] [--floor]``

1. Floors (this checkout): the Zenoh round trip through a Python router opened exactly
   like the channel's (``rangeswarm.net.bridge.router_config``) to a bare echo client process
   (``client_config``; receive, a one-line callback, publish), median of ``--pings``, raw
   and through the asyncio bridge (``rangeswarm.net.bridge.Inbox``); and the echo client's CPU
   per message (all its threads, psutil) over pings ``--ping-gap`` apart (at a lockstep
   step's pace Zenoh's threads park between messages, which costs several times the CPU
   of back-to-back pings), with Zenoh's default runtime and with the agents'
   (``rangeswarm.net.runtime.ONE_WORKER``). Measured once per round of runs (below), medians.
2. Lockstep runs of ``channel.emulate`` (synchronous schedules, everyone transmits every
   step, recording on as ``swarm run`` does unless ``--no-record``), each in a fresh
   worker process: median time between completed steps (the first 20 dropped), CPU per
   step of one agent process (mean, all threads), of the channel (main thread and all)
   and of the recorder, agent RSS/USS. ``--base PYTHON``: an interpreter whose
   ``rangeswarm`` is another checkout (docs/emulator.md, "Performance"); every N then
   runs ``--repeats`` times on each side, alternating which goes first, and the table
   gives medians per side (without ``--base``: of ``--repeats`` runs of this checkout).
   Ratios: ``step/rtt`` (step over the raw round trip),
   ``ag/echo`` (agent CPU per step over the echo's CPU per message, Zenoh's default
   runtime) and ``ag/echo1`` (over the echo on the agents' one-worker runtime). One row
   per N, agents per process (``--per-process``), variant and side; the variants are the
   defaults and, with ``--compare-express``, express off, with ``--compare-runtime`` the
   agents on Zenoh's default runtime, with ``--compare-security`` ``--insecure`` (no
   credentials, access control or message tags; the tags' own CPU cost per agent and step
   is printed too), with ``--compare-record`` without the recorder: another comparison
   is one more entry (name, keyword arguments of ``emulate``, ``env`` for the children's
   environment, ``record``) in ``main``'s ``variants``.
3. ``--floor``: the same protocol in one process without Zenoh (World + one agent state
   per agent, every message through its wire encoding), median per step.
The load averages (1 min) before and after every run are printed: the machine is shared.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh

HERE = Path(__file__).resolve()
ECHO = """
import sys, threading, zenoh
from rangeswarm.net.bridge import client_config, publisher
with zenoh.open(client_config(sys.argv[1])) as s:
    pub = publisher(s, "bench/pong")
    sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
    token = s.liveliness().declare_token("bench/ready")
    sys.stdin.read()  # until the parent closes our stdin
"""
Figures = dict[str, Any]


def _cpu_all(p: psutil.Process) -> float:
    t = p.cpu_times()
    return float(t.user + t.system)


def echo_floor(pings: int, runtime: str | None, gap: float) -> Figures:
    """Round trips to an echo client (``runtime``: its ZENOH_RUNTIME, None: Zenoh's
    default): medians of ``pings`` back to back, raw and via the asyncio bridge (s); and
    the echo's CPU per message over ``pings // 2`` more, ``gap`` seconds apart."""
    from rangeswarm.channel.emulator import free_port
    from rangeswarm.net.bridge import loopback, publisher, router_config

    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if runtime:
        env["ZENOH_RUNTIME"] = runtime
    with zenoh.open(router_config(loopback(port))) as s:
        ready = threading.Event()
        lv = s.liveliness().declare_subscriber("bench/ready", lambda _: ready.set(),
                                               history=True)
        echo = subprocess.Popen([sys.executable, "-c", ECHO, f"tcp/127.0.0.1:{port}"],
                                stdin=subprocess.PIPE, env=env)
        try:
            if not ready.wait(30):
                raise RuntimeError("echo process not ready")
            pub = publisher(s, "bench/ping")
            got = threading.Event()
            sub = s.declare_subscriber("bench/pong", lambda _: got.set())
            proc = psutil.Process(echo.pid)

            def ping() -> float:
                got.clear()
                t0 = time.perf_counter()
                pub.put(b"x" * 64)
                got.wait(5)
                return time.perf_counter() - t0

            raw = [ping() for _ in range(pings)]
            # CPU per message at a lockstep pace: Zenoh's threads park between messages
            cpu0 = _cpu_all(proc)
            for _ in range(pings // 2):
                ping()
                time.sleep(gap)
            cpu = (_cpu_all(proc) - cpu0) / (pings // 2)
            sub.undeclare()  # type: ignore[no-untyped-call]
            bridged = asyncio.run(_ping_async(s, pub, pings))
        finally:
            assert echo.stdin is not None
            echo.stdin.close()
            echo.wait(10)
        lv.undeclare()  # type: ignore[no-untyped-call]
    return {"raw": statistics.median(raw[20:]), "bridged": statistics.median(bridged[20:]),
            "cpu": cpu}


async def _ping_async(s: zenoh.Session, pub: zenoh.Publisher, pings: int) -> list[float]:
    from rangeswarm.net.bridge import Inbox

    inbox: Inbox[bytes] = Inbox(asyncio.get_running_loop(), lambda b, _: bytes(b), 16, "bench")
    sub = s.declare_subscriber("bench/pong", inbox.callback)
    out = []
    for _ in range(pings):
        t0 = time.perf_counter()
        pub.put(b"x" * 64)
        await inbox.get()
        out.append(time.perf_counter() - t0)
    sub.undeclare()  # type: ignore[no-untyped-call]
    return out


def compute_floor(n: int, steps: int) -> float:
    """Median seconds per step of the protocol run in-process (no Zenoh, no asyncio)."""
    from rangeswarm.agents.state import make_state
    from rangeswarm.engine.world import World
    from rangeswarm.study.generate import random_scenario
    from rangeswarm.wire.messages import decode_delivery, decode_report

    scenario = random_scenario(n, seed=1, schedule="sync", steps=steps)
    world = World(scenario)
    agents = [make_state(scenario, i) for i in range(n)]
    reports = [decode_report(a.report().to_wire(), n) for a in agents]
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        air = world.transmit(np.array([r.sends for r in reports]),
                             np.array([r.range or 0.0 for r in reports]),
                             np.array([r.next_k for r in reports]))
        reports = [decode_report(a.on_delivery(decode_delivery(w, n)).to_wire(), n)
                   for a, w in zip(agents, air.wire(), strict=True)]
        world.advance(np.array([r.control for r in reports]))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def mac_cost(n: int, rounds: int = 20000) -> float:
    """Median CPU seconds to seal and open one report and one delivery of a team of n
    (synchronous: a delivery from every other agent): the tags' share of an agent's step."""
    from rangeswarm.agents.state import AgentState
    from rangeswarm.engine.world import World
    from rangeswarm.study.generate import random_scenario
    from rangeswarm.wire.mac import Keys

    scenario = random_scenario(n, seed=1, schedule="sync", steps=2)
    world, agent = World(scenario), AgentState(scenario, 0)
    report = agent.report().to_wire()
    air = world.transmit(np.ones(n, dtype=np.bool_), np.full(n, 1e3),
                         np.full(n, 1, dtype=np.int64))
    delivery = air.wire()[0]
    keys = Keys.generate()
    seal_r, seal_d = keys.mac("0", "swarm/r/report/0"), keys.mac("0", "swarm/r/deliver/0")
    times = []
    for _ in range(rounds // 100):
        t0 = time.process_time()
        for _ in range(100):
            seal_r.open(seal_r.seal(report))
            seal_d.open(seal_d.seal(delivery))
        times.append((time.process_time() - t0) / 100)
    return statistics.median(times)


def _cpu(p: psutil.Process) -> tuple[float, float]:
    """CPU seconds of a process: (its main thread, all threads)."""
    try:
        main = sum(t.user_time + t.system_time for t in p.threads() if t.id == p.pid)
        return float(main), _cpu_all(p)
    except psutil.Error:
        return 0.0, 0.0


def _role(p: psutil.Process) -> str:
    try:
        cmd = p.cmdline()
    except psutil.Error:
        return "gone"
    if {"rangeswarm.agents", "agents"} & set(cmd):  # a --base checkout may predate the
        return "agent"  # packages' move under rangeswarm
    return "recorder" if {"rangeswarm.viz", "viz"} & set(cmd) else "other"


def lockstep(n: int, steps: int, record: bool, per_process: int,
             options: dict[str, Any]) -> Figures:
    """One emulator run (in this process: a worker); figures as a dict (module docstring).
    ``options``: more keyword arguments of ``emulate`` (a variant's)."""
    try:
        from rangeswarm.channel import emulate
    except ImportError:  # a --base checkout from before the packages moved under rangeswarm
        from channel import emulate
    try:
        from rangeswarm.study.generate import random_scenario
    except ImportError:  # a --base checkout from before the core's parts
        from rangeswarm.generate import random_scenario  # type: ignore[no-redef,import-not-found]

    options = dict(options)
    os.environ.update(options.pop("env", {}))  # the children's environment
    record = options.pop("record", record)  # a variant may turn the recorder off
    scenario = random_scenario(n, seed=1, schedule="sync", steps=steps)
    stamps: list[float] = []
    mem: list[tuple[float, float]] = []
    cpu: dict[int, dict[str, tuple[float, float]]] = {}  # step -> role -> (main, all)
    me = psutil.Process()

    def sample() -> dict[str, tuple[float, float]]:
        out = {"channel": _cpu(me)}
        for child in me.children():
            role = _role(child)
            m, a = out.get(role, (0.0, 0.0))
            cm, ca = _cpu(child)
            out[role] = (m + cm, a + ca)
        return out

    def progress(done: int, total: int) -> None:
        stamps.append(time.perf_counter())
        if done in (20, total - 1):
            cpu[done] = sample()
        if done == total // 2:
            for child in me.children():
                if _role(child) == "agent":
                    info = child.memory_full_info()
                    mem.append((info.rss / 2**20, info.uss / 2**20))

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        emulate(scenario, out, progress=progress, agents_per_process=per_process,
                observer=["--record", str(out / "session.rrd")] if record else None,
                **options)
    span = steps - 1 - 20
    first, last = cpu[20], cpu[steps - 1]

    def per_step(role: str, which: int, per: int = 1) -> float:
        a, b = first.get(role, (0.0, 0.0)), last.get(role, (0.0, 0.0))
        return (b[which] - a[which]) / span / per

    gaps = [b - a for a, b in itertools.pairwise(stamps[20:])]
    return {"step": statistics.median(gaps), "agent": per_step("agent", 1, n),
            "chan_py": per_step("channel", 0), "chan": per_step("channel", 1),
            "rec": per_step("recorder", 1), "rss": statistics.median(m[0] for m in mem),
            "uss": statistics.median(m[1] for m in mem),
            "load": (load, os.getloadavg()[0])}


def run_worker(python: str, n: int, steps: int, record: bool, per_process: int,
               options: dict[str, Any]) -> Figures:
    """``lockstep`` in a fresh process of ``python`` (whose rangeswarm is its checkout's)."""
    cmd = [python, str(HERE), "--worker", str(n), str(steps), str(per_process),
           json.dumps(options), "--record" if record else "--no-record"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd="/", check=False)
    if out.returncode:
        raise RuntimeError(f"worker {cmd} failed:\n{out.stderr[-2000:]}")
    result: Figures = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _med(runs: list[Figures], key: str) -> float:
    return float(statistics.median(r[key] for r in runs))


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


Key = tuple[int, int, str, str]  # N, agents per process, variant, side


def table(results: dict[Key, list[Figures]], floors: dict[str, list[Figures]],
          sides: list[str]) -> None:
    rtt, echo = _med(floors["default"], "raw"), _med(floors["default"], "cpu")
    echo1 = _med(floors["agent"], "cpu")
    print(f"{'N':>4} {'M':>3} {'variant':>10} {'side':>5} {'runs':>4} {'ms/step':>8} "
          f"{'steps/s':>8} {'step/rtt':>8} {'agent us':>8} {'ag/echo':>7} {'ag/echo1':>8} "
          f"{'chan us':>8} {'(py)':>6} {'rec us':>7} {'RSS MB':>7} {'USS MB':>7} {'load':>11}")
    for (n, m, variant, side), runs in results.items():
        step, agent = _med(runs, "step"), _med(runs, "agent")
        loads = [x for r in runs for x in r["load"]]
        print(f"{n:>4} {m:>3} {variant:>10} {side:>5} {len(runs):>4} {step * 1e3:>8.3f} "
              f"{1 / step:>8.1f} {step / rtt:>8.2f} {agent * 1e6:>8.0f} "
              f"{_ratio(agent, echo):>7.2f} {_ratio(agent, echo1):>8.2f} "
              f"{_med(runs, 'chan') * 1e6:>8.0f} {_med(runs, 'chan_py') * 1e6:>6.0f} "
              f"{_med(runs, 'rec') * 1e6:>7.0f} {_med(runs, 'rss'):>7.1f} "
              f"{_med(runs, 'uss'):>7.1f} {min(loads):>5.1f}-{max(loads):<5.1f}", flush=True)
    if len(sides) == 2:
        for (n, m, variant, side), runs in results.items():
            if side == sides[1]:
                base = results[(n, m, variant, sides[0])]
                print(f"N = {n:>3}, M = {m:>2}, {variant}: {sides[1]} / {sides[0]}: step "
                      f"{_med(runs, 'step') / _med(base, 'step'):.2f}x, agent CPU "
                      f"{_med(runs, 'agent') / _med(base, 'agent'):.2f}x, channel CPU "
                      f"{_med(runs, 'chan') / _med(base, 'chan'):.2f}x")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    p.add_argument("--steps", type=int, nargs="+", default=[1000, 400, 200])
    p.add_argument("--pings", type=int, default=2000)
    p.add_argument("--ping-gap", type=float, default=0.002, metavar="S",
                   help="pause between the pings that measure the echo's CPU (a step's pace)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--base", metavar="PYTHON",
                   help="also run every N with this interpreter (another checkout)")
    p.add_argument("--record", action=argparse.BooleanOptionalAction, default=True,
                   help="record session.rrd as swarm run does (default on)")
    p.add_argument("--compare-express", action="store_true",
                   help="also run every N with express=False publications")
    p.add_argument("--compare-runtime", action="store_true",
                   help="also run every N with the agents on Zenoh's default runtime")
    p.add_argument("--compare-security", action="store_true",
                   help="also run every N with --insecure (no credentials, ACL or tags)")
    p.add_argument("--compare-record", action="store_true",
                   help="also run every N without the recorder (what recording costs)")
    p.add_argument("--floor", action="store_true", help="also the in-process compute floor")
    p.add_argument("--per-process", type=int, nargs="+", default=[1], metavar="M",
                   help="agents per process (swarm run --agents-per-process), one row each")
    p.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        n, steps, per_process, options = args.worker
        print(json.dumps(lockstep(int(n), int(steps), args.record, int(per_process),
                                  json.loads(options))))
        return
    if len(args.steps) != len(args.agents):
        p.error("give one --steps value per --agents value")
    from rangeswarm.net.runtime import ONE_WORKER

    print(f"load average {os.getloadavg()[0]:.1f} at start; {os.cpu_count()} cores")
    # variants: (name, more keyword arguments of emulate), each a row on both sides
    variants: list[tuple[str, dict[str, Any]]] = [("default", {})]
    if args.compare_express:
        variants.append(("no-express", {"express": False}))
    if args.compare_runtime:  # agents on Zenoh's default runtime (a base checkout ignores it)
        variants.append(("zenoh-rt", {"env": {"RANGESWARM_AGENT_ZENOH_RUNTIME": ""}}))
    if args.compare_security:
        variants.append(("insecure", {"auth": False}))
    if args.compare_record:
        variants.append(("no-record", {"record": False}))
    sides = [("base", args.base)] if args.base else []
    sides.append(("new", sys.executable))
    names = [s for s, _ in sides]
    repeats = args.repeats
    runtimes = {"default": None, "agent": ONE_WORKER}
    floors: dict[str, list[Figures]] = {}
    results: dict[Key, list[Figures]] = {}
    for r in range(repeats):  # floors first in each round, then every run, sides alternating
        for name in sorted(runtimes, reverse=r % 2 == 1):
            floors.setdefault(name, []).append(
                echo_floor(args.pings, runtimes[name], args.ping_gap))
        order = sides if r % 2 == 0 else sides[::-1]
        for (n, steps), m, (variant, options) in itertools.product(
                zip(args.agents, args.steps, strict=True), args.per_process, variants):
            for side, python in order:
                results.setdefault((n, m, variant, side), []).append(
                    run_worker(python, n, steps, args.record, m, options))
    for name, fs in floors.items():
        print(f"echo client ({name} Zenoh runtime, medians of {len(fs)}): round trip raw "
              f"{_med(fs, 'raw') * 1e3:.3f} ms, via asyncio bridge "
              f"{_med(fs, 'bridged') * 1e3:.3f} ms; echo CPU {_med(fs, 'cpu') * 1e6:.0f} us "
              f"per message ({args.pings // 2} pings {args.ping_gap * 1e3:g} ms apart)")
    ordered = {key: results[key] for key in sorted(  # N, M, variant, side
        results, key=lambda t: (t[0], t[1], [v for v, _ in variants].index(t[2]),
                                names.index(t[3])))}
    table(ordered, floors, names)
    print("step/rtt: lockstep step over the raw round trip (default runtime echo). agent us: "
         "CPU per step of one agent process, all threads; ag/echo, ag/echo1: over the echo "
         "client's CPU per message with Zenoh's default runtime / the agents' one worker. "
         "chan us (py): the channel's CPU per step, all threads (main thread). rec us: the "
         "recorder's. Medians of the runs; load: 1-min load averages around them.")
    if args.compare_security:
        for n in args.agents:
            print(f"tags N = {n}: seal + open of a report and a delivery "
                  f"{mac_cost(n) * 1e6:.2f} us of CPU per agent and step")
    if args.floor:
        for n, steps in zip(args.agents, args.steps, strict=True):
            print(f"compute floor N = {n}: {compute_floor(n, min(steps, 300)) * 1e3:.3f} ms "
                  "per step (one process, no Zenoh)")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
