"""rangeswarm.wire.mac: a tag binds a payload to its key, its key expression and its content;
children get only their own labels' keys; the keyed channel shell refuses what is not
tagged with the right key and bundles no process of the run sends."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh

from rangeswarm.channel.emulator import free_port
from rangeswarm.channel.shell import ChannelShell
from rangeswarm.net.bridge import loopback, router_config
from rangeswarm.wire.bundle import ReportBundle
from rangeswarm.wire.mac import KEYS_ENV, NO_MAC, RUN_KEY_ENV, TAG, Keys, Mac, MacError, derive
from rangeswarm.wire.messages import Report

KEY, OTHER = b"k" * 32, b"o" * 32
KE = "swarm/r/report/3"


def test_seal_open_round_trip_and_every_change_is_refused() -> None:
    sealed = Mac(KEY, KE).seal(b"payload")
    assert len(sealed) == len(b"payload") + TAG
    assert Mac(KEY, KE).open(sealed) == b"payload"
    for mac, payload in [
        (Mac(KEY, KE), b"payload"),  # no tag
        (Mac(KEY, KE), b""),
        (Mac(KEY, KE), b"x" + sealed[1:]),  # content changed
        (Mac(KEY, KE), sealed[:-1] + bytes([sealed[-1] ^ 1])),  # tag changed
        (Mac(OTHER, KE), sealed),  # another key (another run, another agent)
        (Mac(KEY, "swarm/r/report/4"), sealed),  # another key expression
        (Mac(KEY, "swarm/r/deliver/3"), sealed),  # a report passed off as a delivery
    ]:
        with pytest.raises(MacError) as err:
            mac.open(payload)
        assert err.value.kind == "forged"
    assert NO_MAC.open(b"payload") == NO_MAC.seal(b"payload") == b"payload"


def test_children_get_only_their_labels_and_the_env_is_consumed() -> None:
    run = Keys.generate()
    env = run.env(["3", "all"])
    assert run.master is not None and run.master.hex() not in env[KEYS_ENV]
    child = Keys.from_env(dict(env), pop=False)
    assert child is not None and child.key("3") == run.key("3") == derive(run.master, "3")
    with pytest.raises(KeyError):
        child.key("4")
    mine = dict(env)
    assert Keys.from_env(mine) is not None and KEYS_ENV not in mine  # popped
    assert Keys.from_env({}) is None
    shared = Keys.from_env({RUN_KEY_ENV: "ab" * 32})  # a deployment's master key
    assert shared is not None and shared.key("7") == derive(bytes.fromhex("ab" * 32), "7")
    for bad in ({KEYS_ENV: "3"}, {KEYS_ENV: "3=zz"}, {KEYS_ENV: "=00"}, {RUN_KEY_ENV: "x"}):
        with pytest.raises(ValueError):
            Keys.from_env(bad)


N = 6


@pytest.fixture
def keyed() -> Iterator[tuple[ChannelShell, Keys]]:
    """A keyed ChannelShell (N agents, the launcher made block 0-2 only)."""
    loop, keys = asyncio.new_event_loop(), Keys.generate()
    with zenoh.open(router_config(loopback(free_port()))) as session:
        sh = ChannelShell(session, "rtestmac", N, loop, keys=keys, gamma=1.0,
                          blocks=["0-2"])
        try:
            yield sh, keys
        finally:
            sh.close()
    loop.close()


def feed(shell: ChannelShell, tail: str, payload: bytes) -> None:
    sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload),
                             key_expr=f"swarm/rtestmac/report/{tail}")
    shell.reports.callback(sample)  # type: ignore[arg-type]
    shell.reports._drain()


def test_keyed_shell_takes_only_tagged_messages_of_the_runs_processes(
        keyed: tuple[ChannelShell, Keys]) -> None:
    shell, keys = keyed
    rep = Report(4, 0, (1.0, 2.0)).to_wire()
    bundle = ReportBundle.gather([Report(i, 0, (0.0, 0.0)) for i in range(3)]).to_wire()
    other = Keys.generate()
    feed(shell, "4", rep)  # no tag
    feed(shell, "4", other.mac("4", "swarm/rtestmac/report/4").seal(rep))  # another run's
    feed(shell, "4", keys.mac("3", "swarm/rtestmac/report/4").seal(rep))  # agent 3's key
    feed(shell, "0-2", bundle)  # no tag
    feed(shell, "3-5", keys.mac("3-5", "swarm/rtestmac/report/3-5").seal(bundle))  # no process
    feed(shell, "1", keys.mac("1", "swarm/rtestmac/report/1").seal(rep))  # agent 1 is bundled
    assert shell.rejected == {"forged": 4, "unexpected_bundle": 1, "unexpected_report": 1}
    assert shell.reports.queue.qsize() == 0
    feed(shell, "4", keys.mac("4", "swarm/rtestmac/report/4").seal(rep))
    feed(shell, "0-2", keys.mac("0-2", "swarm/rtestmac/report/0-2").seal(bundle))
    assert shell.reports.queue.qsize() == 2


def test_one_agent_per_process_refuses_every_bundle() -> None:
    loop = asyncio.new_event_loop()
    with zenoh.open(router_config(loopback(free_port()))) as session:
        shell = ChannelShell(session, "rtestmac", N, loop, gamma=1.0, blocks=[])
        try:
            bundle = ReportBundle.gather([Report(i, 0, (0.0, 0.0)) for i in (0, 1)]).to_wire()
            feed(shell, "0-1", bundle)
            assert shell.rejected == {"unexpected_bundle": 1}
            assert np.array_equal(shell._bundled, np.zeros(N, dtype=np.bool_))
        finally:
            shell.close()
    loop.close()


def test_a_flood_is_counted_whole_and_logged_briefly(caplog: pytest.LogCaptureFixture) -> None:
    from rangeswarm.net.bridge import LOGGED, Rejections

    rejections, mac = Rejections("agent 0"), Mac(KEY, KE)
    for _ in range(10 * LOGGED):
        assert rejections.decode(lambda b, _: mac.open(b), b"forged", KE) is None
    assert rejections.rejected == 10 * LOGGED and rejections.kinds == {"forged": 10 * LOGGED}
    assert len(caplog.records) == LOGGED
    assert "further forged ones are only counted" in caplog.records[-1].getMessage()
