"""Wire messages of the real-time clock (docs/emulator.md, "Real-time clock").

msgpack maps, validated on decode (``WireError``, the wire's one error type, names the
field in its message and classifies it by its ``kind``). Kinds:
``RtReport`` agent -> channel at each of its own ticks; ``RtMessage`` channel -> receiver
(one delivered transmission); ``RtAck`` channel -> sender (receivers and distances);
``RtStart`` channel -> agents (the common wall-clock epoch and the speed); ``RtEnd``
channel -> agents (every final report is in: leave). What one pass of the channel gives
one agent goes out as one put (``batch_wire``), and what it gives the agents of one packed
process's block a..b as one put on that block's key (``bundle_wire``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from rangeswarm.wire.messages import WireError, refused_counts


def _pack(m: dict[str, Any]) -> bytes:
    out: bytes = msgpack.packb(m)
    return out


ID_FIELDS = ("i",)  # agent ids: out of range is bad_id


def _float(m: dict[Any, Any], name: str, optional: bool = False) -> float | None:
    v = m.get(name)
    if type(v) is float and math.isfinite(v):  # the common case, at once
        return v
    if v is None and optional:
        return None
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise WireError(f"field {name!r}: expected a finite number, got {v!r}", "wrong_type")
    if not math.isfinite(v):
        raise WireError(f"field {name!r}: expected a finite number, got {v!r}", "non_finite")
    return float(v)


def _int(m: dict[Any, Any], name: str, lo: int, hi: int) -> int:
    v = m.get(name)
    if type(v) is int and lo <= v < hi:  # the common case, at once
        return v
    if not isinstance(v, int) or isinstance(v, bool):
        raise WireError(f"field {name!r}: expected an integer in [{lo}, {hi}), got {v!r}",
                        "wrong_type")
    if not lo <= v < hi:
        raise WireError(f"field {name!r}: expected an integer in [{lo}, {hi}), got {v!r}",
                        "bad_id" if name in ID_FIELDS else "invalid")
    return v


def _pair(m: dict[Any, Any], name: str, optional: bool = False) -> np.ndarray | None:
    v = m.get(name)
    if v is None and optional:
        return None
    if not isinstance(v, list) or len(v) != 2:
        raise WireError(f"field {name!r}: expected [x, y], got {v!r}", "wrong_type")
    x, y = v
    if type(x) is float and type(y) is float and math.isfinite(x) and math.isfinite(y):
        return np.array(v)  # the common case, at once
    return np.array([_float({"x": x}, "x") for x in v])


def _map(payload: bytes, kind: str) -> dict[Any, Any]:
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except (ValueError, msgpack.UnpackException) as exc:
        raise WireError(f"not msgpack: {exc}", "garbage") from None
    if not isinstance(m, dict) or m.get("kind") != kind:
        raise WireError(f"expected a {kind!r} map", "garbage")
    return m


@dataclass(frozen=True)
class RtReport:
    """Agent i at its own step k: r_i[k], u_i[k-1] (None at k = 0), and, if it transmits at
    k, the range d and next_k (-1: none). ``t``: wall-clock send time (time.time()).
    ``refused``: in the step-K report, the messages the agent refused, by kind.
    ``bound``: the speed bound it announces for its own steps k .. k + W - 1 (None: none;
    rangeswarm.model.announce), a number >= 0."""

    agent: int
    k: int
    t: float
    position: np.ndarray
    control: np.ndarray | None = None
    range: float | None = None
    next_k: int = -1
    refused: tuple[tuple[str, int], ...] = ()
    bound: float | None = None

    def to_wire(self) -> bytes:
        return _pack({
            "kind": "rt-report", "i": self.agent, "k": self.k, "t": self.t,
            "r": [float(x) for x in self.position],
            "u": None if self.control is None else [float(x) for x in self.control],
            "d": self.range, "next": self.next_k}
            | ({"f": dict(self.refused)} if self.refused else {})
            | ({} if self.bound is None else {"b": self.bound}))


def decode_report(payload: bytes, n: int, steps: int) -> RtReport:
    m = _map(payload, "rt-report")
    k = _int(m, "k", 0, steps + 1)
    d = _float(m, "d", optional=True)
    if d is not None and (d < 0 or k == steps):  # >= 0, as the policies' ranges are
        raise WireError(f"field 'd': a non-negative range before the last step, got {d!r}",
                        "invalid")
    nxt = _int(m, "next", -1, steps + 1 << 20)
    pos = _pair(m, "r")
    assert pos is not None
    return RtReport(_int(m, "i", 0, n), k, float(_float(m, "t") or 0.0), pos,
                    _pair(m, "u", optional=True), d, nxt, _refused(m), _bound(m, "b"))


def _bound(m: dict[Any, Any], name: str, optional: bool = True) -> float | None:
    """An announced speed bound: a finite number >= 0 (absent: None, if ``optional``)."""
    b = _float(m, name, optional=optional)
    if b is not None and b < 0.0:
        raise WireError(f"field {name!r}: an announced bound must be >= 0, got {b!r}",
                        "invalid")
    return b


def _refused(m: dict[Any, Any]) -> tuple[tuple[str, int], ...]:
    return refused_counts(m.get("f"))


@dataclass(frozen=True)
class RtMessage:
    """Sender i's transmission of its own step k, as heard: r_i[k] and next_k (-1: none)."""

    sender: int
    k: int
    position: np.ndarray
    next_k: int

    def to_wire(self) -> bytes:
        return _pack({"kind": "rt-msg", "i": self.sender, "k": self.k,
                              "r": [float(x) for x in self.position], "next": self.next_k})


