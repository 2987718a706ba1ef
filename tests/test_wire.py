"""The emulator's wire schema: round trips, and malformed payloads rejected and counted."""

from __future__ import annotations

import asyncio
import math
import threading
from dataclasses import dataclass

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rangeswarm.model.schedules import NO_NEXT
from rangeswarm.net.bridge import Direct, Inbox
from rangeswarm.wire.messages import (
    Delivery,
    PlainDelivery,
    Report,
    WireError,
    check_sender,
    decode,
    decode_delivery,
    decode_plain_delivery,
    decode_report,
    key_agent,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(agent=st.integers(0, 63), k=st.integers(0, 10**6), x=finite, y=finite,
       u=st.none() | st.tuples(finite, finite), d=st.none() | st.floats(0, 1e6),
       delta=st.none() | st.integers(1, 1000))
def test_report_round_trip(agent: int, k: int, x: float, y: float,
                           u: tuple[float, float] | None, d: float | None,
                           delta: int | None) -> None:
    control = None if u is None and k == 0 else np.array(u or (0.0, 0.0))
    next_k = k + delta if d is not None and delta is not None else NO_NEXT
    r = Report(agent, k, np.array([x, y]), control, d, next_k)
    back = decode_report(r.to_wire(), n=64)
    assert (back.agent, back.k, back.range, back.next_k) == (agent, k, d, next_k)
    np.testing.assert_array_equal(back.position, r.position)
    if control is None:
        assert back.control is None
    else:
        assert back.control is not None
        np.testing.assert_array_equal(back.control, control)


def sample_delivery(ack: bool = True) -> Delivery:
    return Delivery(
        k=7, senders=np.array([0, 2, 5]), positions=np.array([[1.0, 2.0], [-3.5, 1e-300],
                                                              [0.1, 0.2]]),
        next_k=np.array([8, 10, NO_NEXT]),
        acked=np.array([1, 3]) if ack else None,
        distance=np.array([0.5, 2.25]) if ack else None,
    )


@pytest.mark.parametrize("ack", [True, False])
def test_delivery_round_trip(ack: bool) -> None:
    d = sample_delivery(ack)
    back = decode_delivery(d.to_wire(), n=6)
    assert back.k == d.k
    for name in ("senders", "positions", "next_k"):
        np.testing.assert_array_equal(getattr(back, name), getattr(d, name))
    if ack:
        assert back.acked is not None and back.distance is not None
        np.testing.assert_array_equal(back.acked, [1, 3])
        np.testing.assert_array_equal(back.distance, [0.5, 2.25])
    else:
        assert back.acked is None and back.distance is None


def test_empty_delivery_round_trip() -> None:
    d = Delivery(0, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64))
    back = decode_delivery(d.to_wire(), n=4)
    assert back.senders.size == 0 and back.positions.shape == (0, 2)


def report_map(**changes: object) -> bytes:
    m: dict[str, object] = {"t": "report", "i": 1, "k": 3, "r": [1.0, 2.0], "u": [0.0, 0.1],
                            "d": 1.5, "n": 4}
    m.update(changes)
    return msgpack.packb({k: v for k, v in m.items() if v != "DROP"})


def delivery_map(**changes: object) -> bytes:
    m = msgpack.unpackb(sample_delivery().to_wire())
    m.update(changes)
    return msgpack.packb(m)


BAD_REPORTS = {
    "garbage bytes": b"\xc1\xff\x00garbage",
    "truncated": report_map()[:-3],
    "not a map": msgpack.packb([1, 2, 3]),
    "unknown kind": report_map(t="hello"),
    "id as string": report_map(i="1"),
    "id out of range": report_map(i=9),
    "negative step": report_map(k=-1),
    "bool step": report_map(k=True),
    "NaN position": report_map(r=[math.nan, 0.0]),
    "inf control": report_map(u=[0.0, math.inf]),
    "position of 3": report_map(r=[1.0, 2.0, 3.0]),
    "position as text": report_map(r="here"),
    "missing control": report_map(u=None),
    "negative range": report_map(d=-1.0),
    "NaN range": report_map(d=math.nan),
    "next not after k": report_map(n=3),
    "next without range": report_map(d=None),
    "a delivery": sample_delivery().to_wire(),
}

