"""The key space of a run (docs/semantics.md §9): every key lives under ``swarm/<run>/``."""

from __future__ import annotations


def key(run: str, *parts: str | int) -> str:
    """``swarm/<run>/<part>/...``, e.g. ``key(run, "report", 3)``."""
    return "/".join(["swarm", run, *(str(p) for p in parts)])
