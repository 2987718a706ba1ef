"""A hostile client (run as its own process by tests/test_hostile.py): floods the report
keys of run RUN on router EP with random bytes and well-formed but wrong reports (wrong
step, other agents' ids or keys, NaN, huge moves, ids out of range; none carries a tag)
until
the channel's liveliness token goes or DURATION seconds pass. With BLOCK > 1 it also sends
bad bundles (rangeswarm.wire.bundle) on the keys of the id blocks 0..BLOCK-1, BLOCK..2 BLOCK-1...

    python tests/fuzz_reports.py EP RUN N SEED DURATION [BLOCK]
"""

from __future__ import annotations

import os
import sys
import time

import msgpack
import numpy as np
import zenoh

from rangeswarm.net.bridge import client_config, publisher
from rangeswarm.net.keys import key
from rangeswarm.wire.bundle import ReportBundle, block_name
from rangeswarm.wire.messages import Report


def payloads(rng: np.random.Generator, n: int) -> list[tuple[int | str, bytes]]:
    """One burst of (key suffix, payload)."""
    i, j = int(rng.integers(n)), int(rng.integers(n))
    k = int(rng.integers(0, 50))
    pos, u = rng.normal(size=2), rng.normal(size=2) * 0.1
    return [
        (i, os.urandom(int(rng.integers(0, 64)))),  # garbage
        (i, msgpack.packb([1, 2, 3])),  # garbage: not a map
        (i, msgpack.packb({"t": "report", "i": "zero", "k": k, "r": [0.0, 0.0]})),  # type
        (i, msgpack.packb({"t": "report", "i": i, "k": k, "r": "here"})),  # wrong type
        (i, Report(i, k, (float("nan"), 0.0), u).to_wire()),  # non-finite
        (i, Report(i, k, pos, (float("inf"), 0.0)).to_wire()),  # non-finite
        (i, msgpack.packb({"t": "report", "i": n + 3, "k": k, "r": [0.0, 0.0]})),  # bad id
        (n + 7, Report(i, k, pos, u).to_wire()),  # bad id: no such key
        (i, Report(j if j != i else (i + 1) % n, k, pos, u).to_wire()),  # another's id
        (i, Report(i, k + 1000, pos, u).to_wire()),  # wrong step too
        (i, Report(i, k, pos, (1e6, -3.0)).to_wire()),  # huge move
    ]


def bundle_payloads(rng: np.random.Generator, n: int, m: int) -> list[tuple[int | str, bytes]]:
    """One burst of bad bundles on the key of a random block of m ids."""
    first = int(rng.integers(0, -(-n // m))) * m
    ids = range(first, min(n, first + m))
    block = block_name(ids[0], ids[-1])
    k = int(rng.integers(0, 50))

    def bundle(ids: range | list[int], step: int = k, u: float = 0.1, pos: float = 0.0,
               ) -> bytes:
        return ReportBundle.gather([Report(i, step, (pos, 0.0), (u, 0.0))
                                    for i in ids]).to_wire()

    good = msgpack.unpackb(bundle(ids))
    dup = np.array([ids[0], *ids], dtype="<i4").tobytes()
    return [
        (block, os.urandom(int(rng.integers(0, 64)))),  # garbage
        (block, msgpack.packb(good | {"i": list(ids)})),  # wrong type
        (block, bundle(ids, pos=float("nan"))),  # non-finite
        (block, msgpack.packb(good | {"i": dup, "r": b"\0" * 16 * (len(ids) + 1)})),  # dup
        (block, bundle([*ids, (ids[-1] + 1) % n])),  # an id outside the key's block
        (block, bundle(ids, step=k + 1000)),  # wrong step
        (block, bundle(ids, step=k + 1, u=1e6)),  # over-long move (controls: k > 0)
        (f"{first}-{n + 5}", bundle(ids)),  # no such block
        (ids[0], bundle(ids)),  # a bundle on a per-agent key
    ]


def main(ep: str, run: str, n: int, seed: int, duration: float, block: int = 1) -> int:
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
            burst = payloads(rng, n) + (bundle_payloads(rng, n, block) if block > 1 else [])
            for suffix, payload in burst:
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
    ep, run, n, seed, duration, *rest = sys.argv[1:]
    raise SystemExit(main(ep, run, int(n), int(seed), float(duration), *map(int, rest)))