BAD_DELIVERIES = {
    "garbage bytes": b"\x93\x01",
    "empty": b"",
    "senders as list": delivery_map(**{"from": [0, 2, 5]}),
    "torn positions": delivery_map(r=b"\x00" * 20),
    "NaN position": delivery_map(r=np.array([[math.nan, 0], [0, 0], [0, 0]]).tobytes()),
    "lengths differ": delivery_map(n=np.array([8, 9], "<i8").tobytes()),
    "id out of range": delivery_map(**{"from": np.array([0, 2, 6], "<i4").tobytes()}),
    "repeated id": delivery_map(**{"from": np.array([2, 2, 5], "<i4").tobytes()}),
    "ids not increasing": delivery_map(**{"from": np.array([5, 2, 0], "<i4").tobytes()}),
    "next in the past": delivery_map(n=np.array([8, 7, 9], "<i8").tobytes()),
    "ack not a map": delivery_map(ack=[1, 2]),
    "negative distance": delivery_map(ack={"to": np.array([1], "<i4").tobytes(),
                                           "d": np.array([-1.0]).tobytes()}),
    "ack lengths": delivery_map(ack={"to": np.array([1, 3], "<i4").tobytes(),
                                     "d": np.array([1.0]).tobytes()}),
    "a report": report_map(),
    "negative sender": delivery_map(**{"from": np.array([-1, 2, 5], "<i4").tobytes()}),
    "inf position": delivery_map(r=np.array([[0, 0], [0, -math.inf], [0, 0]]).tobytes()),
    "NaN distance": delivery_map(ack={"to": np.array([1], "<i4").tobytes(),
                                      "d": np.array([math.nan]).tobytes()}),
    "inf distance": delivery_map(ack={"to": np.array([1], "<i4").tobytes(),
                                      "d": np.array([math.inf]).tobytes()}),
    "acked not increasing": delivery_map(ack={"to": np.array([3, 1], "<i4").tobytes(),
                                              "d": np.array([1.0, 1.0]).tobytes()}),
    "acked out of range": delivery_map(ack={"to": np.array([1, 6], "<i4").tobytes(),
                                            "d": np.array([1.0, 1.0]).tobytes()}),
}


@pytest.mark.parametrize("payload", BAD_REPORTS.values(), ids=BAD_REPORTS.keys())
def test_malformed_report_rejected(payload: bytes) -> None:
    with pytest.raises(WireError):
        decode_report(payload, n=6)


@pytest.mark.parametrize("payload", BAD_DELIVERIES.values(), ids=BAD_DELIVERIES.keys())
def test_malformed_delivery_rejected(payload: bytes) -> None:
    with pytest.raises(WireError):
        decode_delivery(payload, n=6)


@pytest.mark.parametrize("payload", BAD_DELIVERIES.values(), ids=BAD_DELIVERIES.keys())
def test_plain_decoder_rejects_the_same_way(payload: bytes) -> None:
    """The scalar agents' decoder (plain values, no numpy) refuses what the numpy one
    refuses, with the same kind and message."""
    with pytest.raises(WireError) as ref:
        decode_delivery(payload, n=6)
    with pytest.raises(WireError) as ours:
        decode_plain_delivery(payload, n=6)
    assert (ours.value.kind, str(ours.value)) == (ref.value.kind, str(ref.value))


def plain_values(d: Delivery) -> tuple[object, ...]:
    return (d.k, d.senders.tolist(), d.positions.tolist(), d.next_k.tolist(),
            None if d.acked is None else d.acked.tolist(),
            None if d.distance is None else d.distance.tolist())


