"""A run's fault events, one schema for both clocks (summary.json ``events``; the real-time
clock's events.jsonl): ``{"kind", "agent", "step", "time", ...}``.

``agent`` is the 0-based id (None for the channel itself), ``step`` the step (under the
real-time clock the agent's own step, or a channel restart's nominal step), ``time`` the
seconds since the clock started (summary.json's ``epoch``, wall clock), then the kind's own
fields: a death's ``why``, a crash's ``restart``, a restart's ``position`` (and under a
send policy ``announced``, the next_k the fresh process is told), ...
"""

from __future__ import annotations

from typing import Any

KINDS = ("crash", "restart", "died", "rejoin", "token_gone", "channel_restart", "dropped")


def event(kind: str, agent: int | None, step: int, time: float, **extra: Any) -> dict[str, Any]:
    """One event; ``time`` in seconds since the clock started."""
    if kind not in KINDS:
        raise ValueError(f"event kind {kind!r} is not one of {KINDS}")
    return {"kind": kind, "agent": agent, "step": step, "time": round(time, 6), **extra}
