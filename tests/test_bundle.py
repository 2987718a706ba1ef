"""The bundled wire (rangeswarm/wire/bundle.py): round trips, equality with the per-agent
messages, and every malformed or unfit bundle rejected and counted by the channel."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from rangeswarm.agents.packed import Outbox
from rangeswarm.agents.state import AgentState
from rangeswarm.channel.emulator import free_port
from rangeswarm.channel.shell import ChannelShell, Round
from rangeswarm.engine.world import World
from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.net.bridge import loopback, router_config
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.bundle import (
    DeliveryBundle,
    ReportBundle,
    decode_delivery_bundle,
    decode_report_bundle,
    id_blocks,
    parse_block,
)
from rangeswarm.wire.messages import Report, WireError, decode_delivery

N = 9


def reports(k: int, ids: range) -> list[Report]:
    rng = np.random.default_rng(k)
    out = []
    for i in ids:
        sends = i % 3 != 0
        out.append(Report(i, k, rng.normal(size=2), None if k == 0 else rng.normal(size=2) * 0.1,
                          float(rng.uniform(0.5, 2.0)) if sends else None,
                          k + 1 + i % 2 if sends else NO_NEXT))
    return out


@pytest.mark.parametrize("k", [0, 5])
def test_report_bundle_round_trip(k: int) -> None:
    rs = reports(k, range(3, 7))
    b = decode_report_bundle(ReportBundle.gather(rs[::-1], (("forged", 3),)).to_wire(), N)
    assert b.k == k and b.ids.tolist() == [3, 4, 5, 6]
    assert b.refused == (("forged", 3),)
    for row, r in enumerate(rs):
        assert b.positions[row].tolist() == list(r.position)
        assert (b.controls is None) if r.control is None else \
            b.controls is not None and b.controls[row].tolist() == list(r.control)
        assert bool(b.sends[row]) is r.sends and int(b.next_k[row]) == r.next_k
        assert float(b.ranges[row]) == (r.range or 0.0)


def test_outbox_publishes_once_every_agent_of_the_round_is_in() -> None:
    sent: list[bytes] = []
    box = Outbox(range(3, 6), sent.append)
    r0, r1 = reports(0, range(3, 6)), reports(1, range(3, 6))
    box.put(r0[0])
    box.put(r1[1])  # an agent already in the next round: held apart
    box.put(r0[2])
    assert not sent
    box.put(r0[1])
    assert len(sent) == 1 and decode_report_bundle(sent[0], N).k == 0
    box.put(r1[0])
    box.put(r1[2])
    assert len(sent) == 2 and decode_report_bundle(sent[1], N).ids.tolist() == [3, 4, 5]


@pytest.mark.parametrize("seed", range(3))
def test_split_bundles_equal_the_per_agent_deliveries(seed: int) -> None:
    """Uneven and non-contiguous groups, silent agents, empty segments: every agent's part
    of a bundle is exactly its per-agent Delivery (same arrays, same bytes)."""
    n = 40
    s = random_scenario(n, seed=seed, schedule="random:1-3", steps=5)
    rng = np.random.default_rng(seed)
    sent = rng.random(n) < 0.6
    air = World(s).transmit(sent, s.initial_ranges() * rng.uniform(0.2, 2.0, n),
                            rng.integers(1, 4, n))
    groups = [np.arange(0, 16), np.arange(16, 39), np.array([39]), np.array([2, 7, 30])]
    for ids, payload in zip(groups, air.bundles(groups), strict=True):
        b = decode_delivery_bundle(payload, n)
        assert b.ids.tolist() == ids.tolist()
        single = air.wire(ids)
        for j, d, wire in zip(ids.tolist(), b.split(), single, strict=True):
            assert d.to_wire() == wire == air.delivery_for(j).to_wire()
            assert decode_delivery(wire, n).k == d.k


def test_id_blocks_and_keys() -> None:
    assert id_blocks([5, 1, 2, 3, 9, 8]) == [(1, 3), (5, 5), (8, 9)]
    assert parse_block("2-4", 5) == (2, 4) and parse_block("0-0", 1) == (0, 0)
    for bad in ("4-2", "2-5", "-1-2", "a-b", "3", "2-", "02-4", "2-04", "²-4"):
        assert parse_block(bad, 5) is None


def bundle_map(**change: Any) -> dict[str, Any]:
    """A valid round-3 report bundle of agents 3..5 as a msgpack map, with changes."""
    m = msgpack.unpackb(ReportBundle.gather(reports(3, range(3, 6))).to_wire())
    m.update(change)
    return dict(m)


def f8(*v: float) -> bytes:
    return np.array(v, dtype="<f8").tobytes()


def i4(*v: int) -> bytes:
    return np.array(v, dtype="<i4").tobytes()


BAD_BUNDLES = [
    (b"\x93 not msgpack \xc1", "garbage"),
    (msgpack.packb({"t": "bundle?"}), "garbage"),
    (msgpack.packb(bundle_map(i=[3, 4, 5])), "wrong_type"),
    (msgpack.packb(bundle_map(k="3")), "wrong_type"),
    (msgpack.packb(bundle_map(r=f8(0, 0, math.nan, 0, 1, 1))), "non_finite"),
    (msgpack.packb(bundle_map(u=f8(0, 0, 0, math.inf, 0, 0))), "non_finite"),
    (msgpack.packb(bundle_map(i=i4(3, 4, 50))), "bad_id"),
    (msgpack.packb(bundle_map(i=i4(3, 4, 4))), "duplicate"),
    (msgpack.packb(bundle_map(i=i4(5, 4, 3))), "invalid"),
    (msgpack.packb(bundle_map(r=f8(0, 0, 1, 1))), "invalid"),  # 2 rows for 3 agents
    (msgpack.packb(bundle_map(u=None)), "invalid"),  # no controls at k > 0
    (msgpack.packb(bundle_map(d=f8(1, -1, 1))), "invalid"),
    (msgpack.packb(bundle_map(f=5)), "wrong_type"),
    (Report(3, 3, (0.0, 0.0), (0.0, 0.0)).to_wire(), "wrong_type"),  # a per-agent report
]


@pytest.mark.parametrize(("payload", "kind"), BAD_BUNDLES,
                         ids=[f"{i}-{kind}" for i, (_, kind) in enumerate(BAD_BUNDLES)])
def test_malformed_bundles_are_classified(payload: bytes, kind: str) -> None:
    with pytest.raises(WireError) as err:
        decode_report_bundle(payload, N)
    assert err.value.kind == kind


def test_malformed_delivery_bundles_are_rejected() -> None:
    n = 12
    s = random_scenario(n, seed=3, steps=4)
    air = World(s).transmit(np.ones(n, dtype=np.bool_), s.initial_ranges(),
                            np.ones(n, dtype=np.int64))
    (good,) = air.bundles([np.arange(4, 8)])
    m = msgpack.unpackb(good)
    assert decode_delivery_bundle(good, n).split()[0].k == 0
    at = np.frombuffer(m["at"], "<i4")
    segment = int(np.flatnonzero(np.diff(at) >= 2)[0])  # a row that received >= 2
    swapped = np.frombuffer(m["from"], "<i4").copy()
    a = int(at[segment])
    swapped[[a, a + 1]] = swapped[[a + 1, a]]
    own = np.frombuffer(m["from"], "<i4").copy()
    own[at[segment]] = 4 + segment
    for change, kind in [({"at": m["at"][:-4]}, "invalid"), ({"from": swapped.tobytes()},
                          "invalid"), ({"from": own.tobytes()}, "invalid"),
                         ({"n": np.zeros(len(m["n"]) // 8, "<i8").tobytes()}, "invalid"),
                         ({"r": b"\x00" * (len(m["r"]) - 8) + f8(math.nan)}, "non_finite"),
                         ({"i": i4(4, 5, 6, 99)}, "bad_id")]:
        with pytest.raises(WireError) as err:
            decode_delivery_bundle(msgpack.packb(m | change), n)
        assert err.value.kind == kind, change


@pytest.fixture
def shell() -> Iterator[ChannelShell]:
    """A ChannelShell on a real router session (loopback), for N agents, without message
    tags (the schema and the channel's own checks)."""
    loop = asyncio.new_event_loop()
    with zenoh.open(router_config(loopback(free_port()))) as session:
        sh = ChannelShell(session, "rtestbundle", N, loop, gamma=1.0)
        try:
            yield sh
        finally:
            sh.close()
    loop.close()


def feed(shell: ChannelShell, key: str, payload: bytes) -> None:
    """Through the channel's inbox exactly as a sample on ``key`` would go."""
    sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload),
                             key_expr=f"swarm/rtestbundle/report/{key}")
    shell.reports.callback(sample)  # type: ignore[arg-type]
    shell.reports._drain()