@given(k=st.integers(0, 2**40), data=st.data(), ack=st.booleans(),
       mutate=st.none() | st.tuples(st.integers(0, 10**6), st.integers(0, 255)))
def test_plain_decoder_is_the_numpy_decoder(k: int, data: st.DataObject, ack: bool,
                                            mutate: tuple[int, int] | None) -> None:
    """On any delivery, valid or with one byte changed, both decoders agree: the same
    values (Delivery.plain converts exactly) or the same error."""
    n = 40
    senders = sorted(data.draw(st.sets(st.integers(0, n - 1), max_size=12)))
    acked = sorted(data.draw(st.sets(st.integers(0, n - 1), max_size=12)))
    floats = st.floats(width=64, allow_nan=False, allow_infinity=False)
    pos = data.draw(st.lists(floats, min_size=2 * len(senders), max_size=2 * len(senders)))
    dist = data.draw(st.lists(st.floats(0, 1e300), min_size=len(acked), max_size=len(acked)))
    nxt = data.draw(st.lists(st.integers(k + 1, 2**62), min_size=len(senders),
                             max_size=len(senders)))
    d = Delivery(k, np.array(senders, np.int64), np.array(pos).reshape(-1, 2),
                 np.array(nxt, np.int64), np.array(acked, np.int64) if ack else None,
                 np.array(dist) if ack else None)
    payload = bytearray(d.to_wire())
    if mutate is not None:
        payload[mutate[0] % len(payload)] = mutate[1]
    try:
        ref = decode_delivery(bytes(payload), n)
    except WireError as exc:
        with pytest.raises(WireError) as ours:
            decode_plain_delivery(bytes(payload), n)
        assert (ours.value.kind, str(ours.value)) == (exc.kind, str(exc))
        return
    plain = decode_plain_delivery(bytes(payload), n)
    assert isinstance(plain, PlainDelivery)
    assert plain == ref.plain()
    assert plain_values(ref) == (plain.k, list(plain.senders), [
        list(plain.positions[i:i + 2]) for i in range(0, len(plain.positions), 2)],
        list(plain.next_k), None if plain.acked is None else list(plain.acked),
        None if plain.distance is None else list(plain.distance))


def test_errors_name_the_field() -> None:
    with pytest.raises(WireError, match=r"r\[0\]: must be finite"):
        decode(report_map(r=[math.nan, 0.0]))
    with pytest.raises(WireError, match="i: must be an integer"):
        decode(report_map(i="1"))


@dataclass
class FakePayload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class FakeSample:
    payload: FakePayload
    key_expr: str = "swarm/test/report/0"


def test_inbox_counts_malformed_and_keeps_going() -> None:
    async def scenario() -> tuple[list[Report], int, int]:
        inbox: Inbox[Report] = Inbox(asyncio.get_running_loop(),
                                     lambda b, _: decode_report(b, 6), 64, "test")
        good = [Report(0, 0, np.array([1.0, 2.0])), Report(1, 0, np.array([3.0, 4.0]), None,
                                                           2.0, 5)]
        payloads = [*BAD_REPORTS.values(), good[0].to_wire(), *BAD_REPORTS.values(),
                    good[1].to_wire()]
        for p in payloads:
            inbox.callback(FakeSample(FakePayload(p)))  # type: ignore[arg-type]
        got = [await asyncio.wait_for(inbox.get(), 1.0) for _ in good]
        return got, inbox.rejected, inbox.queue.qsize()

    got, rejected, left = asyncio.run(scenario())
    assert [r.agent for r in got] == [0, 1] and got[1].range == 2.0
    assert rejected == 2 * len(BAD_REPORTS)
    assert left == 0


