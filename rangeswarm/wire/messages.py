"""The emulator's wire schema: every message between agents and the channel (msgpack).

One round trip per lockstep step (docs/semantics.md §2, §9):

- ``Report`` (agent i -> channel, key ``swarm/<run>/report/<i>``) opens round k: the agent's
  position r_i[k], its control u_i[k-1] of the previous step (none at k = 0) and, if it
  transmits at k, the planned range d_i and its next transmission step ``next_k``. Round K
  (after the last step) carries only r_i[K] and u_i[K-1].
- ``Delivery`` (channel -> agent j, key ``swarm/<run>/deliver/<j>``) closes round k: the
  step-k messages j received (sender ids, their positions r_i[k] and ``next_k``) and, if j
  transmitted, its acknowledgement (receivers and their distances at k).

Arrays travel as little-endian binary fields; they become numpy arrays only here (or, for
the scalar agents, tuples of Python numbers: ``PlainDelivery``, validated by the same
function). On the wire every payload is followed by its 16-byte tag (rangeswarm.wire.mac),
checked by the receiver before ``decode``.
``decode`` validates a payload completely (types, shapes, ids, finiteness) and raises
``WireError`` naming the field; receivers count and log the error and go on.
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.model.schedules import NO_NEXT

# Why a message is refused, as counted in summary.json's ``rejected`` (one closed set for
# every message of both clocks and the bundles; ``forged``: rangeswarm.wire.mac).
KINDS = frozenset({
    "garbage",  # not a msgpack map of the expected message kind
    "wrong_type",  # a field of the wrong type or shape
    "non_finite",  # a NaN or infinite number
    "bad_id",  # no such agent (or block), in a field or in the key
    "invalid",  # a value out of its range or against the message's own rules
    "duplicate",  # an agent id twice in one bundle
    "impersonation",  # another agent's report on this key
    "too_far",  # a move longer than gamma T per step (the actuator bound)
    "unexpected_report",  # a packed agent's own report beside its block's bundle
    "unexpected_bundle",  # a bundle of a block no process runs
    "forged",  # a tag that does not verify
})


class WireError(ValueError):
    """A payload that is not a valid message of the expected kind; ``kind`` (one of
    ``KINDS``) classifies it for the receivers' counts."""

    def __init__(self, message: str, kind: str = "invalid") -> None:
        if kind not in KINDS:
            raise ValueError(f"WireError kind {kind!r} is not one of {sorted(KINDS)}")
        super().__init__(message)
        self.kind = kind


def key_agent(key_expr: str, n: int) -> int:
    """The agent id a report key ``.../report/<i>`` names (both clocks), or WireError
    ``bad_id`` if ``<i>`` is not one of 0..n-1 written plainly."""
    tail = key_expr.rsplit("/", 1)[-1]
    if not (tail.isdecimal() and int(tail) < n and tail == str(int(tail))):
        raise WireError(f"key {key_expr}: no such agent", "bad_id")
    return int(tail)


def check_sender(agent: int, own: int, key_expr: str) -> None:
    """WireError ``impersonation`` unless the report of ``agent`` came on its own key
    (that of agent ``own``)."""
    if agent != own:
        raise WireError(f"report of agent {agent} on {key_expr}", "impersonation")


def _pack(m: dict[str, Any]) -> bytes:
    out: bytes = msgpack.packb(m)
    return out


# The checks below run on every message: plain Python on the decoded values (``type(v) is
# int`` and friends, lists from ``tolist``) rather than numpy calls on arrays of a few
# elements, which cost several times more (bench/bench_emulator.py).
_INF = math.inf


def _int(m: dict[str, Any], key: str, low: int = 0, high: int | None = None) -> int:
    v = m.get(key)
    if type(v) is not int:  # msgpack decodes integers to int; bool (True) is refused
        raise WireError(f"{key}: must be an integer, got {type(v).__name__}", "wrong_type")
    if v < low or (high is not None and v >= high):
        raise WireError(f"{key}: out of range: {v}", "bad_id" if key == "i" else "invalid")
    return v


def _float(v: Any, key: str) -> float:
    t = type(v)
    if t is not float and t is not int:
        raise WireError(f"{key}: must be a number, got {t.__name__}", "wrong_type")
    x = float(v)
    if not -_INF < x < _INF:
        raise WireError(f"{key}: must be finite, got {x!r}", "non_finite")
    return x


Vec = tuple[float, float]


