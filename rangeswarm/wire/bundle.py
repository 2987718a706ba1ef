"""The bundled wire of packed agent processes: one message per process and round each way.

A process running the contiguous id block a..b (``block_name(a, b)`` = ``"a-b"``) gathers
its agents' reports of round k into one ``ReportBundle`` on ``swarm/<run>/report/a-b`` and
receives their deliveries of step k in one ``DeliveryBundle`` on ``swarm/<run>/deliver/a-b``
(a process with one agent keeps ``rangeswarm.wire.messages``'s per-agent messages). Both
are columnar:
little-endian binary arrays over the bundle's agents, CSR segments (offsets ``start``) for
the per-receiver messages and the per-sender acks. Decoding validates everything with a
fixed number of numpy operations per bundle (no per-agent Python) and raises ``WireError``
with the same kinds as the per-agent messages, plus ``duplicate`` for an id listed twice;
``DeliveryBundle.split`` gives every agent exactly the ``Delivery`` it would have received
alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.wire.messages import (
    Delivery,
    Report,
    WireError,
    _array,
    _int,
    _pack,
    refused_counts,
    unpack,
)


def block_name(first: int, last: int) -> str:
    """The key chunk of the id block first..last (inclusive)."""
    return f"{first}-{last}"


def parse_block(chunk: str, n: int) -> tuple[int, int] | None:
    """(first, last) of a key chunk ``block_name(a, b)`` with 0 <= a <= b < n, else None
    (also for other spellings of the same block, such as "00-3": one key per block)."""
    a, sep, b = chunk.partition("-")
    if not (sep and a.isdecimal() and b.isdecimal()):
        return None
    first, last = int(a), int(b)
    if chunk != block_name(first, last):
        return None
    return (first, last) if first <= last < n else None


def id_blocks(ids: Sequence[int]) -> list[tuple[int, int]]:
    """The maximal runs of consecutive ids (sorted first) as (first, last) pairs."""
    out: list[tuple[int, int]] = []
    for i in sorted(ids):
        if out and i == out[-1][1] + 1:
            out[-1] = (out[-1][0], i)
        else:
            out.append((i, i))
    return out


def _bundle_ids(m: dict[str, Any], key: str, n: int | None) -> IntArray:
    """At least one agent id, in 0..n-1, strictly increasing (a repeated id: duplicate)."""
    ids = _array(m, key, "<i4").astype(np.int64)
    if ids.size == 0:
        raise WireError(f"{key}: empty bundle")
    if ids.min() < 0 or (n is not None and ids.max() >= n):
        raise WireError(f"{key}: agent id out of range", "bad_id")
    step = np.diff(ids)
    if (step == 0).any():
        raise WireError(f"{key}: an agent id appears twice", "duplicate")
    if (step < 0).any():
        raise WireError(f"{key}: agent ids must be increasing")
    return ids


def _rows(m: dict[str, Any], key: str, dtype: str, rows: int, width: int = 1) -> np.ndarray:
    a = _array(m, key, dtype, width)
    if a.shape[0] != rows:
        raise WireError(f"{key}: {a.shape[0]} rows for {rows} agents")
    return a


def _finite(a: np.ndarray, key: str) -> None:
    if not np.isfinite(a).all():
        raise WireError(f"{key}: non-finite value", "non_finite")


def _segments(m: dict[str, Any], key: str, rows: int, total: int) -> IntArray:
    """CSR offsets (rows + 1,): 0, non-decreasing, ending at ``total``."""
    start = _rows(m, key, "<i4", rows + 1).astype(np.int64)
    if start[0] != 0 or start[-1] != total or (np.diff(start) < 0).any():
        raise WireError(f"{key}: offsets must rise from 0 to {total}")
    return start


def _increasing_within(values: IntArray, start: IntArray, key: str) -> None:
    """Strictly increasing inside every segment of ``start``."""
    if values.size < 2:
        return
    first = np.zeros(values.size, dtype=np.bool_)
    first[start[:-1][start[:-1] < values.size]] = True
    if ((np.diff(values) <= 0) & ~first[1:]).any():
        raise WireError(f"{key}: ids must be strictly increasing in each segment")


@dataclass(frozen=True)
class ReportBundle:
    """The round-k reports of M agents of one process, as columns (rows by ``ids``).

    ids (M,) increasing; positions (M, 2) r[k]; controls (M, 2) u[k-1] or None at k = 0;
    sends (M,) who transmits at k; ranges (M,) planned range (0 where silent); next_k (M,)
    (NO_NEXT where silent or last); refused: in the final round, the deliveries the
    process refused, by kind (``rangeswarm.wire.messages.refused_counts``).
    """

    k: int
    ids: IntArray
    positions: FloatArray
    controls: FloatArray | None
    sends: BoolArray
    ranges: FloatArray
    next_k: IntArray
    refused: tuple[tuple[str, int], ...] = ()

    @staticmethod
    def gather(reports: Sequence[Report],
               refused: tuple[tuple[str, int], ...] = ()) -> ReportBundle:
        """The bundle of per-agent reports of one round (sorted by id here)."""
        rs = sorted(reports, key=lambda r: r.agent)
        k = rs[0].k
        if any(r.k != k for r in rs):
            raise ValueError(f"reports of different rounds: {sorted({r.k for r in rs})}")
        controls = None if k == 0 else np.array([r.control for r in rs], dtype=np.float64)
        return ReportBundle(
            k, np.array([r.agent for r in rs], dtype=np.int64),
            np.array([r.position for r in rs], dtype=np.float64), controls,
            np.array([r.range is not None for r in rs]),
            np.array([r.range or 0.0 for r in rs]),
            np.array([r.next_k for r in rs], dtype=np.int64), refused)

    def to_wire(self) -> bytes:
        return _pack({
            "t": "reports", "k": self.k, "i": self.ids.astype("<i4").tobytes(),
            "r": self.positions.astype("<f8", copy=False).tobytes(),
            "u": None if self.controls is None
            else self.controls.astype("<f8", copy=False).tobytes(),
            "x": self.sends.astype("|u1").tobytes(),
            "d": self.ranges.astype("<f8", copy=False).tobytes(),
            "n": self.next_k.astype("<i8", copy=False).tobytes(),
        } | ({"f": dict(self.refused)} if self.refused else {}))

    @staticmethod
    def from_map(m: dict[str, Any], n: int | None = None) -> ReportBundle:
        k = _int(m, "k")
        ids = _bundle_ids(m, "i", n)
        rows = ids.size
        positions = _rows(m, "r", "<f8", rows, 2)
        _finite(positions, "r")
        controls = None
        if m.get("u") is not None:
            controls = _rows(m, "u", "<f8", rows, 2)
            _finite(controls, "u")
        elif k > 0:
            raise WireError("u: missing (required for k > 0)")
        flags = _rows(m, "x", "|u1", rows)
        if (flags > 1).any():
            raise WireError("x: transmission flags must be 0 or 1")
        sends = flags.astype(np.bool_)
        ranges = _rows(m, "d", "<f8", rows)
        _finite(ranges, "d")
        if (ranges < 0.0).any():
            raise WireError("d: ranges must be >= 0")
        next_k = _rows(m, "n", "<i8", rows).astype(np.int64)
        if (next_k[sends] <= k).any():
            raise WireError("n: next transmission step must be > k")
        if (next_k[~sends] != NO_NEXT).any():
            raise WireError("n: given without a transmission (x)")
        return ReportBundle(k, ids, positions, controls, sends, ranges, next_k,
                            refused_counts(m.get("f")))


@dataclass(frozen=True)
class DeliveryBundle:
    """The step-k deliveries of M agents of one process (rows by ``ids``), in CSR form.

    Agent ``ids[r]`` received ``senders[start[r]:start[r+1]]`` (increasing) with their
    ``positions`` (., 2) and ``next_k``; if ``sent[r]``, its ack lists
    ``acked[ack_start[r]:ack_start[r+1]]`` (increasing) at ``distance`` (silent rows: empty).
    """

    k: int
    ids: IntArray
    start: IntArray
    senders: IntArray
    positions: FloatArray
    next_k: IntArray
    sent: BoolArray
    ack_start: IntArray
    acked: IntArray
    distance: FloatArray

    def split(self) -> list[Delivery]:
        """Each row's ``Delivery`` (views into the bundle's arrays), in ``ids`` order."""
        s, a = self.start.tolist(), self.ack_start.tolist()
        k, senders, positions, next_k = self.k, self.senders, self.positions, self.next_k
        acked, distance = self.acked, self.distance
        out = []
        for r, sent in enumerate(self.sent.tolist()):
            x, y, c, e = s[r], s[r + 1], a[r], a[r + 1]
            out.append(Delivery(k, senders[x:y], positions[x:y], next_k[x:y],
                                acked[c:e] if sent else None,
                                distance[c:e] if sent else None))
        return out

    def to_wire(self) -> bytes:
        return _pack({
            "t": "delivers", "k": self.k, "i": self.ids.astype("<i4").tobytes(),
            "at": self.start.astype("<i4").tobytes(),
            "from": self.senders.astype("<i4").tobytes(),
            "r": self.positions.astype("<f8", copy=False).tobytes(),
            "n": self.next_k.astype("<i8", copy=False).tobytes(),
            "x": self.sent.astype("|u1").tobytes(),
            "ackat": self.ack_start.astype("<i4").tobytes(),
            "to": self.acked.astype("<i4").tobytes(),
            "d": self.distance.astype("<f8", copy=False).tobytes(),
        })

    @staticmethod
    def from_map(m: dict[str, Any], n: int | None = None) -> DeliveryBundle:
        k = _int(m, "k")
        ids = _bundle_ids(m, "i", n)
        rows = ids.size
        senders = _array(m, "from", "<i4").astype(np.int64)
        start = _segments(m, "at", rows, senders.size)
        positions = _rows(m, "r", "<f8", senders.size, 2)
        next_k = _rows(m, "n", "<i8", senders.size).astype(np.int64)
        flags = _rows(m, "x", "|u1", rows)
        acked = _array(m, "to", "<i4").astype(np.int64)
        ack_start = _segments(m, "ackat", rows, acked.size)
        distance = _rows(m, "d", "<f8", acked.size)
        for what, v in (("from", senders), ("to", acked)):
            if v.size and (v.min() < 0 or (n is not None and v.max() >= n)):
                raise WireError(f"{what}: agent id out of range", "bad_id")
        _increasing_within(senders, start, "from")
        _increasing_within(acked, ack_start, "to")
        _finite(positions, "r")
        if (next_k <= k).any():
            raise WireError("n: next transmission step must be > k")
        if (flags > 1).any():
            raise WireError("x: transmission flags must be 0 or 1")
        sent = flags.astype(np.bool_)
        if (np.diff(ack_start)[~sent] != 0).any():
            raise WireError("to: an ack for a silent agent")
        _finite(distance, "d")
        if (distance < 0.0).any():
            raise WireError("d: distances must be >= 0")
        own = np.repeat(ids, np.diff(start))
        own_ack = np.repeat(ids, np.diff(ack_start))
        if (senders == own).any() or (acked == own_ack).any():
            raise WireError("from, to: an agent among its own senders or receivers")
        return DeliveryBundle(k, ids, start, senders, positions, next_k, sent, ack_start,
                              acked, distance)


Bundle = ReportBundle | DeliveryBundle


def _gather(bounds: IntArray, rows: IntArray) -> tuple[IntArray, IntArray]:
    """CSR gather: for segments ``bounds[r]:bounds[r+1]`` of the given rows, the element
    indices (concatenated) and the new offsets."""
    lo, counts = bounds[rows], bounds[rows + 1] - bounds[rows]
    start = np.zeros(rows.size + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    index = np.arange(int(start[-1]), dtype=np.int64) + np.repeat(lo - start[:-1], counts)
    return index, start


def encode_delivery_bundles(k: int, sender: IntArray, receiver: IntArray,
                            distance: FloatArray, positions: FloatArray, next_k: IntArray,
                            sent: BoolArray, groups: Sequence[IntArray]) -> list[bytes]:
    """The DeliveryBundle of each group of receivers (increasing ids) from D sorted pairs.

    sender, receiver, distance (D,) sorted by sender then receiver (as
    ``rangeswarm.model.spatial.Deliveries``); positions (N, 2) r[k]; next_k (N,); sent (N,).
    O(N + D) numpy work for the team, then O(1) numpy calls per group.
    """
    n = sent.shape[0]
    by_recv = np.argsort(receiver, kind="stable")  # by receiver, then increasing sender
    send_sorted = sender[by_recv]
    rbounds = np.searchsorted(receiver[by_recv], np.arange(n + 1))
    abounds = np.searchsorted(sender, np.arange(n + 1))  # acks, by sender
    out = []
    for ids in groups:
        ids = np.asarray(ids, dtype=np.int64)
        got, start = _gather(rbounds, ids)
        src = send_sorted[got]
        acks, ack_start = _gather(abounds, ids)
        out.append(DeliveryBundle(k, ids, start, src, positions[src], next_k[src], sent[ids],
                                  ack_start, receiver[acks], distance[acks]).to_wire())
    return out


def decode_bundle(payload: bytes, n: int | None = None) -> Bundle:
    """Decode and validate a bundle of either kind; ``n`` bounds agent ids."""
    m = unpack(payload)
    match m.get("t"):
        case "reports":
            return ReportBundle.from_map(m, n)
        case "delivers":
            return DeliveryBundle.from_map(m, n)
        case "report" | "deliver":
            raise WireError("a per-agent message on a bundle key", "wrong_type")
        case kind:
            raise WireError(f"t: unknown message kind {kind!r}", "garbage")


def decode_report_bundle(payload: bytes, n: int | None = None) -> ReportBundle:
    msg = decode_bundle(payload, n)
    if not isinstance(msg, ReportBundle):
        raise WireError(f"expected a report bundle, got {type(msg).__name__}", "wrong_type")
    return msg


def decode_delivery_bundle(payload: bytes, n: int | None = None) -> DeliveryBundle:
    msg = decode_bundle(payload, n)
    if not isinstance(msg, DeliveryBundle):
        raise WireError(f"expected a delivery bundle, got {type(msg).__name__}", "wrong_type")
    return msg

