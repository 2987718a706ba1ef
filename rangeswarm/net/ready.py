"""Ready tokens: the liveliness tokens by which a process says it is subscribed and ready
(``swarm/<run>/ready/agent/<i>``, ``swarm/<run>/ready/viz``), and by whose loss the
channel learns that an agent died.

A process started by ``swarm run`` gets a secret id in its environment (``READY_ENV``,
one per process, made for the run) and declares its tokens under it:
``ready/agent/<i>/<id>``, ``ready/viz/<id>``. The channel counts those tokens only, and
the router's allow-list lets a process's user declare exactly those keys. Another session,
even one holding that process's Zenoh user and password, can therefore neither start the
clock early (a recorder's token declared before the recorder subscribes) nor make a live
agent look dead (a token of the same name declared and dropped: Zenoh tells a DELETE to
the subscribers whenever any session drops a token of a key, even while another
session's token of that key is still declared). Agents and recorders started by hand or
by a deployment have no id and declare the plain keys, which ``serve`` counts.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass

from rangeswarm.net.keys import key

READY_ENV = "RANGESWARM_READY_ID"


def agent_token(run: str, i: int, secret: str | None = None) -> str:
    """The key of agent i's ready token: ``swarm/<run>/ready/agent/<i>[/<secret>]``."""
    return key(run, "ready", "agent", i, *([secret] if secret else []))


def viz_token(run: str, secret: str | None = None) -> str:
    """The key of the recorder's ready token: ``swarm/<run>/ready/viz[/<secret>]``."""
    return key(run, "ready", "viz", *([secret] if secret else []))


def own_secret() -> str | None:
    """This process's ready id, from the launcher (None: started by hand)."""
    return os.environ.get(READY_ENV) or None


@dataclass(frozen=True)
class ReadyIds:
    """The secret ready id of each Zenoh user of a run (agent processes, ``viz``)."""

    ids: dict[str, str]

    @staticmethod
    def generate(users: Iterable[str]) -> ReadyIds:
        return ReadyIds({u: secrets.token_hex(12) for u in users})

    def get(self, user: str) -> str | None:
        return self.ids.get(user)

    def env(self, user: str) -> dict[str, str]:
        """The child's environment entry for ``user`` (none for an unknown user)."""
        return {READY_ENV: self.ids[user]} if user in self.ids else {}
