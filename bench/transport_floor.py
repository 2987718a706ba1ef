"""The transport's floor under the real-time clock: Zenoh alone, with the project's configs.

``python bench/transport_floor.py [--agents 8] [--rate 1264] [--fan 1.75] [--seconds 5]
[--wakes 1] [--asyncio]``

N client processes (``rangeswarm.net.bridge.client_config``, the agents' one-worker runtime,
``rangeswarm.net.runtime.apply``) each publish an 80-byte report at ``rate / N`` per
second on a plain sleep loop (express, as the agents' reports; ``--wakes 2``: the loop
also wakes once more, half a period later, as an agent does to act; ``--asyncio``: each
wake-up is an asyncio timer's callback, as an agent's are); a router session opened
like the channel's (``router_config``) answers every report, in the subscriber callback,
with ``fan`` puts (on average; the real-time channel's deliveries and acks per report) to
clients drawn at random, whose callbacks only count. No codec, no tags, no law (and no
event loop without ``--asyncio``): what one report costs the machine at the least with
one Zenoh session per agent and one put per receiver. Prints the router's and the
clients' CPU per report (all threads, over a window that opens once every client has
reported) and the one-way latency p50/p99 of the reports in it.
``bench/realtime_capacity.py --floor`` prints it beside the real-time knee.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import struct
import subprocess
import sys
import threading
import time
from typing import Any

WARMUP = 1.0  # s after every client's first report before the window opens
LIMIT = 600.0  # s a client publishes at most (the router stops it)


def _cpu(pid: int) -> float:
    """CPU seconds of every thread of ``pid`` (user + system)."""
    total = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def floor(n: int, rate: float, fan: float, seconds: float, wakes: int = 1,
          loop: bool = False) -> dict[str, Any]:
    """One run: the router here, ``n`` client processes; figures per report over a window
    of ``seconds`` that opens WARMUP s after every client's first report."""
    import zenoh

    from rangeswarm.channel.launch import free_port
    from rangeswarm.net.bridge import loopback, publisher, router_config

    endpoint = loopback(free_port())
    got, lags, seen = [0], [], set()
    draw = random.Random(1)
    lock = threading.Lock()
    with zenoh.open(router_config(endpoint)) as session:
        pubs = [publisher(session, f"floor/d/{i}") for i in range(n)]
        stop = publisher(session, "floor/stop")

        def answer(sample: zenoh.Sample) -> None:
            body = sample.payload.to_bytes()
            sent, i = struct.unpack("dI", body[:12])
            with lock:
                lags.append(time.time() - sent)
                got[0] += 1
                seen.add(i)
                count = int(fan) + (draw.random() < fan - int(fan))
                to = draw.sample(range(n), min(n, count))
            for j in to:
                pubs[j].put(body)

        sub = session.declare_subscriber(  # noqa: F841  (kept declared)
            "floor/r/*", zenoh.handlers.Callback(answer, indirect=False))
        clients = [subprocess.Popen([sys.executable, __file__, "--client", endpoint, str(i),
                                     str(rate / n), str(wakes), str(int(loop))])
                   for i in range(n)]
        try:
            deadline = time.time() + 300.0  # start-up: n interpreters importing Zenoh
            while len(seen) < n and time.time() < deadline:
                time.sleep(0.1)
            if len(seen) < n:
                raise RuntimeError(f"only {len(seen)} of {n} clients reported")
            time.sleep(WARMUP)
            with lock:
                first = len(lags)
            c0, a0, g0, t0 = _cpu(os.getpid()), sum(_cpu(c.pid) for c in clients), got[0], \
                time.time()
            time.sleep(seconds)
            c1, a1, g1, t1 = _cpu(os.getpid()), sum(_cpu(c.pid) for c in clients), got[0], \
                time.time()
            with lock:
                window = sorted(lags[first:]) or [float("nan")]
        finally:
            stop.put(b"stop")
            for c in clients:
                try:
                    c.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    c.kill()
    reports = max(1, g1 - g0)
    return {"n": n, "rate": rate, "fan": fan, "wakes": wakes, "loop": loop,
            "got": reports / (t1 - t0),
            "router_us": 1e6 * (c1 - c0) / reports, "clients_us": 1e6 * (a1 - a0) / reports,
            "lat50_ms": 1e3 * statistics.median(window),
            "lat99_ms": 1e3 * window[int(0.99 * (len(window) - 1))]}


def client(endpoint: str, i: int, rate: float, wakes: int, loop: bool) -> None:
    """One client: publish at ``rate`` until the router's stop (at most LIMIT s), waking
    ``wakes`` times a period (the first publishes; ``loop``: on asyncio timers), count
    what comes back."""
    from rangeswarm.net import runtime

    runtime.apply()  # the agents' one-worker runtime, before Zenoh starts
    import zenoh

    from rangeswarm.net.bridge import client_config, publisher

    heard, stop = [0], threading.Event()

    def count(_: zenoh.Sample) -> None:
        heard[0] += 1

    with zenoh.open(client_config(endpoint)) as session:
        subs = [session.declare_subscriber(  # noqa: F841
            f"floor/d/{i}", zenoh.handlers.Callback(count, indirect=False)),
            session.declare_subscriber("floor/stop", lambda _: stop.set())]
        pub = publisher(session, f"floor/r/{i}")
        period, due, end = 1.0 / rate, time.time(), time.time() + LIMIT
        if loop:
            asyncio.run(_ticks(pub, i, period, wakes, stop, end))
            return
        while not stop.is_set() and due < end:
            due += period
            for w in range(wakes):
                if (wait := due + w * period / wakes - time.time()) > 0:
                    time.sleep(wait)
                if w == 0:
                    pub.put(struct.pack("dI", time.time(), i) + b"x" * 68)


async def _ticks(pub: Any, i: int, period: float, wakes: int, stop: threading.Event,
                 end: float) -> None:
    """The client's loop on asyncio timers instead of sleeps: one ``call_later`` per
    wake-up, as a real-time agent's tick and act are (agents.realtime.tick_loop)."""
    loop = asyncio.get_running_loop()
    done: asyncio.Future[None] = loop.create_future()
    due = [time.time()]

    def wake(w: int) -> None:
        if stop.is_set() or due[0] > end:
            done.set_result(None)
            return
        if w == 0:
            pub.put(struct.pack("dI", time.time(), i) + b"x" * 68)
        nxt = (w + 1) % wakes
        if nxt == 0:
            due[0] += period
        when = due[0] + nxt * period / wakes
        loop.call_later(max(0.0, when - time.time()), wake, nxt)

    due[0] += period
    loop.call_later(max(0.0, due[0] - time.time()), wake, 0)
    await done


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=8)
    p.add_argument("--rate", type=float, default=1264.0, help="reports/s, all clients")
    p.add_argument("--fan", type=float, default=1.75, help="puts per report (mean)")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--wakes", type=int, default=1,
                   help="wake-ups per client and period (a real-time agent has two)")
    p.add_argument("--asyncio", action="store_true",
                   help="the clients wake on asyncio timers (as the agents) instead of sleeps")
    p.add_argument("--client", nargs=5, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.client:
        endpoint, i, rate, wakes, loop = a.client
        client(endpoint, int(i), float(rate), int(wakes), loop == "1")
        return
    print(json.dumps(floor(a.agents, a.rate, a.fan, a.seconds, a.wakes, a.asyncio)))


if __name__ == "__main__":
    main()
