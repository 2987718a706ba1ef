"""A run's recording read back from its .rrd, as ``swarm review`` reads it, so that
summary.json's ``recording`` says exactly what the recording lacks (not what the launcher
guesses from the recorder's exit)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.trace import Trace

# the per-step arrays compared (``delivered`` is left out: a sparse one of a large run
# would have to be made dense, K N^2 bytes)
COMPARED = ("controls", "sent", "ranges", "energy", "lost", "dropped", "up")


def _disagreement(recorded: Trace, trace: Trace, steps: int) -> str | None:
    """The first array in which the recording's first ``steps`` steps differ from the
    run's, or None."""
    if not np.array_equal(recorded.positions[: steps + 1], trace.positions[: steps + 1]):
        return "positions"
    for name in COMPARED:
        a, b = np.asarray(getattr(recorded, name)), np.asarray(getattr(trace, name))
        if not np.array_equal(a[:steps], b[:steps]):
            return name
    return None


def read_back(rrd: Path, trace: Trace) -> tuple[int, str | None]:
    """(how many of the run's steps the recording holds, what it lacks: None if nothing)."""
    from rangeswarm.viz.review import read_recording

    try:
        recorded = read_recording(rrd).trace
    except (OSError, ValueError) as exc:  # missing, unreadable, or without a scenario
        return 0, f"everything: {exc}"
    got, want = min(recorded.steps, trace.steps), trace.steps
    if (name := _disagreement(recorded, trace, got)) is not None:
        return 0, f"agreement with the run's trace ({name} differ)"
    if got < want:
        return got, f"steps {got}..{want - 1} (it holds {got} of the run's {want} steps)"
    return got, None


def record_file(observer: Sequence[str]) -> Path | None:
    """The .rrd an observer's arguments name (``--record FILE``), or None."""
    for j, arg in enumerate(observer):
        if arg == "--record" and j + 1 < len(observer):
            return Path(observer[j + 1])
        if arg.startswith("--record="):
            return Path(arg.partition("=")[2])
    return None


def status(process: dict[str, Any], rrd: Path | None, trace: Trace | None) -> dict[str, Any]:
    """summary.json's ``recording``: ``process`` (what the recorder's exit says), checked
    against the .rrd itself when there is one."""
    if rrd is None or trace is None:
        return process
    got, lacks = read_back(rrd, trace)
    out: dict[str, Any] = {"complete": lacks is None,
                           "recorder_exit": process["recorder_exit"], "recorded_steps": got}
    if lacks is not None:
        why = process.get("lacks")
        out["lacks"] = lacks + (f"; the recorder: {why}" if why else "")
    return out
