"""Container entrypoint: ``entrypoint.py channel|agent|viz`` -> the process's command line.

The whole configuration comes from environment variables (docs/deploy.md has the table),
so that one image and one compose file serve every host; this file is the only place that
maps them onto the command lines of ``python -m rangeswarm.channel``,
``python -m rangeswarm.agents`` and ``python -m rangeswarm.viz``. The agent id is
``SWARM_AGENT_ID`` when set, else the compose replica index (1-based, read from the
container's DNS name ``<project>-agents-<index>``) minus 1 plus ``SWARM_AGENT_ID_OFFSET``.
With ``SWARM_AGENTS_PER_CONTAINER=M`` an agent container
runs M agents in one process: ids ``M * (index - 1) + offset`` onwards (or
``SWARM_AGENT_ID`` onwards). The channel waits for the viz service's ready token
(``--wait-viz``) when ``SWARM_WAIT_VIZ`` is 1, as compose.yaml sets it when it runs viz.
"""

from __future__ import annotations

import os
import re
import socket
import struct
import sys
from collections.abc import Callable, Mapping

DEFAULTS = {
    "SWARM_RUN": "run",
    "SWARM_SCENARIO": "/scenarios/paper.toml",
    "SWARM_RUNS": "/runs",
    "SWARM_LISTEN": "tcp/0.0.0.0:7447",
    "SWARM_CONNECT": "tcp/channel:7447",
    "SWARM_AGENT_ID_OFFSET": "0",
    "SWARM_AGENTS_PER_CONTAINER": "1",
    "SWARM_WAIT_VIZ": "0",
}
ROLES = ("channel", "agent", "viz")


class EntrypointError(ValueError):
    """A missing or malformed setting; the message names the variable."""


def replica_index(name: str) -> int:
    """The replica number in a compose container name: ``proj-agents-3`` (compose v2) or
    ``proj_agents_3`` (v1), optionally followed by ``.network``."""
    match = re.search(r"[-_](\d+)$", name.split(".", 1)[0])
    if match is None:
        raise EntrypointError(
            f"cannot read a replica index from the container name {name!r}: set SWARM_AGENT_ID"
        )
    return int(match.group(1))


def _read_name(data: bytes, offset: int) -> tuple[str, int]:
    """A (possibly compressed) DNS name at ``offset``; returns it and the offset after it."""
    labels: list[str] = []
    end = -1
    for _ in range(128):  # bounded: a pointer loop cannot hang us
        length = data[offset]
        if length >= 0xC0:  # compression pointer
            if end < 0:
                end = offset + 2
            offset = ((length & 0x3F) << 8) | data[offset + 1]
        elif length == 0:
            return ".".join(labels), end if end >= 0 else offset + 1
        else:
            labels.append(data[offset + 1:offset + 1 + length].decode("ascii"))
            offset += 1 + length
    raise EntrypointError("malformed DNS answer")


def ptr_lookup(address: str, server: str, port: int = 53, timeout: float = 2.0) -> str:
    """Ask the DNS server ``server`` for the PTR name of IPv4 ``address``.

    Unlike ``socket.gethostbyaddr`` this skips /etc/hosts, where Docker maps the
    container's address to its hostname (the container id), not to its compose name.
    """
    qid = int.from_bytes(os.urandom(2), "big")
    labels = [*reversed(address.split(".")), "in-addr", "arpa"]
    question = b"".join(bytes([len(p)]) + p.encode("ascii") for p in labels) + b"\0"
    packet = struct.pack("!6H", qid, 0x0100, 1, 0, 0, 0) + question + struct.pack("!2H", 12, 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout)
        sock.sendto(packet, (server, port))
        data = sock.recv(4096)
    try:
        rid, flags, qdcount, ancount = struct.unpack("!4H", data[:8])
        if rid == qid and not flags & 0x000F:
            offset = 12
            for _ in range(qdcount):
                offset = _read_name(data, offset)[1] + 4
            for _ in range(ancount):
                offset = _read_name(data, offset)[1]
                rtype, _cls, _ttl, rdlength = struct.unpack("!2HIH", data[offset:offset + 10])
                offset += 10
                if rtype == 12:
                    return _read_name(data, offset)[0]
                offset += rdlength
    except (struct.error, IndexError, UnicodeDecodeError):
        raise EntrypointError(f"malformed DNS answer from {server}: set SWARM_AGENT_ID") from None
    raise EntrypointError(f"no PTR record for {address} from {server}: set SWARM_AGENT_ID")


