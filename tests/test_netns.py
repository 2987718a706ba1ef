"""The network-namespace harness: real Zenoh traffic between two namespaces over a veth
and a bridge, and nothing left behind afterwards, even when the test body fails."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from netns import NetnsError, Network, existing, ip, reap_stale

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90), pytest.mark.system("netns")]

SCRIPT = str(Path(__file__).with_name("netns_zenoh.py"))


@pytest.fixture(autouse=True)
def no_stale_namespaces() -> None:
    reap_stale()


def test_zenoh_router_and_client_talk_across_namespaces() -> None:
    before = existing()
    with Network(hosts=2) as net:
        assert set(net.made) - before == set(net.made)
        endpoint = f"tcp/{net.address(0)}:7447"  # a fresh network stack: no port clash
        router = net.popen(0, [sys.executable, SCRIPT, "router", endpoint],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert router.stdout is not None and router.stdin is not None
        assert router.stdout.readline().strip() == "ready"
        rx0, tx0 = net.counters(1)
        client = net.run(1, [sys.executable, SCRIPT, "client", endpoint], timeout=40)
        assert client.returncode == 0, client.stderr
        answer = json.loads(client.stdout)
        assert answer["pong"] == "pong:hello across the veth"
        assert len(answer["routers"]) == 1
        rx1, tx1 = net.counters(1)
        assert rx1 > rx0 and tx1 > tx0  # the bytes really went through the client's veth
        # The router's address does not exist in the client's namespace: it is remote.
        assert net.address(0) not in subprocess.run(
            ["ip", "-n", net.hosts[1], "addr"], capture_output=True, text=True).stdout
        router.stdin.close()
        assert router.wait(timeout=20) == 0
    assert existing() == before - set(net.hosts)


def test_no_router_no_connection() -> None:
    # Control: the same client fails when nothing listens at the far end of the veth.
    with Network(hosts=2) as net:
        endpoint = f"tcp/{net.address(0)}:7447"
        client = net.run(1, [sys.executable, SCRIPT, "client", endpoint, "1000"], timeout=40)
        assert client.returncode != 0
        assert "pong" not in client.stdout


def test_teardown_runs_after_a_failure_and_kills_processes() -> None:
    before = existing()
    with pytest.raises(RuntimeError, match="boom"), Network(hosts=3) as net:
        made = list(net.made)
        sleeper = net.popen(2, ["sleep", "600"])
        assert len(made) == 4 and set(made) <= existing()
        raise RuntimeError("boom")
    assert sleeper.poll() is not None
    assert existing() == before
    assert not set(made) & existing()


def test_failed_build_removes_what_it_made() -> None:
    before = existing()
    net = Network(hosts=2)
    net.hosts[1] = net.hosts[0]  # a duplicate name: the second `ip netns add` fails
    with pytest.raises(NetnsError), net:
        pass
    assert existing() == before


def test_reap_stale_removes_only_namespaces_of_dead_harness_processes() -> None:
    dead = "rsw4194305xabcdef-h0"  # above the largest pid_max (2**22): never alive
    alive = f"rsw{os.getpid()}xabcdef-sw"
    ip("netns", "add", dead)
    ip("netns", "add", alive)
    try:
        assert reap_stale() == [dead]
        assert alive in existing() and dead not in existing()
    finally:
        for name in (dead, alive):
            if name in existing():
                ip("netns", "del", name)
