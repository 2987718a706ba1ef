"""``swarm run`` (unless ``--insecure``): Zenoh username/password authentication, an
allow-list access control, and ``--tls``.

Per run, every process gets its own random credentials (user ``agent-<i>``, or
``agents-<a>-<b>`` for a packed process, and ``viz``), handed to the child in its
environment (``RANGESWARM_ZENOH_USER`` and ``RANGESWARM_ZENOH_PASSWORD``, never on the
command line). The router (the channel's session) reads them from a dictionary file that
exists only while the session opens, and applies an allow-list, default deny: an agent
process may publish only on its own report keys (``swarm/<run>/report/<i>``, its block's
``report/<a>-<b>``; ``rt/report/<i>`` under the real-time clock), subscribe only to its own
delivery keys (its agents' and its block's, ``deliver/<a>-<b>`` or ``rt/deliver/<a>-<b>``,
and the real-time start and end), declare only its own ready tokens (under
its secret ready id, channel.ready) and watch the channel's liveliness; the observer may
only subscribe to the telemetry and declare its ready token. Anything else is dropped by
the router, and a client with wrong or no credentials cannot join. ``--tls`` makes the
router listen on ``tls/127.0.0.1:PORT`` with a certificate signed by a CA made for the run;
clients trust that CA only.
"""

from __future__ import annotations

import base64
import json
import os
import secrets
import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import zenoh

from rangeswarm.net.keys import key
from rangeswarm.net.ready import ReadyIds, agent_token, viz_token
from rangeswarm.wire.bundle import block_name

USER_ENV, PASSWORD_ENV = "RANGESWARM_ZENOH_USER", "RANGESWARM_ZENOH_PASSWORD"
CA_ENV = "RANGESWARM_ZENOH_CA"  # a CA certificate file trusted by the clients (deployments)
CA_PEM_ENV = "RANGESWARM_ZENOH_CA_PEM"  # --tls: the run's CA certificate itself, base64
VIZ_USER = "viz"


def process_user(ids: Sequence[int]) -> str:
    """The Zenoh user of the process running ``ids``: ``agent-<i>`` for one agent,
    ``agents-<a>-<b>`` for a packed block."""
    return f"agent-{ids[0]}" if len(ids) == 1 else f"agents-{block_name(ids[0], ids[-1])}"


def agent_user(i: int) -> str:
    return process_user((i,))


def apply_client_auth(cfg: zenoh.Config, env: dict[str, str] | None = None) -> None:
    """Add the usrpwd credentials and the TLS root CA found in the environment (if any)
    to a client config: the CA certificate itself (``CA_PEM_ENV``, what the launcher
    gives) or a file (``CA_ENV``)."""
    env = dict(os.environ) if env is None else env
    user, password = env.get(USER_ENV), env.get(PASSWORD_ENV)
    if user and password:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user,
                                                              "password": password}))
    if env.get(CA_PEM_ENV):
        cfg.insert_json5("transport/link/tls/root_ca_certificate_base64",
                         json.dumps(env[CA_PEM_ENV]))
    elif env.get(CA_ENV):
        cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(env[CA_ENV]))


def _allow(rule: str, flows: list[str], messages: list[str],
           keys: list[str]) -> dict[str, object]:
    return {"id": rule, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys}