def nameserver(resolv_conf: str = "/etc/resolv.conf") -> str:
    """The first nameserver of resolv.conf (127.0.0.11, Docker's embedded DNS, in compose
    networks)."""
    with open(resolv_conf) as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2 and parts[0] == "nameserver":
                return parts[1]
    raise EntrypointError(f"{resolv_conf}: no nameserver: set SWARM_AGENT_ID")


def own_dns_name() -> str:
    """The container's name as Docker's embedded DNS reports it for its own address."""
    return ptr_lookup(socket.gethostbyname(socket.gethostname()), nameserver())


def agent_id(env: Mapping[str, str], dns_name: Callable[[], str] = own_dns_name) -> int:
    def integer(var: str, text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise EntrypointError(f"{var}: must be an integer, got {text!r}") from None
        if value < 0:
            raise EntrypointError(f"{var}: must be >= 0, got {value}")
        return value

    if env.get("SWARM_AGENT_ID", "") != "":
        return integer("SWARM_AGENT_ID", env["SWARM_AGENT_ID"])
    offset = integer("SWARM_AGENT_ID_OFFSET", env["SWARM_AGENT_ID_OFFSET"])
    per = integer("SWARM_AGENTS_PER_CONTAINER", env.get("SWARM_AGENTS_PER_CONTAINER", "1"))
    return (replica_index(dns_name()) - 1) * per + offset


def agent_ids(env: Mapping[str, str], dns_name: Callable[[], str] = own_dns_name) -> list[int]:
    """The ids of an agent container: SWARM_AGENTS_PER_CONTAINER consecutive ids."""
    per = env.get("SWARM_AGENTS_PER_CONTAINER", "1")
    if not per.isdigit() or int(per) < 1:
        raise EntrypointError(f"SWARM_AGENTS_PER_CONTAINER: must be an integer >= 1, got {per!r}")
    first = agent_id(env, dns_name)
    return list(range(first, first + int(per)))


def flag(env: Mapping[str, str], var: str) -> bool:
    value = env[var].strip().lower()
    if value not in ("0", "1", "true", "false", "yes", "no", ""):
        raise EntrypointError(f"{var}: expected 0 or 1, got {env[var]!r}")
    return value in ("1", "true", "yes")


def command(role: str, environ: Mapping[str, str],
            dns_name: Callable[[], str] = own_dns_name) -> list[str]:
    """The argv that runs ``role`` with the settings in ``environ`` (defaults filled in)."""
    env = {**DEFAULTS, **{k: v for k, v in environ.items() if k.startswith("SWARM_")}}
    run_dir = f"{env['SWARM_RUNS'].rstrip('/')}/{env['SWARM_RUN']}"
    extra = ["--zenoh-config", env["SWARM_ZENOH_CONFIG"]] if env.get("SWARM_ZENOH_CONFIG") else []
    py = [sys.executable, "-m"]
    if role == "channel":
        wait = ["--wait-viz"] if flag(env, "SWARM_WAIT_VIZ") else []
        return [*py, "rangeswarm.channel", "--scenario", env["SWARM_SCENARIO"],
                "--listen", env["SWARM_LISTEN"], "--out", run_dir, *wait, *extra]
    if role == "agent":
        return [*py, "rangeswarm.agents", "--connect", env["SWARM_CONNECT"],
                "--scenario", env["SWARM_SCENARIO"], "--id",
                *map(str, agent_ids(env, dns_name)), *extra]
    if role == "viz":
        return [*py, "rangeswarm.viz", "--connect", env["SWARM_CONNECT"], "--run", env["SWARM_RUN"],
                "--record", f"{run_dir}/session.rrd", *extra]
    raise EntrypointError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(f"usage: entrypoint.py {{{'|'.join(ROLES)}}}", file=sys.stderr)
        return 2
    try:
        args = command(argv[0], os.environ)
    except (EntrypointError, OSError) as exc:
        print(f"entrypoint: {exc}", file=sys.stderr)
        return 2
    print("entrypoint: " + " ".join(args), file=sys.stderr, flush=True)
    os.execv(args[0], args)
    return 0  # not reached


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