def _vec(v: Any, key: str) -> Vec:
    if type(v) is not list or len(v) != 2:
        raise WireError(f"{key}: must be [x, y]", "wrong_type")
    return _float(v[0], f"{key}[0]"), _float(v[1], f"{key}[1]")


def _pair(v: Vec | FloatArray) -> list[float]:
    """An (x, y) pair as two Python floats (the same float64 values)."""
    if isinstance(v, np.ndarray):
        out: list[float] = v.tolist()
        return out
    return [float(v[0]), float(v[1])]


def _array(m: dict[str, Any], key: str, dtype: str, width: int = 1) -> np.ndarray:
    v = m.get(key)
    if type(v) is not bytes:
        raise WireError(f"{key}: must be binary, got {type(v).__name__}", "wrong_type")
    item = np.dtype(dtype).itemsize * width
    if len(v) % item:
        raise WireError(f"{key}: length {len(v)} is not a multiple of {item}")
    a = np.frombuffer(v, dtype=dtype)
    return a.reshape(-1, width) if width > 1 else a


_SIZE = {"i": 4, "q": 8, "d": 8}  # struct codes of the binary fields: int32, int64, float64


def _values(m: dict[str, Any], key: str, code: str, width: int = 1) -> tuple[Any, ...]:
    """A binary field as a tuple of Python numbers (little-endian ``code``: i, q or d),
    its length a multiple of ``width`` values; ``_array``'s checks and messages."""
    v = m.get(key)
    if type(v) is not bytes:
        raise WireError(f"{key}: must be binary, got {type(v).__name__}", "wrong_type")
    item = _SIZE[code] * width
    if len(v) % item:
        raise WireError(f"{key}: length {len(v)} is not a multiple of {item}")
    return struct.unpack(f"<{len(v) // _SIZE[code]}{code}", v)


def _id_values(m: dict[str, Any], key: str, n: int | None) -> tuple[int, ...]:
    """Agent ids, strictly increasing (hence distinct), in 0..n-1."""
    v = _values(m, key, "i")
    if v:
        if v[0] < 0 or (n is not None and v[-1] >= n):
            raise WireError(f"{key}: agent id out of range", "bad_id")
        if not all(map(operator.lt, v, v[1:])):
            raise WireError(f"{key}: agent ids must be strictly increasing")
    return v


def refused_counts(v: Any) -> tuple[tuple[str, int], ...]:
    """The optional ``f`` field of a final report: the messages its agents refused, by
    kind (a map of at most 16 short names to counts), sorted by kind."""
    if v is None:
        return ()
    if type(v) is not dict or len(v) > 16:
        raise WireError("f: must be a map of at most 16 counts", "wrong_type")
    out = []
    for kind, count in v.items():
        if type(kind) is not str or len(kind) > 32 or type(count) is not int:
            raise WireError("f: kinds must be short strings, counts integers", "wrong_type")
        if not 0 <= count < 1 << 62:
            raise WireError(f"f: count out of range: {count}")
        out.append((kind, count))
    return tuple(sorted(out))


@dataclass(frozen=True)
class Report:
    """Agent ``agent`` opens round ``k``: r_i[k], u_i[k-1] and its step-k transmission.

    ``position`` and ``control`` are (x, y) pairs (anything indexable, e.g. an array of
    shape (2,), when encoding; tuples after decoding). ``range`` is None when the agent is
    silent at k; ``next_k`` is NO_NEXT after its last transmission.
    """

    agent: int
    k: int
    position: Vec | FloatArray
    control: Vec | FloatArray | None = None
    range: float | None = None
    next_k: int = NO_NEXT
    refused: tuple[tuple[str, int], ...] = ()  # final report: deliveries refused, by kind

    @property
    def sends(self) -> bool:
        return self.range is not None

    def to_wire(self) -> bytes:
        return _pack({
            "t": "report", "i": self.agent, "k": self.k,
            "r": _pair(self.position),
            "u": None if self.control is None else _pair(self.control),
            "d": self.range,
            "n": None if self.next_k == NO_NEXT else self.next_k,
        } | ({"f": dict(self.refused)} if self.refused else {}))

    @staticmethod
    def from_map(m: dict[str, Any], n: int | None = None) -> Report:
        agent, k = _int(m, "i", 0, n), _int(m, "k")
        control = None if m.get("u") is None else _vec(m["u"], "u")
        if k > 0 and control is None:
            raise WireError("u: missing (required for k > 0)")
        rng = None if m.get("d") is None else _float(m["d"], "d")
        if rng is not None and rng < 0.0:
            raise WireError(f"d: must be >= 0, got {rng!r}")
        next_k = NO_NEXT if m.get("n") is None else _int(m, "n", k + 1)
        if rng is None and next_k != NO_NEXT:
            raise WireError("n: given without a transmission (d)")
        return Report(agent, k, _vec(m.get("r"), "r"), control, rng, next_k,
                      refused_counts(m.get("f")))


