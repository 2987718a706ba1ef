"""Zenoh's callback threads keep their Python thread state (rangeswarm.threadstate): what a
callback leaves in a thread-local is still there at the next callback on that thread, and
the GIL is still released between callbacks."""

from __future__ import annotations

import threading
import time

import zenoh

from rangeswarm.channel.bridge import client_config, loopback, publisher, router_config
from rangeswarm.channel.emulator import free_port
from rangeswarm.threadstate import keep_thread_state


def marks_seen(keep: bool, messages: int = 40) -> list[bool]:
    """For each message from a client to a router in this process: whether its callback
    (on a Zenoh thread) found the mark a previous callback left on that thread."""
    local = threading.local()
    seen: list[bool] = []
    done = threading.Event()

    def callback(_: zenoh.Sample) -> None:
        if keep:
            keep_thread_state()
        seen.append(getattr(local, "mark", False))
        local.mark = True
        if len(seen) == messages:
            done.set()

    endpoint = loopback(free_port())
    with zenoh.open(router_config(endpoint)) as router, \
            zenoh.open(client_config(endpoint)) as client:
        sub = router.declare_subscriber("test/ts", zenoh.handlers.Callback(
            callback, indirect=False))
        pub = publisher(client, "test/ts")
        for _ in range(messages):
            pub.put(b"x")
            time.sleep(0.002)
        assert done.wait(30), f"{len(seen)} of {messages} messages arrived"
        sub.undeclare()  # type: ignore[no-untyped-call]
    return seen


def test_callbacks_lose_their_thread_state_without_it() -> None:
    """The control: Zenoh alone gives every callback a fresh thread state."""
    assert not any(marks_seen(keep=False))


def test_kept_thread_state_survives_between_callbacks() -> None:
    seen = marks_seen(keep=True)
    assert sum(seen) >= len(seen) - 8  # only each thread's first callback finds no mark


def test_gil_is_released_between_kept_callbacks() -> None:
    """The main thread keeps running Python while the callbacks come (a callback that kept
    the GIL would stall it: the count below would not move)."""
    counter = [0]
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            counter[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    try:
        before = counter[0]
        marks_seen(keep=True, messages=20)
        assert counter[0] > before
    finally:
        stop.set()
        t.join()
