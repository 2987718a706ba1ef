"""Child processes that leave when their launcher dies (also while they start up).

The launcher puts its pid in the child's environment (``PARENT_ENV``); ``watch_parent``
starts a daemon thread that polls ``os.getppid()``. Once the parent is gone (the child was
re-parented), the thread sends SIGTERM to its own process, so that it stops as it does on
a signal, and if the process is still there ``grace`` seconds later (blocked in a call that
a signal does not interrupt, such as a Zenoh session waiting for a router) it exits at once
with status 143. Without the variable (a process started by hand or by a deployment),
nothing is watched.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

PARENT_ENV = "RANGESWARM_PARENT"
POLL = 0.2  # seconds between checks of the parent
GRACE = 1.0  # seconds from the SIGTERM to the hard exit


def watch_parent(who: str, poll: float = POLL, grace: float = GRACE) -> bool:
    """Watch the launcher named by PARENT_ENV (removed from the environment); whether a
    watch was started."""
    value = os.environ.pop(PARENT_ENV, "")
    try:
        parent = int(value)
    except ValueError:
        return False

    def run() -> None:
        stop = threading.Event()
        while os.getppid() == parent:
            stop.wait(poll)
        print(f"{who}: launcher (pid {parent}) gone; stopping", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGTERM)
        stop.wait(grace)
        os._exit(143)

    threading.Thread(target=run, name="parent-watch", daemon=True).start()
    return True