@dataclass(frozen=True)
class Delivery:
    """The channel closes round ``k`` for one agent.

    senders (M,) strictly increasing ids whose step-k transmission it received,
    positions (M, 2) their r_i[k], next_k (M,) their next transmission step (NO_NEXT if
    none); acked (A,) the receivers of its own step-k transmission and distance (A,) their
    distances, or both None when it was silent.
    """

    k: int
    senders: IntArray
    positions: FloatArray
    next_k: IntArray
    acked: IntArray | None = None
    distance: FloatArray | None = None

    def to_wire(self) -> bytes:
        m: dict[str, Any] = {
            "t": "deliver", "k": self.k,
            "from": self.senders.astype("<i4", copy=False).tobytes(),
            "r": self.positions.astype("<f8", copy=False).tobytes(),
            "n": self.next_k.astype("<i8", copy=False).tobytes(),
            "ack": None,
        }
        if self.acked is not None and self.distance is not None:
            m["ack"] = {"to": self.acked.astype("<i4", copy=False).tobytes(),
                        "d": self.distance.astype("<f8", copy=False).tobytes()}
        return _pack(m)

    def plain(self) -> PlainDelivery:
        """The same delivery as plain Python values."""
        return PlainDelivery(
            self.k, tuple(self.senders.tolist()), tuple(self.positions.ravel().tolist()),
            tuple(self.next_k.tolist()),
            None if self.acked is None else tuple(self.acked.tolist()),
            None if self.distance is None else tuple(self.distance.tolist()))

    @staticmethod
    def from_map(m: dict[str, Any], n: int | None = None) -> Delivery:
        p = PlainDelivery.from_map(m, n)  # validates every field
        senders = np.frombuffer(m["from"], dtype="<i4")
        positions = np.frombuffer(m["r"], dtype="<f8").reshape(-1, 2)
        next_k = np.frombuffer(m["n"], dtype="<i8")
        if p.acked is None:
            return Delivery(p.k, senders, positions, next_k)
        ack = m["ack"]
        return Delivery(p.k, senders, positions, next_k, np.frombuffer(ack["to"], dtype="<i4"),
                        np.frombuffer(ack["d"], dtype="<f8"))


@dataclass(frozen=True, slots=True)
class PlainDelivery:
    """A Delivery as plain Python values, without numpy (the scalar agents' step):
    ``positions`` flat (x0, y0, x1, y1, ...); the same fields otherwise."""

    k: int
    senders: tuple[int, ...]
    positions: tuple[float, ...]
    next_k: tuple[int, ...]
    acked: tuple[int, ...] | None = None
    distance: tuple[float, ...] | None = None

    @staticmethod
    def from_map(m: dict[str, Any], n: int | None = None) -> PlainDelivery:
        """The validation of a delivery's fields (``Delivery.from_map`` uses it too)."""
        k = _int(m, "k")
        senders = _id_values(m, "from", n)
        positions = _values(m, "r", "d", 2)
        next_k = _values(m, "n", "q")
        if len(positions) != 2 * len(senders) or len(next_k) != len(senders):
            raise WireError("r, n: lengths differ from 'from'")
        if senders:
            if not all(map(math.isfinite, positions)):
                raise WireError("r: non-finite position", "non_finite")
            if min(next_k) <= k:
                raise WireError("n: next transmission step must be > k")
        ack = m.get("ack")
        if ack is None:
            return PlainDelivery(k, senders, positions, next_k)
        if type(ack) is not dict:
            raise WireError(f"ack: must be a map or nil, got {type(ack).__name__}")
        acked = _id_values(ack, "to", n)
        distance = _values(ack, "d", "d")
        if len(distance) != len(acked):
            raise WireError("ack.d: length differs from ack.to")
        if distance and not (all(map(math.isfinite, distance)) and min(distance) >= 0.0):
            raise WireError("ack.d: distances must be finite and >= 0")
        return PlainDelivery(k, senders, positions, next_k,
                             acked, distance)