def test_inbox_bounded_drops_and_counts() -> None:
    async def scenario() -> tuple[int, int]:
        inbox: Inbox[Report] = Inbox(asyncio.get_running_loop(),
                                     lambda b, _: decode_report(b), 3, "test")
        for i in range(5):
            inbox.callback(FakeSample(FakePayload(Report(i, 0, np.zeros(2)).to_wire())))  # type: ignore[arg-type]
        await asyncio.sleep(0.01)
        return inbox.queue.qsize(), inbox.dropped

    assert asyncio.run(scenario()) == (3, 2)


def test_inbox_wakes_once_the_wanted_weight_is_pending() -> None:
    """``early``: payloads are decoded on arrival and a rejected one weighs nothing; the
    loop is woken (items queued) only once the pending weight reaches ``want``."""

    async def scenario() -> list[tuple[int, int]]:
        inbox: Inbox[Report] = Inbox(asyncio.get_running_loop(),
                                     lambda b, _: decode_report(b, 6), 64, "test",
                                     early=True, weight=lambda r: r.agent)
        inbox.want(5)
        seen = []
        for p in [Report(2, 0, np.zeros(2)).to_wire(), BAD_REPORTS["NaN position"],
                  Report(1, 0, np.zeros(2)).to_wire(), Report(2, 0, np.zeros(2)).to_wire()]:
            inbox.callback(FakeSample(FakePayload(p)))  # type: ignore[arg-type]
            await asyncio.sleep(0.01)
            seen.append((inbox.queue.qsize(), inbox.rejected))
        return seen

    # weights 2, 0 (rejected), 1: 3 < 5, nothing queued; then 2 more: all three queued
    assert asyncio.run(scenario()) == [(0, 0), (0, 1), (0, 1), (3, 1)]


def test_direct_handles_on_arrival_counts_malformed_and_fails_loudly() -> None:
    """Direct (the agents' handler): items handled in the callback itself, malformed ones
    counted; an exception in the handler reaches the loop and stops the handler."""

    async def scenario() -> tuple[list[int], int, list[BaseException]]:
        handled: list[int] = []
        errors: list[BaseException] = []

        def handle(r: Report) -> None:
            if r.agent == 3:
                raise RuntimeError("a bug in the step")
            handled.append(r.agent)

        direct: Direct[Report] = Direct(asyncio.get_running_loop(),
                                        lambda b, _: decode_report(b, 6), handle,
                                        threading.Lock(), "test", errors.append)
        for p in [Report(0, 0, np.zeros(2)).to_wire(), *BAD_REPORTS.values(),
                  Report(3, 0, np.zeros(2)).to_wire(), Report(1, 0, np.zeros(2)).to_wire()]:
            direct.callback(FakeSample(FakePayload(p)))  # type: ignore[arg-type]
            if not errors:
                assert handled == [0] or not handled  # handled at once, no loop needed
        await asyncio.sleep(0.01)
        return handled, direct.rejected, errors

    handled, rejected, errors = asyncio.run(scenario())
    assert handled == [0] and rejected == len(BAD_REPORTS)
    assert len(errors) == 1 and isinstance(errors[0], RuntimeError)


@pytest.mark.parametrize("tail", ["4", "04", "-1", "+1", "1.0", "", "x", "\u0661"])
def test_a_report_key_must_name_an_agent_plainly(tail: str) -> None:
    """Both clocks' report keys: an id outside 0..n-1, or not written as Python writes it
    (a leading zero or sign, another script's digits), is ``bad_id``."""
    with pytest.raises(WireError) as err:
        key_agent(f"swarm/run/report/{tail}", 4)
    assert err.value.kind == "bad_id"


def test_a_report_key_names_its_agent_and_only_its_own_report_passes() -> None:
    assert key_agent("swarm/run/rt/report/3", 4) == 3
    check_sender(3, 3, "swarm/run/rt/report/3")
    with pytest.raises(WireError) as err:
        check_sender(2, 3, "swarm/run/rt/report/3")
    assert err.value.kind == "impersonation"
