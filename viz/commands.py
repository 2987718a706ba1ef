"""The viz side of the ``swarm`` CLI: recording a simulated trace, ``review`` and ``figures``.

Importing this module is cheap (no rerun, no matplotlib): they load when a command runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rangeswarm.runs.atomic import WriteFailed
from rangeswarm.viz.options import (
    VizError,
    add_figure_options,
    fraction,
    live_ports,
    path_text,
    record_path,
    viz_args,
    wants_recording,
)
from rangeswarm.viz.palette import MARGIN, MIN_TAIL

if TYPE_CHECKING:
    from rangeswarm.runs.trace import Trace
    from rangeswarm.viz.review import Recording


# summary keys that summary.json files written before them lack (not a difference)
LATER_KEYS = frozenset({"numerical_lost_edges"})


def record_trace(trace: Trace, run: str, args: argparse.Namespace, run_dir: Path) -> Path | None:
    """Record a finished (or partial) trace with the sinks the options ask for; the .rrd path.
    The file is written under a temporary name and renamed when whole; one that cannot be
    written (a full disk) is removed and reported as WriteFailed (rerun's own log lines
    about it are silenced unless RUST_LOG is set)."""
    if not wants_recording(args):
        return None
    os.environ.setdefault("RUST_LOG", "off")  # before rerun loads: our line says it all
    from rangeswarm.viz.recorder import Recorder
    from rangeswarm.viz.sinks import open_sinks
    from rangeswarm.wire.telemetry import EndRecord, records

    path = record_path(args, run_dir)
    tmp = None if path is None else path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open_sinks(run, tmp, args.live, args.viewer, live_ports(args)) as sinks:
            recorder = Recorder(sinks.stream, trace.scenario, run)
            for record in records(trace):
                recorder.log(record)
            done = trace.steps == trace.scenario.steps
            recorder.finish(EndRecord(trace.steps, "completed" if done else "partial"))
        if tmp is not None and path is not None:
            os.replace(tmp, path)
    except (RuntimeError, OSError) as exc:  # rerun's sinks raise RuntimeError
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise WriteFailed(path or run_dir, OSError(0, str(exc))) from None
    return path


def observer_args(args: argparse.Namespace, run_dir: Path) -> list[str]:
    """The arguments of ``swarm run``'s observer (``python -m rangeswarm.viz``) for these options.
    ``--live`` starts the viewer here, in the command's process, and tells this terminal its
    address and how to stop it (an observer's own output goes to its log); the observer
    streams to it."""
    out = viz_args(argparse.Namespace(**(vars(args) | {"live": False})), run_dir)
    if args.live:
        from rangeswarm.viz.sinks import start_live

        live = start_live(*live_ports(args))
        print(live.notice(), file=sys.stderr)
        out += ["--viewer", live.url]
    return out


def cmd_review(args: argparse.Namespace) -> int:
    from rangeswarm.runs.provenance import dumps
    from rangeswarm.runs.trace import format_summary
    from rangeswarm.viz.figures import load_trace
    from rangeswarm.viz.review import Recording, RecordingError, open_in_viewer, read_recording

    path = Path(args.path)
    if path.is_dir():
        not_a_run(path)
    if path.is_dir() and not (path / "session.rrd").is_file():
        # no recording (--no-record): the run directory's trace.npz or steps.bin
        recording = Recording(path=path, trace=load_trace(path), run="", beyond_gap=())
    elif path.is_dir() and any((path / f).is_file() for f in ("trace.npz", "steps.bin")):
        try:
            recording = check_against_run(path, read_recording(path))
        except RecordingError as exc:  # a recorder killed early: the run's own trace
            print(f"swarm: warning: {exc}; reviewing the directory's trace", file=sys.stderr)
            recording = Recording(path=path, trace=load_trace(path), run="", beyond_gap=())
    else:
        recording = read_recording(path)
    summary = recording.trace.summary()
    stored = stored_summary(recording.path)
    differ = sorted(k for k in summary if stored is not None and stored.get(k) != summary[k]
                    and (k in stored or k not in LATER_KEYS))
    run = recording.run or str((stored or {}).get("run", ""))
    if args.json:
        print(dumps(stored if stored is not None and not differ else summary), end="")
    else:
        print(f"{'run directory' if recording.path.is_dir() else 'recording'} "
              f"{recording.path}" + (f" (run {run})" if run else ""))
        print(format_summary(summary))
        names = recording.trace.scenario.names()
        per_agent = ", ".join(f"{n}: {e:.6g}" for n, e in
                              zip(names, summary["energy_per_agent"], strict=True))
        print(f"  energy per agent {per_agent}")
        if summary["steps"] < summary["planned_steps"]:
            print(f"  partial run: {summary['steps']} of {summary['planned_steps']} steps")
        for line in deaths(stored):
            print(line)
    if stored is not None and differ:
        source = "the run directory's trace" if recording.path.is_dir() else "the recording"
        print(f"swarm: warning: {source} and its summary.json differ in {', '.join(differ)}"
              f"; shown: what {source} holds", file=sys.stderr)
    if recording.salvaged is not None:
        print(f"swarm: warning: {recording.path} was cut short while being written; read its "
              f"first {recording.salvaged} bytes", file=sys.stderr)
    if recording.beyond_gap:
        print(f"swarm: warning: steps missing from the recording after step "
              f"{recording.trace.steps - 1}; ignored {len(recording.beyond_gap)} later steps",
              file=sys.stderr)
    if args.open:
        print(open_in_viewer(recording.path))
    return 0


def check_against_run(run_dir: Path, recording: Recording) -> Recording:
    """The recording of a run directory if it is that run's and agrees with its trace
    (trace.npz, else steps.bin); otherwise, with a warning, the directory's own trace: a
    session.rrd left by another run, or cut short, never passes for the directory's run."""
    from rangeswarm.runs.compare import compare_traces
    from rangeswarm.runs.trace import RunDirError
    from rangeswarm.viz.figures import load_trace
    from rangeswarm.viz.review import Recording

    try:
        trace = load_trace(run_dir)
        run = json.loads((run_dir / "summary.json").read_text()).get("run", "") \
            if (run_dir / "summary.json").is_file() else ""
    except (RunDirError, ValueError, AttributeError) as exc:
        print(f"swarm: warning: {run_dir}: {exc}; reviewing the recording alone",
              file=sys.stderr)
        return recording
    if isinstance(run, str) and run and recording.run and run != recording.run:
        why = f"it is of run {recording.run}, the directory's run is {run}"
    elif diff := compare_traces(recording.trace, trace, atol=0.0):
        why = f"it disagrees with the directory's trace ({diff[0]})"
    else:
        return recording
    print(f"swarm: warning: {recording.path}: {why}; reviewing the directory's trace",
          file=sys.stderr)
    return Recording(path=run_dir, trace=trace, run=run if isinstance(run, str) else "",
                     beyond_gap=())


def deaths(stored: dict[str, Any] | None) -> list[str]:
    """One line per agent that died during the run (summary.json's ``died`` events): when
    (its step, and seconds into the run) and why."""
    events = (stored or {}).get("events")
    out = []
    for e in events if isinstance(events, list) else []:
        if not isinstance(e, dict) or e.get("kind") != "died":
            continue
        at = e.get("time")
        when = f", {at:.3f} s into the run" if isinstance(at, int | float) else ""
        out.append(f"  agent {e.get('agent')} died at step {e.get('step')}{when}: "
                   f"{e.get('why', 'its liveliness token went')}")
    return out


def stored_summary(path: Path) -> dict[str, Any] | None:
    """The summary.json of the run directory ``path`` or holding the recording ``path``."""
    folder = path if path.is_dir() else path.parent
    try:
        stored = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return stored if isinstance(stored, dict) else None


def not_a_run(folder: Path) -> None:
    """Raise VizError saying what ``folder`` is and which command fits, unless it holds a
    run (trace.npz, steps.bin or session.rrd)."""

    if any((folder / name).is_file() for name in ("trace.npz", "steps.bin", "session.rrd")):
        return
    if (folder / "stress.json").is_file():
        lossy = sorted((folder / "reproducers").glob("*.toml"))
        replay = (f"; a saved trial replays with `swarm simulate {lossy[0]}`, whose run "
                  "directory `swarm figures` draws") if lossy else ""
        raise VizError(f"{folder}: a stress directory (stress.json), not a run directory: "
                       f"plot it with `swarm plot {folder}`{replay}")
    raise VizError(f"{folder}: not a run directory (no trace.npz, steps.bin or session.rrd)")


def cmd_figures(args: argparse.Namespace) -> int:

    run_dirs = [Path(d) for d in args.run_dir]
    for run_dir in run_dirs:
        if not run_dir.is_dir():
            raise NotADirectoryError(f"{run_dir}: not a run directory")
        not_a_run(run_dir)
    margin = None if args.full_horizon else args.margin
    out = None if args.out is None else Path(args.out)
    if out is not None and out.exists() and not out.is_dir():
        raise VizError(f"--out {out}: exists and is not a directory")
    if args.compare:
        if len(run_dirs) < 2:
            raise VizError("--compare: give two runs or more")
        from rangeswarm.viz.comparefig import write_comparison

        paths = write_comparison(run_dirs, out or run_dirs[0] / "figures", args.format,
                                 args.dpi, margin)
    else:
        from rangeswarm.viz.figures import write_figures

        if out is not None and len(run_dirs) > 1:
            names = [d.resolve().name for d in run_dirs]
            if len(set(names)) < len(names):
                raise VizError("--out with several runs: their directory names must differ")
        paths = [p for d in run_dirs for p in write_figures(
            d, out / d.resolve().name if out is not None and len(run_dirs) > 1 else out,
            args.format, args.dpi, margin)]
    for path in paths:
        print(path)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``review`` and ``figures`` on the ``swarm`` subcommand parser."""
    p = sub.add_parser("review", help="summarize (and open) a recording",
                       description="Print a run's summary computed from its Rerun recording "
                       "alone, checked against the summary.json beside it (a difference is "
                       "warned about), and optionally open it.")
    p.add_argument("path", help="an .rrd recording or a run directory (its session.rrd)")
    p.add_argument("--open", action="store_true", help="open it in the Rerun viewer")
    p.add_argument("--json", action="store_true",
                   help="print the run's summary.json, which the recording agrees with; a "
                   "recording without it (or differing from it): the summary computed from "
                   "the recording (steps, energy, lost edges, consensus, ...)")
    p.set_defaults(func=cmd_review)

    p = sub.add_parser("figures", help="write the paper's figures of a run (PNG, PDF, SVG)",
                       description="Write figures like the paper's Section V "
                       "(trajectories, G[0], x and y components, ranges, energy against fixed "
                       "ranges) from a run directory (trace.npz, else session.rrd); readable "
                       "from 2 to 1000 agents. With --compare, one figure comparing several "
                       "runs (docs/viz.md).")
    p.add_argument("run_dir", nargs="+", help="a run directory (several: each one's figures, "
                   "or with --compare one figure of them all)")
    p.add_argument("--out", type=path_text,
                   help="output directory (default RUN_DIR/figures; several runs: "
                   "OUT/<run directory name>; --compare: OUT/compare.F, default the first "
                   "run's figures directory)")
    add_figure_options(p, ["png"])
    p.add_argument("--compare", action="store_true",
                   help="one figure of all the runs: spread, energy, ranges, energy to "
                   "consensus")
    p.add_argument("--margin", type=fraction, default=MARGIN, metavar="F",
                   help=f"time axes end at the consensus step times 1 + F, at least "
                   f"{MIN_TAIL} steps later (default %(default)s)")
    p.add_argument("--full-horizon", action="store_true",
                   help="time axes to the last step K, not the consensus plus the margin")
    p.set_defaults(func=cmd_figures)
