"""summary.json's ``recording``: what the run's recording holds, read back from its file the
way ``swarm review`` reads it, by a short child process (``python -m rangeswarm.viz.readback``:
the channel itself never imports rerun); without a file, what the recorder's exit says."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rangeswarm.channel.procs import Children


def recording_status(children: Children, steps: int, observer: Sequence[str],
                     run_dir: Path) -> dict[str, Any]:
    """Whether the recording holds every step of the run in ``run_dir`` (its steps.bin), else
    what it lacks; judged by the recorder's exit alone when there is no file to read (a
    live view only) or the reader could not run."""
    process = exit_status(children, steps)
    rrd = record_file(observer)
    held = None if rrd is None else children.read_back(rrd, run_dir)
    if held is None:
        return process
    got, lacks = held
    out: dict[str, Any] = {"complete": lacks is None,
                           "recorder_exit": process["recorder_exit"], "recorded_steps": got}
    if lacks is not None:
        why = process.get("lacks")
        out["lacks"] = lacks + (f"; the recorder: {why}" if why else "")
    return out


def record_file(observer: Sequence[str]) -> Path | None:
    """The .rrd an observer's arguments name (``--record FILE``), or None."""
    for j, arg in enumerate(observer):
        if arg == "--record" and j + 1 < len(observer):
            return Path(observer[j + 1])
        if arg.startswith("--record="):
            return Path(arg.partition("=")[2])
    return None


def exit_status(children: Children, steps: int) -> dict[str, Any]:
    """What the recorder's exit says of the recording."""
    obs = children.observer
    rc = obs.proc.returncode if obs is not None else None
    if children.observer_lost is not None:
        rc, done = children.observer_lost
        lacks = (f"at least steps {done}..{steps - 1} (the recorder exited with code {rc} "
                 f"after {done} of {steps} steps)") if done < steps else \
            f"its end (the recorder exited with code {rc} before the end record)"
    elif children.observer_stopped:
        lacks = "possibly its last steps (the recorder was stopped before it had finished)"
    elif rc != 0:
        lacks = f"possibly its last steps (the recorder exited with code {rc})"
    else:
        return {"complete": True, "recorder_exit": 0}
    return {"complete": False, "recorder_exit": rc, "lacks": lacks}