@dataclass(frozen=True)
class RtAck:
    """The ack of the sender's own-step-k transmission: receivers (increasing) and distances;
    ``bound``: per receiver the bound it announced in the report the distance was measured
    at, ``steps`` that report's own step (None: no agent announces)."""

    k: int
    receivers: np.ndarray
    distance: np.ndarray
    bound: np.ndarray | None = None
    steps: np.ndarray | None = None

    def to_wire(self) -> bytes:
        return _pack({"kind": "rt-ack", "k": self.k,
                              "to": [int(x) for x in self.receivers],
                              "dist": [float(x) for x in self.distance]}
                     | ({} if self.bound is None else
                        {"b": [float(x) for x in self.bound]})
                     | ({} if self.steps is None else {"m": [int(x) for x in self.steps]}))


def decode_incoming(payload: bytes, n: int, steps: int) -> RtMessage | RtAck:
    """What an agent receives on its deliver key: an RtMessage or an RtAck."""
    try:
        kind = msgpack.unpackb(payload, raw=False).get("kind")
    except (ValueError, AttributeError, msgpack.UnpackException):
        raise WireError("not a msgpack map", "garbage") from None
    if kind == "rt-msg":
        m = _map(payload, "rt-msg")
        pos = _pair(m, "r")
        assert pos is not None
        return RtMessage(_int(m, "i", 0, n), _int(m, "k", 0, steps), pos,
                         _int(m, "next", -1, steps + 1 << 20))
    m = _map(payload, "rt-ack")
    to, dist = m.get("to"), m.get("dist")
    if not isinstance(to, list) or not isinstance(dist, list) or len(to) != len(dist):
        raise WireError("fields 'to'/'dist': lists of equal length", "wrong_type")
    ids = [_int({"j": j}, "j", 0, n) for j in to]
    if any(a >= b for a, b in itertools.pairwise(ids)):
        raise WireError("field 'to': ids must be strictly increasing", "invalid")
    bound, at = m.get("b"), m.get("m")
    for name, v in (("b", bound), ("m", at)):
        if v is not None and (not isinstance(v, list) or len(v) != len(ids)):
            raise WireError(f"field {name!r}: a list as long as 'to'", "wrong_type")
    return RtAck(_int(m, "k", 0, steps), np.array(ids, dtype=np.int64),
                 np.array([_float({"d": x}, "d") for x in dist], dtype=np.float64),
                 None if bound is None else
                 np.array([_bound({"b": x}, "b", False) for x in bound], dtype=np.float64),
                 None if at is None else
                 np.array([_int({"m": x}, "m", 0, steps + 1) for x in at], dtype=np.int64))


