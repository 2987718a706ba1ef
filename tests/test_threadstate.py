"""Zenoh's callback threads keep their Python thread state (rangeswarm.net.threadstate): what a
callback leaves in a thread-local is still there at the next callback on that thread, and
the GIL is still released between callbacks. Each case runs in a fresh process: Zenoh's
threads live as long as the process, so a state kept by an earlier test would stay kept."""

from __future__ import annotations

import json
import subprocess
import sys

MARKS = """
import json, sys, threading, time
import zenoh
from rangeswarm.net.bridge import client_config, loopback, publisher, router_config
from rangeswarm.channel.emulator import free_port
from rangeswarm.net.threadstate import keep_thread_state

keep, messages = sys.argv[1] == "keep", int(sys.argv[2])
local, seen, done = threading.local(), [], threading.Event()
counter, stop = [0], threading.Event()

def callback(_):
    if keep:
        keep_thread_state()
    seen.append(getattr(local, "mark", False))
    local.mark = True
    if len(seen) == messages:
        done.set()

def spin():  # runs only while no callback holds the GIL
    while not stop.is_set():
        counter[0] += 1

spinner = threading.Thread(target=spin)
spinner.start()
endpoint = loopback(free_port())
with zenoh.open(router_config(endpoint)) as router, zenoh.open(client_config(endpoint)) as c:
    sub = router.declare_subscriber("test/ts", zenoh.handlers.Callback(callback, indirect=False))
    pub = publisher(c, "test/ts")
    before = counter[0]
    for _ in range(messages):
        pub.put(b"x")
        time.sleep(0.002)
    assert done.wait(60), f"{len(seen)} of {messages} messages arrived"
    spun = counter[0] - before
    sub.undeclare()
stop.set()
spinner.join()
print(json.dumps({"seen": seen, "spun": spun}))
"""


def marks_seen(keep: bool, messages: int = 40) -> dict[str, object]:
    """For each message from a client to a router in a fresh process: whether its callback
    (on a Zenoh thread) found the mark a previous callback left on that thread; and how
    far a Python thread counted meanwhile."""
    out = subprocess.run([sys.executable, "-c", MARKS, "keep" if keep else "bare",
                          str(messages)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_callbacks_lose_their_thread_state_without_it() -> None:
    """The control: Zenoh alone gives every callback a fresh thread state."""
    seen = marks_seen(keep=False)["seen"]
    assert isinstance(seen, list) and not any(seen)


def test_kept_thread_state_survives_between_callbacks() -> None:
    seen = marks_seen(keep=True)["seen"]
    assert isinstance(seen, list)
    assert sum(seen) >= len(seen) - 8  # only each thread's first callback finds no mark


def test_gil_is_released_between_kept_callbacks() -> None:
    """A Python thread keeps running while the kept callbacks come (a callback that kept
    the GIL would stall it, and the run would not end)."""
    spun = marks_seen(keep=True, messages=20)["spun"]
    assert isinstance(spun, int) and spun > 0
