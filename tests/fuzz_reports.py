"""A hostile client (run as its own process by tests/test_hostile.py): floods the report
keys of run RUN on router EP with random bytes and well-formed but wrong reports (wrong
secret, wrong step, other agents' ids or keys, NaN, huge moves, ids out of range) until
the channel's liveliness token goes or DURATION seconds pass.

    python tests/fuzz_reports.py EP RUN N SEED DURATION
"""

from __future__ import annotations

import os
import sys
import time

import msgpack
import numpy as np
import zenoh

from channel.bridge import client_config, key, publisher
from rangeswarm.wire import Report


def payloads(rng: np.random.Generator, n: int) -> list[tuple[int | str, bytes]]:
    """One burst of (key suffix, payload)."""
    i, j = int(rng.integers(n)), int(rng.integers(n))
    k = int(rng.integers(0, 50))
    pos, u = rng.normal(size=2), rng.normal(size=2) * 0.1
    wrong = os.urandom(16)
    return [
        (i, os.urandom(int(rng.integers(0, 64)))),  # garbage
        (i, msgpack.packb([1, 2, 3])),  # garbage: not a map
        (i, msgpack.packb({"t": "report", "i": "zero", "k": k, "r": [0.0, 0.0]})),  # type
        (i, msgpack.packb({"t": "report", "i": i, "k": k, "r": "here"})),  # wrong type
        (i, Report(i, k, (float("nan"), 0.0), u, secret=wrong).to_wire()),  # non-finite
        (i, Report(i, k, pos, (float("inf"), 0.0), secret=wrong).to_wire()),  # non-finite
        (i, msgpack.packb({"t": "report", "i": n + 3, "k": k, "r": [0.0, 0.0]})),  # bad id
        (n + 7, Report(i, k, pos, u).to_wire()),  # bad id: no such key
        (i, Report(j if j != i else (i + 1) % n, k, pos, u).to_wire()),  # another's id
        (i, Report(i, k, pos, u, 1.0, k + 1, secret=wrong).to_wire()),  # wrong secret
        (i, Report(i, k + 1000, pos, u, secret=wrong).to_wire()),  # wrong step too
        (i, Report(i, k, pos, (1e6, -3.0), secret=wrong).to_wire()),  # huge move
    ]


def main(ep: str, run: str, n: int, seed: int, duration: float) -> int:
    rng = np.random.default_rng(seed)
    sent = 0
    with zenoh.open(client_config(ep)) as session:
        pubs = {}
        channel_gone = []
        sub = session.liveliness().declare_subscriber(
            key(run, "alive", "channel"),
            lambda s: channel_gone.append(1) if s.kind == zenoh.SampleKind.DELETE else None,
            history=True)
        deadline = time.monotonic() + duration
        while time.monotonic() < deadline and not channel_gone:
            for suffix, payload in payloads(rng, n):
                if suffix not in pubs:
                    pubs[suffix] = publisher(session, key(run, "report", suffix))
                pubs[suffix].put(payload)
                sent += 1
            time.sleep(0.002)
        sub.undeclare()
        for p in pubs.values():
            p.undeclare()
    print(sent, flush=True)
    return 0


if __name__ == "__main__":
    ep, run, n, seed, duration = sys.argv[1:]
    raise SystemExit(main(ep, run, int(n), int(seed), float(duration)))
