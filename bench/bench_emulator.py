"""Emulator speed and memory, measured side by side in one run.

``python bench/bench_emulator.py [--agents 4 16 64] [--steps 1500 600 300] [--pings 2000]
[--compare-express] [--compare-security [--repeat R]]``

1. The Zenoh round-trip floor: this process opens a router session exactly like the
   channel (``channel.bridge.router_config``), a client process (``client_config``) echoes
   every message back; median of ``--pings`` round trips, raw callbacks and through the
   asyncio bridge (``channel.bridge.Inbox``) that the emulator uses.
2. Lockstep steps/s of ``channel.emulate`` with N agent processes (synchronous schedules,
   every agent transmits every step): median time between completed steps, startup
   excluded (the first 20 steps are dropped).
3. Memory of each agent process (RSS and USS, psutil) sampled mid-run.
4. The compute floor: the same protocol in one process without Zenoh (World + one
   AgentState per agent, every message through its wire encoding), median per step.
5. ``--compare-security``: every N with the defaults (credentials, allow-list, message
   tags) and with ``--insecure``, alternating, ``--repeat`` times, and the median ratio;
   and the CPU cost of one tag (seal and open a report and a delivery, rangeswarm.mac).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from agents.state import AgentState
from channel import emulate
from channel.bridge import Inbox, loopback, publisher, router_config
from channel.emulator import free_port
from channel.world import World
from rangeswarm.generate import random_scenario
from rangeswarm.mac import Keys
from rangeswarm.wire import decode_delivery, decode_report

ROOT = Path(__file__).resolve().parent.parent
ECHO = """
import sys, threading, zenoh
from channel.bridge import client_config, publisher
with zenoh.open(client_config(sys.argv[1])) as s:
    pub = publisher(s, "bench/pong")
    sub = s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
    token = s.liveliness().declare_token("bench/ready")
    sys.stdin.read()  # until the parent closes our stdin
"""


def ping_pong(pings: int) -> tuple[float, float]:
    """Median round trip (s): raw callback + threading.Event, and via the asyncio Inbox."""
    port = free_port()
    with zenoh.open(router_config(loopback(port))) as s:
        ready = threading.Event()
        lv = s.liveliness().declare_subscriber("bench/ready", lambda _: ready.set(),
                                               history=True)
        echo = subprocess.Popen([sys.executable, "-c", ECHO, f"tcp/127.0.0.1:{port}"],
                                stdin=subprocess.PIPE)
        try:
            if not ready.wait(30):
                raise RuntimeError("echo process not ready")
            pub = publisher(s, "bench/ping")
            got = threading.Event()
            sub = s.declare_subscriber("bench/pong", lambda _: got.set())
            raw = []
            for _ in range(pings):
                got.clear()
                t0 = time.perf_counter()
                pub.put(b"x" * 64)
                got.wait(5)
                raw.append(time.perf_counter() - t0)
            sub.undeclare()  # type: ignore[no-untyped-call]
            bridged = asyncio.run(_ping_async(s, pub, pings))
        finally:
            assert echo.stdin is not None
            echo.stdin.close()
            echo.wait(10)
        lv.undeclare()  # type: ignore[no-untyped-call]
    return statistics.median(raw[20:]), statistics.median(bridged[20:])


async def _ping_async(s: zenoh.Session, pub: zenoh.Publisher, pings: int) -> list[float]:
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
    scenario = random_scenario(n, seed=1, schedule="sync", steps=steps)
    world = World(scenario)
    agents = [AgentState(scenario, i) for i in range(n)]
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


def _cpu(p: psutil.Process) -> tuple[float, float]:
    """CPU seconds of the process: (its main thread, which runs asyncio (the channel: and
    its laws); all threads, i.e. plus Zenoh's rx/tx/runtime threads, where an agent's step
    runs)."""
    try:
        main = sum(t.user_time + t.system_time for t in p.threads() if t.id == p.pid)
        t = p.cpu_times()
    except psutil.Error:
        return 0.0, 0.0
    return float(main), float(t.user + t.system)


def _sum(pairs: list[tuple[float, float]]) -> tuple[float, float]:
    return sum(a for a, _ in pairs), sum(b for _, b in pairs)


Cpu = tuple[tuple[float, float], tuple[float, float]]  # (channel, all agents): (main, all)


def mac_cost(n: int, rounds: int = 20000) -> float:
    """Median CPU seconds to seal and open one report and one delivery of a team of n
    (synchronous: a delivery from every other agent), the tags' share of a step."""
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


