"""Python thread states kept on the threads of a native library that call into Python.

Zenoh runs its callbacks on its own threads, taking the GIL with ``PyGILState_Ensure`` and
giving it back with ``PyGILState_Release``. On a thread without a Python thread state of
its own, that pair creates and destroys one around every callback. ``keep_thread_state``,
called first thing in a callback, makes one unmatched ``PyGILState_Ensure`` on each such
thread, once: the state then lives as long as the thread, and the GIL is still released
after every callback (by the library's own Release). A Zenoh echo client spends about a
fifth less CPU per message with it (bench/bench_emulator.py, agents and channel).
"""

from __future__ import annotations

import ctypes
import threading

_kept = threading.local()  # per thread state: set once the state is kept


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state from this call on (idempotent)."""
    if not getattr(_kept, "held", False):
        ctypes.pythonapi.PyGILState_Ensure()
        _kept.held = True
