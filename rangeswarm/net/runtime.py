"""Zenoh's runtime configuration of a client process (``ZENOH_RUNTIME``).

Zenoh reads ``ZENOH_RUNTIME`` once, when its first session opens in a process; it sizes
its tokio runtimes (app, acc, tx, rx, net). An agent process or the recorder handles one
message at a time, so by default it runs them all on one worker thread (``ONE_WORKER``:
the other runtimes hand their work over to ``app``), which saves a third of Zenoh's CPU
per message in an agent and a fifth of the recorder's CPU per step here
(bench/bench_emulator.py). The channel, which routes every agent's messages, keeps
Zenoh's defaults: one thread there made it the bottleneck.

An agent process sets ``ZENOH_RUNTIME`` for itself, whatever it inherited, from (first
given wins) ``python -m rangeswarm.agents --zenoh-runtime VALUE``, the environment variable
``RANGESWARM_AGENT_ZENOH_RUNTIME`` (``AGENT_ENV``), or the default: ``ONE_WORKER`` for a
process with one subscriber (one agent, or one bundled block of agents), Zenoh's defaults
for a process with several (several blocks, or ``--no-bundle``): with one worker those
hung at the first step (their liveliness tokens went, tests/test_scale.py). The recorder
(``python -m rangeswarm.viz --zenoh-runtime VALUE``) has one subscriber: ``ONE_WORKER``
by default. An empty value means Zenoh's defaults. A value is checked here first (Zenoh
panics on a bad one). Nothing here imports zenoh.
"""

from __future__ import annotations

import os
import re

ONE_WORKER = ("(app: (worker_threads: 1), rx: (handover: app), tx: (handover: app), "
              "net: (handover: app), acc: (handover: app))")
AGENT_ENV = "RANGESWARM_AGENT_ZENOH_RUNTIME"

_NAME = r"(?:app|acc|tx|rx|net)"
_PARAM = rf"(?:worker_threads\s*:\s*[1-9]\d*|max_blocking_threads\s*:\s*[1-9]\d*|" \
         rf"handover\s*:\s*{_NAME})"
_ENTRY = rf"{_NAME}\s*:\s*\(\s*{_PARAM}(?:\s*,\s*{_PARAM})*\s*,?\s*\)"
_VALUE = re.compile(rf"\s*\(\s*{_ENTRY}(?:\s*,\s*{_ENTRY})*\s*,?\s*\)\s*")


def check(value: str) -> str:
    """``value`` if it is a ZENOH_RUNTIME Zenoh accepts (or empty), else ValueError."""
    if value and not _VALUE.fullmatch(value):
        raise ValueError(f"zenoh runtime {value!r}: expected e.g. {ONE_WORKER!r} (runtimes "
                         "app, acc, tx, rx, net; fields worker_threads, max_blocking_threads, "
                         "handover) or an empty value for Zenoh's defaults")
    return value


def apply(option: str | None = None, subscribers: int = 1,
          env: str | None = AGENT_ENV) -> str:
    """Set this process's ``ZENOH_RUNTIME`` (before Zenoh starts) as the module docstring
    says, for a process with that many ``subscribers``: ``option``, else the environment
    variable ``env`` (None: none), else the default; returns the value in force ("" for
    Zenoh's defaults)."""
    default = ONE_WORKER if subscribers == 1 else ""
    given = option if option is not None else os.environ.get(env, default) if env else default
    value = check(given)
    if value:
        os.environ["ZENOH_RUNTIME"] = value
    else:
        os.environ.pop("ZENOH_RUNTIME", None)
    return value
