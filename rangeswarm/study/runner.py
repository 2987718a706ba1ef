"""A stress study end to end: the one implementation behind `swarm stress` and
``rs.stress_trials`` (docs/stress.md, docs/api.md).

``plan`` turns the options into a checked Sweep (the grid, every point validated, what
cannot fit in memory refused) before any work; ``run`` runs it, locally or on Dask, and
writes the reproducers and result files when given a directory; ``emulate`` replays the
first trials of every point through the emulator and compares. The command line adds
only its argument parsing and printing; the API only its keyword arguments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rangeswarm.model.policies import resolve
from rangeswarm.spec.limits import GENERATE_BYTES, require_memory, trace_bytes
from rangeswarm.study.journal import Recorded, run_journaled
from rangeswarm.study.stress import (
    CHUNK,
    TRIAL_COLUMNS,
    Emulate,
    Progress,
    StressResult,
    TrialResult,
    emulate_trials,
    run_points,
    stress_document,
    summary_rows,
    tidy_rows,
    write_outputs,
    write_reproducers,
)
from rangeswarm.study.sweep import Given, Sweep, SweepError, from_options
from rangeswarm.study.table import format_table


class StudyError(RuntimeError):
    """A study that could not run or whose emulated trials disagree: one line."""


@dataclass
class Study:
    """A finished stress run: its sweep, one StressResult per point (in grid order), the
    directory its files went to (None: none written) and the emulator's records."""

    sweep: Sweep
    points: list[StressResult]
    out: Path | None = None
    emulated: list[dict[str, Any]] = field(default_factory=list)
    run: dict[str, Any] = field(default_factory=dict)  # stress.json's run: host, time, Dask

    @property
    def trials(self) -> list[TrialResult]:
        """Every (point, policy, trial) row, in the order of trials.csv."""
        return [t for r in self.points for t in r.trials]

    def rows(self) -> list[dict[str, Any]]:
        """trials.csv's records (None where the file is empty)."""
        return tidy_rows(self.points)

    def summary(self) -> list[dict[str, Any]]:
        """summary.csv's records: one per (point, policy)."""
        return summary_rows(self.points)

    def document(self) -> dict[str, Any]:
        """stress.json without its provenance."""
        doc = stress_document(self.points, self.sweep.grid)
        return doc | ({"emulate": self.emulated} if self.emulated else {})

    def table(self) -> str:
        """The table `swarm stress` prints."""
        return format_table(self.points, self.sweep.grid)

    def to_frame(self) -> Any:
        """pandas: one row per (point, policy, trial), exactly trials.csv."""
        from rangeswarm.runs.tables import pandas

        return pandas().DataFrame(self.rows(), columns=list(TRIAL_COLUMNS))

    def summary_frame(self) -> Any:
        """pandas: one row per (point, policy), exactly summary.csv."""
        from rangeswarm.runs.tables import pandas

        return pandas().DataFrame(self.summary())

    def write(self, out: Path) -> None:
        """Write stress.json, summary.csv and trials.csv into ``out``."""
        extra = self.run | ({"emulate": self.emulated} if self.emulated else {})
        write_outputs(self.points, out, extra, axes=self.sweep.grid)


def plan(options: dict[str, Any], policies: str | Sequence[str] | None = None,
         params: Sequence[Given] = (), sweep_file: str | Path | None = None,
         batch: int | None = None, workers: int | None = None,
         scheduler: str | None = None) -> Sweep:
    """The checked sweep of these options (rangeswarm.study.sweep.from_options): SweepError
    for a bad grid, point or choice of cluster, TooLarge for a point whose batch cannot fit
    in memory."""
    check_cluster(workers, scheduler)
    sweep = from_options(options, policies, params, sweep_file)
    for point in sweep.points:  # refuse what cannot fit, and unknown policies, before any work
        require_memory(GENERATE_BYTES * point.agents ** 2
                       + min(point.trials, batch or CHUNK) * trace_bytes(point.agents,
                                                                        point.steps),
                       f"a stress run of {point.agents} agents and {point.steps} steps")
        for policy in point.policies:
            resolve(policy)
    return sweep


def check_cluster(workers: int | None, scheduler: str | None) -> None:
    """SweepError unless at most one of a private cluster and a scheduler is asked for."""
    if workers and scheduler:
        raise SweepError("--workers and --scheduler: give one of them")


def run(sweep: Sweep, out: Path | None = None, progress: Progress | None = None,
        workers: int | None = None, scheduler: str | None = None,
        batch: int | None = None, recorded: Recorded | None = None) -> Study:
    """Run every point (locally, on a private Dask cluster of ``workers`` processes, or on
    the scheduler at ``scheduler``); with ``out``, each finished batch goes to its journal
    (``recorded``: an interrupted run of it, resumed: only its missing trials run;
    rangeswarm.study.journal), then the reproducers and the files are written. Ctrl-C
    raises journal.Interrupted, saying what the journal keeps."""
    from rangeswarm.study.cluster import ClusterError  # imports no Dask

    extra: dict[str, Any] = {}
    try:
        if out is not None:
            results, extra = run_journaled(sweep, out, recorded, progress, batch, workers,
                                           scheduler)
        elif workers or scheduler:
            from rangeswarm.study.cluster import run_on_cluster

            results = run_on_cluster(sweep.points, progress, workers, scheduler, batch)
        else:
            results = run_points(sweep.points, progress, batch=batch or CHUNK)
    except ClusterError as exc:
        raise StudyError(str(exc)) from None
    study = Study(sweep, results, out, run=extra)
    if out is not None:
        for r in results:
            write_reproducers(r, out)
        study.write(out)
    return study


def emulate(study: Study, count: int, emulator: Emulate) -> list[dict[str, Any]]:
    """Replay the first ``count`` trials of every point and policy through ``emulator``
    (channel.emulate) into ``study.out/emulate``, rewrite the files with the records, and
    return the records of the runs that disagree with the simulator (empty: all agree)."""
    if study.out is None:
        raise StudyError("emulate: give an output directory for the emulated runs")
    grid = len(study.points) > 1
    records: list[dict[str, Any]] = []
    try:
        for i, r in enumerate(study.points):
            records += emulate_trials(r, study.out, count, emulator, point=i if grid else None)
    except RuntimeError as exc:  # channel.EmulationError: a child failed
        raise StudyError(f"the emulator failed: {exc}") from exc
    study.emulated = records
    study.write(study.out)
    return [r for r in records if not r["ok"]]


def disagreement(bad: dict[str, Any]) -> str:
    """The one line that names an emulated run disagreeing with the simulator."""
    where = f"point {bad['point']} " if "point" in bad else ""
    return (f"emulator disagrees with the simulator on {where}trial {bad['trial']} policy "
            f"{bad['policy']}: {bad['differences'][0]}")
