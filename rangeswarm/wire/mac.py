"""Message authentication of a run: every message between the run's processes carries a
16-byte tag (keyed BLAKE2b) over its key expression and its content.

The launcher draws a random master key per run and derives one key per *label*
(``derive``): ``"<i>"`` for agent i's reports and deliveries, ``"<a>-<b>"`` for the bundles
of the packed process running agents a..b, ``"all"`` for what the channel sends every agent
(real-time start and end) and ``"telemetry"`` for the records the observer gets. A child
receives only the keys of its own labels, in its environment (``KEYS_ENV``; never on the
command line, never on the wire); the channel holds the master. A tag binds a message to
its run (one key per run), its key expression (a report cannot pass for a delivery, nor
agent i's message for agent j's) and its content; the step inside the content lets the
receivers refuse a replayed old message as out of step. A message whose tag does not
verify is refused with ``MacError`` (kind ``forged``) and counted by its receiver.
``NO_MAC`` (``swarm run --insecure``) adds and checks nothing.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from collections.abc import Iterable, Mapping

from rangeswarm.wire.messages import WireError

TAG = 16  # bytes of tag appended to every payload
KEYS_ENV = "RANGESWARM_KEYS"  # a child's keys: "label=hex,label=hex" (channel.procs)
RUN_KEY_ENV = "RANGESWARM_RUN_KEY"  # the master key in hex (deployments: docs/deploy.md)


class MacError(WireError):
    """A payload whose tag does not verify (absent, altered, another key or key)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, "forged")


def derive(master: bytes, label: str) -> bytes:
    """The 32-byte key of ``label`` under the run's master key."""
    return hashlib.blake2b(label.encode(), key=master, digest_size=32,
                           person=b"rangeswarm-key").digest()


class Mac:
    """Seals and opens the payloads of one key expression under one key. The key
    expression is hashed once (length-prefixed); each message then costs one copy of that
    state and one BLAKE2b update."""

    def __init__(self, key: bytes, key_expr: str) -> None:
        ke = key_expr.encode()
        self._h = hashlib.blake2b(len(ke).to_bytes(2, "big") + ke, key=key, digest_size=TAG)

    def tag(self, body: bytes) -> bytes:
        h = self._h.copy()
        h.update(body)
        return h.digest()

    def seal(self, body: bytes) -> bytes:
        return body + self.tag(body)

    def open(self, payload: bytes) -> bytes:
        """The body of a sealed payload, or MacError."""
        if len(payload) < TAG or not hmac.compare_digest(
                self.tag(payload[:-TAG]), payload[-TAG:]):
            raise MacError("message authentication failed (no or wrong tag)")
        return payload[:-TAG]


class NoMac:
    """The opt-out (``--insecure``): payloads travel as they are."""

    @staticmethod
    def seal(body: bytes) -> bytes:
        return body

    @staticmethod
    def open(payload: bytes) -> bytes:
        return payload


NO_MAC = NoMac()
Sealer = Mac | NoMac


class Keys:
    """Keys by label. The channel's Keys hold the master and derive any label; a child's
    hold only its own labels (``from_env``). ``None`` everywhere means no authentication."""

    def __init__(self, keys: Mapping[str, bytes], master: bytes | None = None) -> None:
        self._keys, self.master = dict(keys), master
        self._macs: dict[tuple[str, str], Mac] = {}

    @staticmethod
    def generate() -> Keys:
        return Keys({}, secrets.token_bytes(32))

    def key(self, label: str) -> bytes:
        if label not in self._keys:
            if self.master is None:
                raise KeyError(f"no key for {label!r} in this process")
            self._keys[label] = derive(self.master, label)
        return self._keys[label]

    def mac(self, label: str, key_expr: str) -> Mac:
        """The (cached) Mac of ``key_expr`` under ``label``'s key."""
        mac = self._macs.get((label, key_expr))
        if mac is None:
            mac = self._macs[label, key_expr] = Mac(self.key(label), key_expr)
        return mac

    def env(self, labels: Iterable[str]) -> dict[str, str]:
        """A child's environment entry holding the keys of ``labels`` only."""
        return {KEYS_ENV: ",".join(f"{lb}={self.key(lb).hex()}" for lb in labels)}

    @staticmethod
    def from_env(env: dict[str, str] | None = None, pop: bool = True) -> Keys | None:
        """This process's keys from its environment (removed from it with ``pop``, so that
        its own children do not inherit them): ``KEYS_ENV`` as set by the launcher, or
        ``RUN_KEY_ENV`` (a master key shared by a deployment's services); None if neither
        is set. Raises ValueError on a malformed value."""
        env = os.environ if env is None else env  # type: ignore[assignment]
        assert env is not None
        get = env.pop if pop else env.get
        text, master = get(KEYS_ENV, None), get(RUN_KEY_ENV, None)
        if master:
            try:
                return Keys({}, bytes.fromhex(master))
            except ValueError:
                raise ValueError(f"{RUN_KEY_ENV}: expected hex") from None
        if not text:
            return None
        keys = {}
        for part in text.split(","):
            label, sep, value = part.partition("=")
            try:
                keys[label] = bytes.fromhex(value)
            except ValueError:
                sep = ""
            if not sep or not label:
                raise ValueError(f"{KEYS_ENV}: expected label=hex entries")
        return Keys(keys)


def sealer(keys: Keys | None, label: str, key_expr: str) -> Sealer:
    """``keys.mac(label, key_expr)``, or NO_MAC without keys."""
    return NO_MAC if keys is None else keys.mac(label, key_expr)
