"""The real-time channel's router session (channel.realtime), which it can close and
reopen (a channel restart)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import zenoh

from rangeswarm.channel.rtobserver import RtTelemetry
from rangeswarm.net.bridge import Inbox, Liveliness, publisher
from rangeswarm.net.keys import key
from rangeswarm.wire.bundle import block_name
from rangeswarm.wire.mac import Keys, sealer
from rangeswarm.wire.realtime import RtEnd, RtReport, RtStart


class RtRouter:
    """The channel's router session and everything declared on it. ``restart`` closes the
    session and opens a new one on the same endpoint (a channel restart fault): the agents'
    client sessions reconnect by themselves; what is published meanwhile is lost."""

    def __init__(self, opener: Callable[[], zenoh.Session], run: str, n: int,
                 ready: Liveliness, inbox: Inbox[RtReport], telemetry: RtTelemetry | None,
                 keys: Keys | None = None, viz_token: str | None = None,
                 blocks: list[tuple[int, int]] | None = None) -> None:
        """``opener``: opens the router session (channel.launch.Launch.open_router);
        ``blocks``: the packed processes' id blocks (first, last) that take one bundle per
        pass (``block_pubs``, ``block_seals``: in that order)."""
        self.opener, self.run, self.n, self.ready, self.inbox = opener, run, n, ready, inbox
        self.blocks = blocks or []
        names = [block_name(a, b) for a, b in self.blocks]
        self.block_seals = [sealer(keys, x, key(run, "rt", "deliver", x)) for x in names]
        self.viz_token = viz_token or key(run, "ready", "viz")  # the one that counts
        self.telemetry = telemetry
        self.seals = [sealer(keys, str(i), key(run, "rt", "deliver", i)) for i in range(n)]
        self._seal_start = sealer(keys, "all", key(run, "rt", "start"))
        self._seal_end = sealer(keys, "all", key(run, "rt", "end"))
        if telemetry is not None:
            telemetry.seal = sealer(keys, "telemetry", key(run, "telemetry"))
        self.viz = Liveliness(ready.loop)  # the observer's ready token
        self.session: zenoh.Session | None = None
        self.pubs: list[zenoh.Publisher] = []
        self.block_pubs: list[zenoh.Publisher] = []
        self._decl: list[Any] = []
        self._token: Any = None

    def open(self) -> None:
        s = self.session = self.opener()
        run = self.run
        self._decl = [s.liveliness().declare_subscriber(key(run, "ready", "agent", "**"),
                                                        self.ready.callback, history=True),
                      s.declare_subscriber(key(run, "rt", "report", "*"), self.inbox.handler())]
        self.pubs = [publisher(s, key(run, "rt", "deliver", i)) for i in range(self.n)]
        self.block_pubs = [publisher(s, key(run, "rt", "deliver", block_name(a, b)))
                           for a, b in self.blocks]
        self.start_pub = publisher(s, key(run, "rt", "start"))
        self.end_pub = publisher(s, key(run, "rt", "end"))
        if self.telemetry is not None:
            self._decl.append(s.liveliness().declare_subscriber(
                key(run, "ready", "viz", "**"), self.viz.callback, history=True))
            self.telemetry.pub = publisher(s, key(run, "telemetry"))
        # last: an agent that sees the token finds the report subscriber declared
        self._token = s.liveliness().declare_token(key(run, "alive", "channel"))

    @property
    def viz_ready(self) -> bool:
        """Whether the recorder's own ready token is declared."""
        return self.viz_token in self.viz.alive

    def put_start(self, start: RtStart) -> None:
        self.start_pub.put(self._seal_start.seal(start.to_wire()))

    def retire(self, steps: int) -> None:
        """Tell the agents to leave (RtEnd), and undeclare the channel's liveliness token."""
        self.end_pub.put(self._seal_end.seal(RtEnd(steps).to_wire()))
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def close(self) -> None:
        if self.session is None:
            return
        for d in self._decl:
            with contextlib.suppress(zenoh.ZError):
                d.undeclare()
        self._decl, self.pubs, self.block_pubs, self._token = [], [], [], None
        if self.telemetry is not None:
            self.telemetry.pub = None
        self.session.close()  # type: ignore[no-untyped-call]
        self.session = None

    def restart(self) -> None:
        self.close()
        self.open()