Message = Report | Delivery


def encode_deliveries(k: int, heard: BoolArray, positions: FloatArray, next_k: IntArray,
                      sent: BoolArray, distance: FloatArray) -> list[bytes]:
    """``encode_sparse_deliveries`` from the dense form: heard (N, N) [i, j] j received i,
    distance (N, N)."""
    src, dst = np.nonzero(heard)
    return encode_sparse_deliveries(k, src, dst, distance[src, dst], positions, next_k, sent)


def encode_sparse_deliveries(k: int, sender: IntArray, receiver: IntArray,
                             distance: FloatArray, positions: FloatArray, next_k: IntArray,
                             sent: BoolArray,
                             receivers: IntArray | None = None) -> list[bytes]:
    """Every agent's Delivery of step k at once, vectorized over the team, from D pairs.

    sender, receiver, distance (D,): sender i was heard by receiver j at that distance,
    sorted by sender then receiver (as ``rangeswarm.model.spatial.Deliveries``); positions
    (N, 2) r[k]; next_k (N,); sent (N,). Entry j equals ``Delivery(...).to_wire()`` of agent
    j's delivery (same bytes), with O(N + D) numpy work and one msgpack call per agent;
    ``receivers``: only these agents' deliveries, in that order (default: all N).
    """
    n = sent.shape[0]
    by_recv = np.argsort(receiver, kind="stable")  # by receiver, then increasing sender
    recv, send = receiver[by_recv], sender[by_recv]
    rbounds = np.searchsorted(recv, np.arange(n + 1)).tolist()
    ids = send.astype("<i4").tobytes()
    pos = positions[send].astype("<f8", copy=False).tobytes()
    nxt = next_k[send].astype("<i8", copy=False).tobytes()
    abounds = np.searchsorted(sender, np.arange(n + 1)).tolist()  # the acks, by sender
    to = receiver.astype("<i4").tobytes()
    dd = distance.astype("<f8", copy=False).tobytes()
    out = []
    agents = range(n) if receivers is None else receivers.tolist()
    transmitted = sent.tolist()
    for j in agents:
        a, b = rbounds[j], rbounds[j + 1]
        m: dict[str, Any] = {"t": "deliver", "k": k, "from": ids[4 * a:4 * b],
                             "r": pos[16 * a:16 * b], "n": nxt[8 * a:8 * b], "ack": None}
        if transmitted[j]:
            c, e = abounds[j], abounds[j + 1]
            m["ack"] = {"to": to[4 * c:4 * e], "d": dd[8 * c:8 * e]}
        out.append(_pack(m))
    return out


def unpack(payload: bytes) -> dict[str, Any]:
    """The msgpack map of a payload, or WireError("garbage")."""
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise WireError(f"not msgpack: {exc}", "garbage") from exc
    if not isinstance(m, dict):
        raise WireError(f"not a map: {type(m).__name__}", "garbage")
    return m


def decode(payload: bytes, n: int | None = None) -> Message:
    """Decode and validate any message; ``n`` bounds agent ids. Raises WireError."""
    m = unpack(payload)
    match m.get("t"):
        case "report":
            return Report.from_map(m, n)
        case "deliver":
            return Delivery.from_map(m, n)
        case kind:
            raise WireError(f"t: unknown message kind {kind!r}", "garbage")


def decode_report(payload: bytes, n: int | None = None) -> Report:
    """A Report or WireError (another kind is an error too)."""
    msg = decode(payload, n)
    if not isinstance(msg, Report):
        raise WireError(f"expected a report, got {type(msg).__name__}", "wrong_type")
    return msg


def decode_plain_delivery(payload: bytes, n: int | None = None) -> PlainDelivery:
    """``decode_delivery`` as plain Python values (no numpy): a PlainDelivery or WireError."""
    m = unpack(payload)
    if m.get("t") != "deliver":
        decode(payload, n)  # the same error as decode_delivery: garbage, or wrong_type
        raise WireError("expected a delivery, got Report", "wrong_type")
    return PlainDelivery.from_map(m, n)


def decode_delivery(payload: bytes, n: int | None = None) -> Delivery:
    """A Delivery or WireError (another kind is an error too)."""
    msg = decode(payload, n)
    if not isinstance(msg, Delivery):
        raise WireError(f"expected a delivery, got {type(msg).__name__}", "wrong_type")
    return msg