@dataclass(frozen=True)
class RtStart:
    """Tick k of agent i is due at wall-clock ``t0 + (k + P_i) (T / speed) (1 + D_i)`` on
    its own clock (``rangeswarm.model.timing.due_time``: its phase and drift)."""

    t0: float
    speed: float

    def to_wire(self) -> bytes:
        return _pack({"kind": "rt-start", "t0": self.t0, "speed": self.speed})


def decode_start(payload: bytes) -> RtStart:
    m = _map(payload, "rt-start")
    speed = _float(m, "speed")
    assert speed is not None
    if speed <= 0:
        raise WireError("field 'speed': must be positive", "invalid")
    return RtStart(float(_float(m, "t0") or 0.0), speed)


@dataclass(frozen=True)
class RtEnd:
    """Channel -> agents: every final report is in; the agents may leave."""

    steps: int

    def to_wire(self) -> bytes:
        return _pack({"kind": "rt-end", "steps": self.steps})


def decode_end(payload: bytes) -> RtEnd:
    return RtEnd(_int(_map(payload, "rt-end"), "steps", 0, 1 << 62))


BATCH_MAX = 4096  # messages in one batch (the agents' inbox held at most this many)


def batch_wire(payloads: list[bytes]) -> bytes:
    """Several encoded channel -> agent messages (RtMessage, RtAck) as one payload, in
    order: what the channel handled in one pass for one agent goes out as one put."""
    return _pack({"kind": "rt-batch", "m": payloads})


def decode_incoming_all(payload: bytes, n: int, steps: int) -> list[RtMessage | RtAck]:
    """What an agent receives on its deliver key, in order: one message, or a batch of
    them (``batch_wire``), each validated as ``decode_incoming`` does."""
    try:
        m = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException):
        raise WireError("not a msgpack map", "garbage") from None
    if not isinstance(m, dict) or m.get("kind") != "rt-batch":
        return [decode_incoming(payload, n, steps)]
    inner = m.get("m")
    if not isinstance(inner, list) or not 1 <= len(inner) <= BATCH_MAX \
            or not all(isinstance(b, bytes) for b in inner):
        raise WireError(f"field 'm': a list of 1 to {BATCH_MAX} messages", "wrong_type")
    return [decode_incoming(b, n, steps) for b in inner]


def bundle_wire(to: list[int], payloads: list[bytes]) -> bytes:
    """Encoded channel -> agent messages for the agents of one packed process's block
    (``to[x]`` receives ``payloads[x]``; each agent's in order) as one payload: what the
    channel handled in one pass for that process goes out as one put on
    ``rt/deliver/<a>-<b>``."""
    return _pack({"kind": "rt-bundle", "to": to, "m": payloads})


def decode_bundle(payload: bytes, first: int, last: int, n: int,
                  steps: int) -> list[tuple[int, RtMessage | RtAck]]:
    """A bundle of the block first..last: (receiver, message) pairs in order, each receiver
    in the block (else ``bad_id``), each message validated as ``decode_incoming`` does."""
    m = _map(payload, "rt-bundle")
    to, inner = m.get("to"), m.get("m")
    if not isinstance(to, list) or not isinstance(inner, list) or len(to) != len(inner) \
            or not 1 <= len(inner) <= BATCH_MAX or not all(isinstance(b, bytes) for b in inner):
        raise WireError(f"fields 'to'/'m': lists of 1 to {BATCH_MAX} ids and messages",
                        "wrong_type")
    ids = [_int({"i": j}, "i", first, last + 1) for j in to]
    return [(j, decode_incoming(b, n, steps)) for j, b in zip(ids, inner, strict=True)]
