"""``swarm run --auth [--tls]``: Zenoh username/password authentication, access control
and TLS.

Per run, every process gets its own random credentials (user ``agent-<i>``, ``viz``),
handed to the child in its environment (``RANGESWARM_ZENOH_USER`` and
``RANGESWARM_ZENOH_PASSWORD``, never on the command line). The router (the channel's
session) reads them from a dictionary file that exists only while the session opens, and
applies access-control rules on what comes in from each user: agent i may publish (put,
delete) only on its own report key ``swarm/<run>/report/<i>`` (``swarm/<run>/rt/report/<i>``
under the real-time clock) and declare only its own ready token; the observer may publish
nothing under ``swarm/<run>``. The router refuses the rest (dropped at ingress), and a
client with wrong or no credentials cannot join. ``--tls`` makes the router listen on
``tls/127.0.0.1:PORT`` with a certificate signed by a CA made
for the run; clients trust that CA only.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import zenoh

from channel.bridge import key

USER_ENV, PASSWORD_ENV = "RANGESWARM_ZENOH_USER", "RANGESWARM_ZENOH_PASSWORD"
CA_ENV = "RANGESWARM_ZENOH_CA"  # --tls: the run's CA certificate, trusted by the clients
VIZ_USER = "viz"


def agent_user(i: int) -> str:
    return f"agent-{i}"


def apply_client_auth(cfg: zenoh.Config, env: dict[str, str] | None = None) -> None:
    """Add the usrpwd credentials and the TLS root CA found in the environment (if any)
    to a client config."""
    env = dict(os.environ) if env is None else env
    user, password = env.get(USER_ENV), env.get(PASSWORD_ENV)
    if user and password:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user,
                                                              "password": password}))
    if env.get(CA_ENV):
        cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(env[CA_ENV]))


@dataclass(frozen=True)
class Credentials:
    """One run's users and passwords, and the router's rules."""

    run: str
    n: int
    passwords: dict[str, str]
    realtime: bool = False  # the real-time clock's keys (swarm/<run>/rt/...)

    @staticmethod
    def generate(run: str, n: int, realtime: bool = False) -> Credentials:
        users = [agent_user(i) for i in range(n)] + [VIZ_USER, "channel"]
        return Credentials(run, n, {u: secrets.token_urlsafe(18) for u in users}, realtime)

    def env(self, user: str) -> dict[str, str]:
        """The child's environment entries for ``user``."""
        return {USER_ENV: user, PASSWORD_ENV: self.passwords[user]}

    def acl(self) -> dict[str, object]:
        """access_control: default allow, and per user a deny of everything it must not
        publish or declare (Zenoh key expressions cannot say "all but one")."""
        run, n = self.run, self.n
        rules, subjects, policies = [], [], []
        rt = ("rt",) if self.realtime else ()  # the real-time clock's key space
        shared = [key(run, *rt, "deliver", "**"), key(run, "telemetry"),
                  key(run, "alive", "**"), key(run, "ready", "viz")]
        if self.realtime:
            shared += [key(run, "rt", "start"), key(run, "rt", "end")]
        for user in [*(agent_user(i) for i in range(n)), VIZ_USER]:
            others = [j for j in range(n) if user != agent_user(j)]
            keys = [*shared, *(key(run, *rt, "report", j) for j in others)]
            tokens = [key(run, "ready", "agent", j) for j in others]
            if user == VIZ_USER:
                keys, tokens = [key(run, "**")], [key(run, "ready", "agent", "**")]
            rules += [
                {"id": f"{user}-put", "permission": "deny", "flows": ["ingress"],
                 "messages": ["put", "delete"], "key_exprs": keys},
                {"id": f"{user}-token", "permission": "deny", "flows": ["ingress"],
                 "messages": ["liveliness_token"], "key_exprs": tokens},
            ]
            subjects.append({"id": user, "usernames": [user]})
            policies.append({"rules": [f"{user}-put", f"{user}-token"], "subjects": [user]})
        return {"enabled": True, "default_permission": "allow", "rules": rules,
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
    ``tls/127.0.0.1:PORT`` endpoints; clients trust the CA named in ``RANGESWARM_ZENOH_CA``."""

    ca: Path
    cert: Path
    key: Path

    @staticmethod
    def generate(directory: Path) -> Tls:
        def openssl(*args: str) -> None:
            subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=directory)

        ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
        openssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
                "-subj", "/CN=rangeswarm run CA")
        openssl("req", *ec, "-keyout", "key.pem", "-out", "req.pem", "-subj", "/CN=localhost")
        (directory / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n"
                                           "basicConstraints=CA:FALSE\n")
        openssl("x509", "-req", "-in", "req.pem", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
                "-CAcreateserial", "-out", "cert.pem", "-days", "2", "-extfile", "ext.cnf")
        return Tls(directory / "ca.pem", directory / "cert.pem", directory / "key.pem")

    def router(self, cfg: zenoh.Config) -> None:
        cfg.insert_json5("transport/link/tls", json.dumps({
            "listen_certificate": str(self.cert), "listen_private_key": str(self.key)}))

    def env(self) -> dict[str, str]:
        return {CA_ENV: str(self.ca)}
