"""Throw-away Linux network namespaces for multi-host tests (root and iproute2 needed).

``Network(hosts=k)`` makes k host namespaces and one switch namespace holding a bridge;
each host has one veth ``eth0`` into the bridge with the private address 10.200.0.(i+1)/24.
Every link and address lives inside namespaces made here, never in the caller's namespace,
and the namespaces have no route anywhere else: traffic between hosts crosses the veths
and the bridge and cannot leave. Interfaces are created directly inside their namespaces
(``ip link add ... netns NS``), so parallel runs never clash on names.

``Network`` is a context manager: on exit, even after a failure, it kills the processes
it started (their whole process groups) and deletes every namespace it made, which also
removes their veths and the bridge. Names carry a per-run prefix (``rsw<pid>x<hex>``), so
the teardown never touches namespaces it did not make; ``reap_stale`` removes those of a
harness process that was killed before its teardown ran.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import signal
import subprocess
from collections.abc import Sequence
from types import TracebackType
from typing import Any

SUBNET = "10.200.0"  # exists only inside the namespaces made here


class NetnsError(RuntimeError):
    """An ``ip`` command failed while building or tearing down a network."""


def ip(*args: str) -> str:
    """Run ``ip ARGS`` and return its stdout; raise NetnsError naming the command."""
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if proc.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc.stdout


def available() -> str | None:
    """None if ``ip netns`` can make namespaces here, else why not."""
    probe = f"rsw{os.getpid()}probe{secrets.token_hex(2)}"
    try:
        ip("netns", "add", probe)
    except (NetnsError, OSError) as exc:
        return str(exc)
    ip("netns", "del", probe)
    return None


class Network:
    """k host namespaces on one bridge; ``hosts[i]`` is a namespace name, ``address(i)``
    its private IPv4 address."""

    def __init__(self, hosts: int = 2) -> None:
        if not 1 <= hosts <= 200:
            raise ValueError("hosts: need 1 to 200")
        self.prefix = f"rsw{os.getpid()}x{secrets.token_hex(3)}"
        self.switch = f"{self.prefix}-sw"
        self.hosts = [f"{self.prefix}-h{i}" for i in range(hosts)]
        self.made: list[str] = []
        self.procs: list[subprocess.Popen[Any]] = []

    def address(self, host: int) -> str:
        return f"{SUBNET}.{host + 1}"

    def __enter__(self) -> Network:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _add(self, name: str) -> None:
        ip("netns", "add", name)
        self.made.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def _build(self) -> None:
        self._add(self.switch)
        ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        ip("-n", self.switch, "link", "set", "br0", "up")
        for i, host in enumerate(self.hosts):
            self._add(host)
            port = f"p{i}"
            ip("link", "add", "eth0", "netns", host, "type", "veth",
               "peer", "name", port, "netns", self.switch)
            ip("-n", self.switch, "link", "set", port, "master", "br0")
            ip("-n", self.switch, "link", "set", port, "up")
            ip("-n", host, "addr", "add", f"{self.address(i)}/24", "dev", "eth0")
            ip("-n", host, "link", "set", "eth0", "up")
            routes = ip("-n", host, "route", "show")
            if "default" in routes:  # never: nothing here may reach beyond the bridge
                raise NetnsError(f"{host}: unexpected default route: {routes!r}")

    def popen(self, host: int, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` inside host namespace ``host`` (own process group; the
        environment is inherited). The process is killed at teardown if still running."""
        proc = subprocess.Popen(["ip", "netns", "exec", self.hosts[host], *argv],
                                start_new_session=True, **kwargs)
        self.procs.append(proc)
        return proc

    def run(self, host: int, argv: Sequence[str], timeout: float = 30.0
            ) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` in host namespace ``host`` to completion, capturing text output."""
        return subprocess.run(["ip", "netns", "exec", self.hosts[host], *argv],
                              capture_output=True, text=True, timeout=timeout)

    def counters(self, host: int) -> tuple[int, int]:
        """(rx bytes, tx bytes) so far on host ``host``'s eth0."""
        stats = json.loads(ip("-n", self.hosts[host], "-j", "-s", "link", "show", "eth0"))
        return int(stats[0]["stats64"]["rx"]["bytes"]), int(stats[0]["stats64"]["tx"]["bytes"])

    def close(self) -> None:
        """Kill what was started here, then delete every namespace made here."""
        for proc in self.procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
            for pipe in (proc.stdin, proc.stdout, proc.stderr):
                if pipe is not None:
                    pipe.close()
        self.procs.clear()
        errors = []
        for name in reversed(self.made):
            try:
                ip("netns", "del", name)
            except NetnsError as exc:
                errors.append(str(exc))
        self.made.clear()
        if errors:
            raise NetnsError("; ".join(errors))


def existing() -> set[str]:
    """Names of the namespaces that exist now."""
    return {line.split()[0] for line in ip("netns", "list").splitlines() if line.strip()}


STALE = re.compile(r"^rsw(\d+)x[0-9a-f]{6}-(sw|h\d+)$")


def reap_stale() -> list[str]:
    """Delete namespaces left by a harness process that no longer exists (one killed
    before its teardown could run); return their names. Only names of this harness's
    pattern whose creator pid is dead are touched."""
    reaped = []
    for name in sorted(existing()):
        match = STALE.match(name)
        if match is None:
            continue
        try:
            os.kill(int(match.group(1)), 0)
        except ProcessLookupError:
            ip("netns", "del", name)
            reaped.append(name)
        except (PermissionError, OverflowError):
            continue  # alive (someone else's) or not a pid: leave it
    return reaped
