"""Zenoh plumbing shared by the channel and the agents: key space, configs, and the one
bridge from Zenoh's callback threads into asyncio.

Key space of run ``<run>`` (docs/semantics.md §9), one round trip per step:

- ``swarm/<run>/report/<i>``   agent i -> channel (Report)
- ``swarm/<run>/deliver/<i>``  channel -> agent i (Delivery)
- ``swarm/<run>/report/<a>-<b>``, ``swarm/<run>/deliver/<a>-<b>``  the same for a packed
  process's block of agents a..b, one bundle each way (rangeswarm.wire.bundle)
- ``swarm/<run>/telemetry``    channel -> observers (rangeswarm.wire.telemetry records)
- ``swarm/<run>/ready/agent/<i>``, ``swarm/<run>/ready/viz``  liveliness: subscribed, ready
- ``swarm/<run>/alive/channel``  liveliness of the channel; agents leave when it goes
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from rangeswarm.net.threadstate import keep_thread_state

T = TypeVar("T")
log = logging.getLogger(__name__)


LEASE_MS = 4000  # a hung peer is noticed in about 4 s (Zenoh's default lease is 10 s); a
# loaded machine stalls processes for a second now and then, which a 1 s lease took for deaths


def _base(config_file: str | None) -> zenoh.Config:
    """An empty config, or the JSON5 file given with --zenoh-config (TLS, credentials,
    access control, lease times...); the settings below are applied on top of it, and the
    lease is shortened to LEASE_MS unless the file sets its own."""
    if config_file is None:
        cfg = zenoh.Config()
    else:
        cfg = zenoh.Config.from_file(config_file)
        if json.loads(cfg.get_json("transport/link/tx/lease")) != 10_000:
            return cfg
    cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    return cfg


def router_config(listen: str, config_file: str | None = None) -> zenoh.Config:
    """The channel's session: a router listening on ``listen``, no multicast scouting."""
    cfg = _base(config_file)
    cfg.insert_json5("mode", json.dumps("router"))
    cfg.insert_json5("listen/endpoints", json.dumps([listen]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def client_config(connect: str, timeout_ms: int = 30_000,
                  config_file: str | None = None) -> zenoh.Config:
    """A client session that waits (retrying) up to ``timeout_ms`` for a late router."""
    cfg = _base(config_file)
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([connect]))
    cfg.insert_json5("connect/timeout_ms", str(timeout_ms))
    cfg.insert_json5("connect/exit_on_failure", "true")
    cfg.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": 500}))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    from rangeswarm.net.auth import apply_client_auth

    apply_client_auth(cfg)  # --auth: this process's credentials, from its environment
    return cfg


def publisher(session: zenoh.Session, key_expr: str, express: bool = True) -> zenoh.Publisher:
    """A publisher for what must not be lost: congestion control BLOCK.

    ``express`` sends each message at once instead of through Zenoh's batching queue.
    """
    return session.declare_publisher(
        key_expr, congestion_control=zenoh.CongestionControl.BLOCK, express=express
    )


MALFORMED = (ValueError, TypeError, OverflowError, RecursionError)  # what a decoder raises
LOGGED = 20  # rejected messages logged per kind and receiver (all are counted)


class Rejections:
    """Counts and logs the messages a decoder rejects: ``rejected`` in all and ``kinds``
    by ``WireError.kind`` (``garbage`` for other errors; the first LOGGED of each kind
    are logged); never raises. Safe to call from
    several Zenoh threads at once."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.rejected = 0
        self.kinds: Counter[str] = Counter()
        self._lock = threading.Lock()

    def decode(self, decode: Callable[[bytes, str], T], payload: bytes,
               key_expr: str) -> T | None:
        """``decode(payload, key_expr)``, or None (counted, logged) if it is malformed."""
        try:
            return decode(payload, key_expr)
        except MALFORMED as exc:
            kind = getattr(exc, "kind", "garbage")
            with self._lock:
                self.rejected += 1
                self.kinds[kind] += 1
                seen = self.kinds[kind]
            if seen <= LOGGED:  # a flood must not flood the log too: the counts say the rest
                log.warning("%s: rejected malformed message on %s: %s%s", self.what,
                            key_expr, exc, f" (further {kind} ones are only counted)"
                            if seen == LOGGED else "")
            return None


class Inbox(Generic[T]):
    """Zenoh samples -> a bounded asyncio queue of decoded, validated items.

    ``callback`` runs on a Zenoh thread and appends the payload to a pending list; once
    the pending weight reaches ``want`` (1 unless the consumer asks for more with
    ``want``) it wakes the event loop once, which moves them to the queue: one wake-up
    for a burst, or for a whole lockstep round. ``decode`` validates each payload with its
    key (a ValueError is counted in ``rejected`` and, by its ``kind``, in ``kinds``, and
    logged, never raised): on the loop, or with ``early`` already in the callback, so that
    the items of a round are checked while the loop waits for its last one (``decode``
    must then touch no state of the loop); a rejected item then weighs nothing. An item
    weighs ``weight(item)`` (early) or 1. At most ``maxsize`` payloads wait and
    ``maxsize`` items are queued; beyond that a message is dropped and counted in
    ``dropped`` (the lockstep protocol keeps only a few in flight).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, decode: Callable[[bytes, str], T],
                 maxsize: int, what: str, early: bool = False,
                 weight: Callable[[T], int] | None = None) -> None:
        self.loop = loop
        self.decode = decode  # (payload, key expression) -> item
        self.maxsize = maxsize
        self.queue: asyncio.Queue[T] = asyncio.Queue(maxsize)
        self.what = what
        self.early, self.weight = early, weight
        self.rejections = Rejections(what)
        self.dropped = 0
        self._pending: list[Any] = []  # items (early) or (payload, key) pairs
        self._lock = threading.Lock()
        self._woken = False
        self._want = 1
        self._load = 0  # weight pending

    def callback(self, sample: zenoh.Sample) -> None:
        keep_thread_state()
        item: Any = (sample.payload.to_bytes(), str(sample.key_expr))
        if self.early and (item := self._decode(*item)) is None:
            return
        with self._lock:
            if len(self._pending) >= self.maxsize:
                self.dropped += 1
                return
            self._pending.append(item)
            self._load += self.weight(item) if self.early and self.weight else 1
            if self._woken or self._load < self._want:
                return
            self._woken = True
        with contextlib.suppress(RuntimeError):  # a closed loop: the process is leaving
            self.loop.call_soon_threadsafe(self._drain)

    def want(self, count: int) -> None:
        """On the loop, before awaiting ``get`` on an empty queue: wake up only once the
        pending weight reaches ``count`` (at least 1; back to 1 at the next wake-up)."""
        with self._lock:
            self._want = max(1, count)
            if self._woken or self._load < self._want:
                return
            self._woken = True
        self.loop.call_soon(self._drain)

    @property
    def rejected(self) -> int:
        return self.rejections.rejected

    @property
    def kinds(self) -> Counter[str]:
        """Rejected messages by WireError.kind."""
        return self.rejections.kinds

    def _decode(self, payload: bytes, key_expr: str) -> T | None:
        return self.rejections.decode(self.decode, payload, key_expr)

    def _drain(self) -> None:
        with self._lock:
            pending, self._pending, self._woken, self._want = self._pending, [], False, 1
            self._load = 0
        for entry in pending:
            item = entry if self.early else self._decode(*entry)
            if item is None:
                continue
            try:
                self.queue.put_nowait(item)
            except asyncio.QueueFull:
                self.dropped += 1
                log.error("%s: queue full, dropped a message", self.what)

    async def get(self) -> T:
        return await self.queue.get()

    def handler(self) -> zenoh.handlers.Callback[zenoh.Sample]:
        """The subscriber handler: ``callback`` run directly on Zenoh's network thread
        (``indirect=False``, unstable in zenoh 1.10), which saves one thread hop per
        message over a plain Python callback."""
        return zenoh.handlers.Callback(self.callback, indirect=False)


