"""A run's recording read back from its .rrd, as ``swarm review`` reads it, so that
summary.json's ``recording`` says exactly what the recording lacks (not what the launcher
guesses from the recorder's exit). Run as a process by the channel (rangeswarm.channel
.recording), which never imports rerun."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rangeswarm.runs.trace import Trace

# the per-step arrays compared (``delivered`` is left out: a sparse one of a large run
# would have to be made dense, K N^2 bytes)
COMPARED = ("controls", "sent", "ranges", "energy", "lost", "dropped", "up")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal arrays, NaN matching NaN (a real-time run's silent agents have NaN ranges, a
    lost report NaN positions)."""
    return bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f" and b.dtype.kind == "f"))


def _disagreement(recorded: Trace, trace: Trace, steps: int) -> str | None:
    """The first array in which the recording's first ``steps`` steps differ from the
    run's, or None."""
    if not _same(recorded.positions[: steps + 1], trace.positions[: steps + 1]):
        return "positions"
    for name in COMPARED:
        a, b = np.asarray(getattr(recorded, name)), np.asarray(getattr(trace, name))
        if not _same(a[:steps], b[:steps]):
            return name
    return None


def read_back(rrd: Path, trace: Trace) -> tuple[int, str | None]:
    """(how many of the run's steps the recording holds, what it lacks: None if nothing)."""
    from rangeswarm.viz.instants import disagreement
    from rangeswarm.viz.review import read_recording

    try:
        recording = read_recording(rrd)
    except (OSError, ValueError) as exc:  # missing, unreadable, or without a scenario
        return 0, f"everything: {exc}"
    recorded = recording.trace
    got, want = min(recorded.steps, trace.steps), trace.steps
    name = _disagreement(recorded, trace, got)
    if name is None and recording.instants is not None:  # the views drawn from ``sent``
        name = disagreement(recording.instants, trace.sent, got)
    if name is not None:
        return 0, f"agreement with the run's trace ({name} differ)"
    if got < want:
        return got, f"steps {got}..{want - 1} (it holds {got} of the run's {want} steps)"
    return got, None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rangeswarm.viz.readback RRD RUN_DIR``: one JSON line, how many of the
    run's steps (its steps.bin) the recording holds and what it lacks (the channel runs it
    after a recorded run: summary.json's ``recording``)."""
    import json
    import sys

    from rangeswarm.engine.steplog import recover

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2:
        print("usage: python -m rangeswarm.viz.readback RRD RUN_DIR", file=sys.stderr)
        return 2
    try:
        trace = recover(Path(args[1]))
    except (OSError, ValueError) as exc:
        print(f"readback: error: {exc}", file=sys.stderr)
        return 2
    got, lacks = read_back(Path(args[0]), trace)
    print(json.dumps({"recorded_steps": got, "lacks": lacks}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