def lockstep(n: int, steps: int, express: bool,
             secure: bool = True) -> tuple[float, float, float, float, Cpu]:
    """Median s per step, total s incl. startup, median agent RSS and USS (MB), and CPU
    seconds per step of the channel and of one agent (mean), each as (main thread, all
    threads), between steps 20 and K-1."""
    scenario = random_scenario(n, seed=1, schedule="sync", steps=steps)
    stamps: list[float] = []
    mem: list[tuple[float, float]] = []
    cpu: dict[int, Cpu] = {}  # done -> (channel, sum over agents)
    me = psutil.Process()

    def progress(done: int, total: int) -> None:
        stamps.append(time.perf_counter())
        if done in (20, total - 1):
            cpu[done] = (_cpu(me), _sum([_cpu(c) for c in me.children()]))
        if done == total // 2:
            for child in me.children():
                try:
                    info = child.memory_full_info()
                    mem.append((info.rss / 2**20, info.uss / 2**20))
                except psutil.Error:
                    pass

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        emulate(scenario, Path(tmp) / "run", progress=progress, express=express,
                auth=secure)
    total = time.perf_counter() - t0
    gaps = [b - a for a, b in itertools.pairwise(stamps[20:])]
    span = steps - 1 - 20
    (c0, a0), (c1, a1) = cpu[20], cpu[steps - 1]
    ch = ((c1[0] - c0[0]) / span, (c1[1] - c0[1]) / span)
    ag = ((a1[0] - a0[0]) / span / n, (a1[1] - a0[1]) / span / n)
    return (statistics.median(gaps), total, statistics.median(m[0] for m in mem),
            statistics.median(m[1] for m in mem), (ch, ag))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    p.add_argument("--steps", type=int, nargs="+", default=[1500, 600, 300])
    p.add_argument("--pings", type=int, default=2000)
    p.add_argument("--compare-express", action="store_true",
                   help="also run every N with express=False publications")
    p.add_argument("--compare-security", action="store_true",
                   help="also run every N with --insecure (alternating with the defaults)")
    p.add_argument("--repeat", type=int, default=1,
                   help="--compare-security: pairs of runs per N (median ratio)")
    args = p.parse_args()
    # child processes (agents, echo) import this checkout too
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    if len(args.steps) != len(args.agents):
        p.error("give one --steps value per --agents value")
    raw, bridged = ping_pong(args.pings)
    print(f"zenoh round trip through a Python router (median of {args.pings}): "
          f"raw {raw * 1e3:.3f} ms, via asyncio bridge {bridged * 1e3:.3f} ms")
    print(f"{'N':>4} {'express':>7} {'secure':>6} {'steps':>6} {'ms/step':>8} {'steps/s':>8} "
          f"{'step/rtt':>8} {'total s':>8} {'RSS MB':>7} {'USS MB':>7} {'chan us':>8} "
          f"{'(py)':>6} {'agent us':>8} {'(py)':>6} {'floor ms':>8}")
    security = (True, False) if args.compare_security else (True,)
    for n, steps in zip(args.agents, args.steps, strict=True):
        per: dict[tuple[bool, bool], list[float]] = {}
        for _, express, secure in itertools.product(
                range(args.repeat if args.compare_security else 1),
                (True, False) if args.compare_express else (True,), security):
            step, total, rss, uss, (ch, ag) = lockstep(n, steps, express, secure)
            per.setdefault((express, secure), []).append(step)
            floor = compute_floor(n, min(steps, 300))
            print(f"{n:>4} {'yes' if express else 'no':>7} {'yes' if secure else 'no':>6} "
                  f"{steps:>6} {step * 1e3:>8.3f} {1 / step:>8.1f} {step / raw:>8.2f} "
                  f"{total:>8.1f} {rss:>7.1f} {uss:>7.1f} {ch[1] * 1e6:>8.0f} "
                  f"{ch[0] * 1e6:>6.0f} {ag[1] * 1e6:>8.0f} {ag[0] * 1e6:>6.0f} "
                  f"{floor * 1e3:>8.3f}", flush=True)
        if args.compare_security:
            on, off = statistics.median(per[True, True]), statistics.median(per[True, False])
            print(f"N = {n}: median ms/step secure {on * 1e3:.3f}, insecure {off * 1e3:.3f}, "
                  f"ratio {on / off:.3f}; tags (seal + open of a report and a delivery) "
                  f"{mac_cost(n) * 1e6:.2f} us of CPU per agent and step", flush=True)
    print("step/rtt: median lockstep step over the raw round-trip median (target <= 2 at "
          "N = 4); targets: >= 100 steps/s at N = 64, RSS <= 60 MB per agent.\n"
          "chan us / agent us: CPU time per step of the channel process and of one agent, all "
          "threads; (py): of its main thread alone (the channel: Python, asyncio, the laws; "
          "an agent runs its step on the Zenoh thread that brings the delivery, so its main "
          "thread only waits), the rest being Zenoh's own threads.\n"
          "floor ms: the same protocol computed in one process without Zenoh (per step).")


if __name__ == "__main__":
    main()