class Direct(Generic[T]):
    """Zenoh samples handled on the Zenoh thread that brings them, with no hop into the
    event loop: for a lockstep agent the hop (self-pipe write, loop wake-up, queue, task
    switch) costs more CPU than the law itself (bench/bench_emulator.py).

    ``decode`` validates each payload with its key exactly as in ``Inbox`` (a ValueError
    is counted in ``rejected`` and ``kinds``, logged, never raised); ``handle`` then gets
    the item. Both run under ``lock``, which the process shares among its handlers and
    takes itself for anything else touching the same state. An exception escaping
    ``handle`` (a bug, not a malformed message) stops this handler and is passed to
    ``on_error`` on the event loop, so that the process fails loudly instead of hanging.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, decode: Callable[[bytes, str], T],
                 handle: Callable[[T], None], lock: threading.Lock, what: str,
                 on_error: Callable[[BaseException], None]) -> None:
        self.loop, self.decode, self.handle, self.lock = loop, decode, handle, lock
        self.what, self.on_error = what, on_error
        self.rejections = Rejections(what)
        self.failed = False

    @property
    def rejected(self) -> int:
        return self.rejections.rejected

    def callback(self, sample: zenoh.Sample) -> None:
        keep_thread_state()
        payload, key_expr = sample.payload.to_bytes(), str(sample.key_expr)
        with self.lock:
            if self.failed:
                return
            item = self.rejections.decode(self.decode, payload, key_expr)
            if item is None:
                return
            try:
                self.handle(item)
            except BaseException as exc:  # handed to the loop, raised there
                self.failed = True
                with contextlib.suppress(RuntimeError):
                    self.loop.call_soon_threadsafe(self.on_error, exc)

    def handler(self) -> zenoh.handlers.Callback[zenoh.Sample]:
        """``callback`` on Zenoh's network thread (``indirect=False``, as ``Inbox``)."""
        return zenoh.handlers.Callback(self.callback, indirect=False)


class Liveliness:
    """Liveliness tokens under a key expression -> the set of live keys and a change event."""

    def __init__(self, loop: asyncio.AbstractEventLoop,
                 on_gone: Callable[[str], None] | None = None) -> None:
        self.loop = loop
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.changed = asyncio.Event()
        self.on_gone = on_gone  # called on the loop when a token goes

    def callback(self, sample: zenoh.Sample) -> None:
        name, put = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
        with contextlib.suppress(RuntimeError):
            self.loop.call_soon_threadsafe(self._update, name, put)

    def _update(self, name: str, put: bool) -> None:
        if put:
            self.alive.add(name)
        else:
            self.alive.discard(name)
            self.gone.add(name)
            if self.on_gone is not None:
                self.on_gone(name)
        self.changed.set()

    async def wait_change(self) -> None:
        await self.changed.wait()
        self.changed.clear()