def test_channel_rejects_and_counts_hostile_bundles(shell: ChannelShell) -> None:
    """Schema kinds, and the channel's own checks: the move bound, the key's block; a valid
    bundle passes."""
    for payload, _ in BAD_BUNDLES:
        feed(shell, "3-5", payload)
    far = reports(3, range(3, 6))
    far[1] = Report(4, 3, (0.0, 0.0), (0.9, 0.9))  # |u| > gamma
    feed(shell, "3-5", ReportBundle.gather(far).to_wire())
    good = ReportBundle.gather(reports(3, range(3, 6))).to_wire()
    feed(shell, "4-6", good)  # agent 3 is outside the key's block
    feed(shell, "3-99", good)  # no such block
    expected: dict[str, int] = {}
    for _, kind in BAD_BUNDLES:
        expected[kind] = expected.get(kind, 0) + 1
    expected["too_far"] = 1
    expected["impersonation"] = 1
    expected["bad_id"] += 1
    assert shell.rejected == dict(sorted(expected.items()))
    assert shell.reports.queue.qsize() == 0
    feed(shell, "2-5", good)  # a subset of its block is fine
    assert shell.reports.queue.qsize() == 1


def test_unfit_bundles_are_refused_whole_and_counted(shell: ChannelShell) -> None:
    def take(k: int, ids: range, rnd: Round, down: np.ndarray | None = None,
             final: bool = False) -> bool:
        feed(shell, f"{ids[0]}-{ids[-1]}",
             ReportBundle.gather(reports(k, ids)).to_wire())
        item = shell.reports.queue.get_nowait()
        assert not isinstance(item, Report)
        return shell._take_bundle(item, 3, final, rnd,  # type: ignore[arg-type]
                                  np.zeros(N, dtype=np.bool_) if down is None else down)

    rnd = Round.empty(N)
    assert not take(4, range(0, 3), rnd)  # wrong step
    assert take(3, range(0, 3), rnd)
    assert not take(3, range(2, 5), rnd)  # agent 2 is in already: duplicate
    down = np.zeros(N, dtype=np.bool_)
    down[4] = True
    assert not take(3, range(3, 6), rnd, down)
    assert not take(3, range(6, 9), rnd, final=True)  # agents 7, 8 transmit after the end
    assert take(3, range(3, 9), rnd)
    assert rnd.got.all() and rnd.bundled.all() and len(rnd.bundles) == 2
    assert shell.unfit == {"wrong_step": 1, "duplicate": 1, "down": 1, "late_transmission": 1}
    assert shell.taken == {"bundle": 2}
    b = ReportBundle.gather(reports(3, range(3, 9)))
    assert rnd.positions[3:].tolist() == b.positions.tolist()
    assert rnd.sent[3:].tolist() == b.sends.tolist()


def test_agents_own_parts_drive_their_own_states() -> None:
    """A bundle's parts fed to independent AgentStates give the per-agent reports."""
    n = 10
    s = random_scenario(n, seed=4, schedule="random:1-2", steps=6)
    world = World(s)
    states = [AgentState(s, i) for i in range(n)]
    alone = [AgentState(s, i) for i in range(n)]
    for _ in range(5):
        b = ReportBundle.gather([a.report() for a in states])
        air = world.transmit(b.sends, b.ranges, b.next_k)
        parts = decode_delivery_bundle(air.bundles([np.arange(n)])[0], n).split()
        out = [a.on_delivery(d) for a, d in zip(states, parts, strict=True)]
        ref = [a.on_delivery(decode_delivery(w, n)) for a, w in zip(alone, air.wire(),
                                                                      strict=True)]
        assert [r.to_wire() for r in out] == [r.to_wire() for r in ref]
        world.advance(ReportBundle.gather(out).controls)  # type: ignore[arg-type]
    assert isinstance(parts[0], type(decode_delivery(air.wire()[0], n)))
    assert not isinstance(parts[0], DeliveryBundle)
