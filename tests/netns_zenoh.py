"""The two ends of the netns test: ``python tests/netns_zenoh.py router|client ENDPOINT [MS]``.

router: a Zenoh router session listening on ENDPOINT that answers every ``rsw/netns/ping``
with ``rsw/netns/pong`` (payload ``pong:<ping payload>``); prints ``ready`` and serves
until its stdin closes. client: a client session connected to ENDPOINT that pings until a
pong arrives (at most 20 s; MS: how long to wait for the router, default 10000),
prints the pong and the router ids it is connected to, exits 0
(1 if no pong came). Multicast scouting is off: the only way to the router is ENDPOINT.
"""

from __future__ import annotations

import json
import queue
import sys
import time

import zenoh


def config(mode: str, endpoint: str, wait_ms: int = 10_000) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router":
        cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("connect/timeout_ms", str(wait_ms))
        cfg.insert_json5("connect/retry", json.dumps({"period_init_ms": 50,
                                                       "period_max_ms": 500}))
    return cfg


def router(endpoint: str) -> int:
    with zenoh.open(config("router", endpoint)) as session:
        def answer(sample: zenoh.Sample) -> None:
            session.put("rsw/netns/pong", b"pong:" + sample.payload.to_bytes())

        sub = session.declare_subscriber("rsw/netns/ping", answer)
        try:
            print("ready", flush=True)
            sys.stdin.read()
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
    return 0


def client(endpoint: str, wait_ms: int) -> int:
    got: queue.Queue[bytes] = queue.Queue()
    with zenoh.open(config("client", endpoint, wait_ms)) as session:
        sub = session.declare_subscriber("rsw/netns/pong",
                                         lambda s: got.put(s.payload.to_bytes()))
        try:
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:
                session.put("rsw/netns/ping", b"hello across the veth")
                try:
                    pong = got.get(timeout=0.2)
                except queue.Empty:
                    continue
                routers = [str(z) for z in session.info.routers_zid()]
                print(json.dumps({"pong": pong.decode(), "routers": routers}), flush=True)
                return 0
        finally:
            sub.undeclare()  # type: ignore[no-untyped-call]
    return 1


if __name__ == "__main__":
    role, endpoint = sys.argv[1], sys.argv[2]
    wait = int(sys.argv[3]) if len(sys.argv) > 3 else 10_000
    raise SystemExit(router(endpoint) if role == "router" else client(endpoint, wait))