@dataclass(frozen=True)
class Credentials:
    """One run's users and passwords, and the router's rules: a user per process
    (``process_user``) and one for the observer."""

    run: str
    blocks: tuple[tuple[int, ...], ...]  # the agent ids of each process
    passwords: dict[str, str]
    realtime: bool = False  # the real-time clock's keys (swarm/<run>/rt/...)
    ready: ReadyIds | None = None  # the processes' ready ids (channel.ready)

    @staticmethod
    def generate(run: str, blocks: int | Sequence[Sequence[int]],
                 realtime: bool = False, ready: ReadyIds | None = None) -> Credentials:
        """``blocks``: the ids of each agent process, or N for one agent per process;
        ``ready``: their ready ids (each user may declare only its own tokens)."""
        ids = tuple((i,) for i in range(blocks)) if isinstance(blocks, int) \
            else tuple(tuple(b) for b in blocks)
        users = [process_user(b) for b in ids] + [VIZ_USER, "channel"]
        return Credentials(run, ids, {u: secrets.token_urlsafe(18) for u in users}, realtime,
                           ready)

    def _secret(self, user: str) -> str | None:
        return self.ready.get(user) if self.ready is not None else None

    def env(self, user: str) -> dict[str, str]:
        """The child's environment entries for ``user``."""
        return {USER_ENV: user, PASSWORD_ENV: self.passwords[user]}

    def _agent_rules(self, user: str, ids: tuple[int, ...]) -> list[dict[str, object]]:
        """What the process of ``ids`` may do: publish its agents' reports (and its
        block's bundle), subscribe to their deliveries (and the real-time start and end),
        declare their ready tokens, and watch the channel's liveliness token."""
        run, rt = self.run, ("rt",) if self.realtime else ()
        block = [block_name(ids[0], ids[-1])] if len(ids) > 1 else []
        names: list[str | int] = [*ids, *block]
        # real time: a packed process reports per agent, and takes one bundle per pass
        pub = [key(run, *rt, "report", x) for x in (ids if self.realtime else names)]
        sub = [key(run, *rt, "deliver", x) for x in names]
        if self.realtime:
            sub += [key(run, "rt", "start"), key(run, "rt", "end")]
        alive = [key(run, "alive", "channel")]
        return [
            _allow(f"{user}-pub", ["ingress"], ["put"], pub),
            # the channel's subscriber on the report keys (report/*): without it the
            # client's publisher would believe nobody listens and drop its reports
            _allow(f"{user}-match", ["egress"], ["declare_subscriber"],
                   [key(run, *rt, "report", "*")]),
            _allow(f"{user}-sub", ["ingress"], ["declare_subscriber"], sub),
            _allow(f"{user}-get", ["egress"], ["put"], sub),
            _allow(f"{user}-token", ["ingress"], ["liveliness_token"],
                   [agent_token(run, i, self._secret(user)) for i in ids]),
            _allow(f"{user}-watch", ["ingress"],
                   ["declare_liveliness_subscriber", "liveliness_query"], alive),
            _allow(f"{user}-alive", ["egress"], ["liveliness_token", "reply"], alive),
        ]

    def acl(self) -> dict[str, object]:
        """access_control: an allow-list, everything else denied (both directions). The
        observer may subscribe to the telemetry and declare its ready token, nothing else."""
        run = self.run
        users = {process_user(b): self._agent_rules(process_user(b), b) for b in self.blocks}
        users[VIZ_USER] = [
            _allow("viz-sub", ["ingress"], ["declare_subscriber"], [key(run, "telemetry")]),
            _allow("viz-get", ["egress"], ["put"], [key(run, "telemetry")]),
            _allow("viz-token", ["ingress"], ["liveliness_token"],
                   [viz_token(run, self._secret(VIZ_USER))]),
        ]
        rules = [r for rs in users.values() for r in rs]
        subjects = [{"id": u, "usernames": [u]} for u in users]
        policies = [{"rules": [r["id"] for r in rs], "subjects": [u]} for u, rs in users.items()]
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": subjects, "policies": policies}

    @contextmanager
    def router(self, cfg: zenoh.Config) -> Iterator[zenoh.Config]:
        """``cfg`` with usrpwd and access control; the dictionary file lives (mode 0600)
        only until the caller has opened the session."""
        fd, path = tempfile.mkstemp(prefix="swarm-users-", suffix=".txt")
        try:
            with os.fdopen(fd, "w") as f:
                for user, password in self.passwords.items():
                    f.write(f"{user}:{password}\n")
            cfg.insert_json5("transport/auth/usrpwd", json.dumps({
                "user": "channel", "password": self.passwords["channel"],
                "dictionary_file": path}))
            cfg.insert_json5("access_control", json.dumps(self.acl()))
            yield cfg
        finally:
            os.unlink(path)


@dataclass(frozen=True)
class Tls:
    """A per-run certificate authority and a certificate for 127.0.0.1 (openssl), for
    ``tls/127.0.0.1:PORT`` endpoints, held in memory only: ``generate`` makes them in a
    temporary directory that it removes before it returns (the CA's private key is gone
    with it), the router takes the certificate and its key inline, and the clients the CA
    certificate, from ``RANGESWARM_ZENOH_CA_PEM`` (base64). Nothing is left on disk, even
    by a launcher killed with SIGKILL."""

    ca: bytes  # PEM: the CA certificate (public)
    cert: bytes  # PEM: the router's certificate
    key: bytes  # PEM: its private key

    @staticmethod
    def generate() -> Tls:
        with tempfile.TemporaryDirectory(prefix="swarm-tls-") as tmp:
            directory = Path(tmp)

            def openssl(*args: str) -> None:
                subprocess.run(["openssl", *args], check=True, capture_output=True,
                               cwd=directory)

            ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
            openssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days",
                    "2", "-subj", "/CN=rangeswarm run CA")
            openssl("req", *ec, "-keyout", "key.pem", "-out", "req.pem", "-subj",
                    "/CN=localhost")
            (directory / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n"
                                               "basicConstraints=CA:FALSE\n")
            openssl("x509", "-req", "-in", "req.pem", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
                    "-CAcreateserial", "-out", "cert.pem", "-days", "2", "-extfile",
                    "ext.cnf")
            return Tls(*((directory / f).read_bytes() for f in ("ca.pem", "cert.pem",
                                                                "key.pem")))

    def router(self, cfg: zenoh.Config) -> None:
        cfg.insert_json5("transport/link/tls", json.dumps({
            "listen_certificate_base64": _b64(self.cert),
            "listen_private_key_base64": _b64(self.key)}))

    def env(self) -> dict[str, str]:
        return {CA_PEM_ENV: _b64(self.ca)}


def _b64(pem: bytes) -> str:
    return base64.b64encode(pem).decode()
