"""The journal of a stress run, ``DIR/journal.jsonl`` (docs/stress.md, "Interrupted runs").

Its first line records the run: the points and axes of the sweep, the rangeswarm version
and the SHA-256 of its sources, the start time. Each session (a process that runs some of
it) adds a ``session`` line, then one line per finished trial (a row of trials.csv before
its reproducer path), written and flushed to disk as each batch ends. An interrupted run
keeps every finished batch; ``swarm stress --resume DIR`` reads the journal (a torn last
line, from a process killed while writing, is dropped), runs only the missing trials and
writes the files of an uninterrupted run, row for row: each trial keeps its seed and the
simulator is exact per scenario, whatever the batches. It refuses a directory whose run
differs from the one it would run, or was started by other rangeswarm code.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import IO, Any

from rangeswarm.runs.provenance import code_digest, command_line, now, version
from rangeswarm.runs.rundir import check_private
from rangeswarm.study.audit import Edge
from rangeswarm.study.stress import (
    CHUNK,
    Batch,
    Grid,
    Key,
    Progress,
    StressConfig,
    StressResult,
    TrialResult,
    run_points,
)
from rangeswarm.study.sweep import Sweep, check_point

NAME = "journal.jsonl"
FORMAT = 1
TRIAL_FIELDS = tuple(f.name for f in fields(TrialResult))


class JournalError(ValueError):
    """A journal that cannot be resumed: one line for the user."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a journaled run: ``kept`` of ``total`` trial runs are in the journal."""

    def __init__(self, kept: int, total: int) -> None:
        super().__init__(f"{kept} of {total} trial runs kept")
        self.kept, self.total = kept, total


@dataclass
class Recorded:
    """What a journal holds: the run, the sessions so far and the finished trials."""

    header: dict[str, Any]
    sweep: Sweep
    done: dict[Key, TrialResult] = field(default_factory=dict)
    sessions: list[dict[str, Any]] = field(default_factory=list)  # each with its "trials"
    end: int = 0  # bytes up to the end of the last whole line


def header(sweep: Sweep) -> dict[str, Any]:
    """The first line of a new journal."""
    return {"journal": FORMAT, "rangeswarm": version(), "code": code_digest(),
            "started": now(), "axes": list(sweep.axes), "grid": asdict(sweep.grid),
            "points": [asdict(p) for p in sweep.points]}


def encode(point: int, row: TrialResult) -> dict[str, Any]:
    return {"point": point, **asdict(row)}


def decode(record: dict[str, Any]) -> tuple[Key, TrialResult]:
    """(key, row) of a trial line; KeyError, TypeError or ValueError if it is not one."""
    if set(record) != {"point", *TRIAL_FIELDS}:
        raise ValueError("not a trial record")
    values = {k: record[k] for k in TRIAL_FIELDS}
    if values["first_lost"] is not None:
        values["first_lost"] = Edge(*values["first_lost"])
    row = TrialResult(**values)
    return (int(record["point"]), row.policy, row.trial), row


def _sweep(head: dict[str, Any], where: str) -> Sweep:
    """The recorded sweep, validated again like a new one."""
    try:
        points = tuple(StressConfig(**{**p, "policies": tuple(p["policies"])})
                       for p in head["points"])
        axes = tuple(head["axes"])
        g = head.get("grid") or {"axes": axes}  # how the points were made (labels, zips)
        grid = Grid(tuple(g["axes"]), tuple(g.get("labels", ())),
                    tuple(tuple(z) for z in g.get("zipped", ())),
                    tuple((str(k), str(v)) for k, v in g.get("relative", ())))
        for i, cfg in enumerate(points):
            check_point(cfg, f"point {i}")
    except (KeyError, TypeError, ValueError) as exc:
        raise JournalError(f"{where}: the recorded run is not readable: {exc}") from None
    if not points:
        raise JournalError(f"{where}: the recorded run has no points")
    return Sweep(points, axes, grid)


def read(out: Path) -> Recorded:
    """The journal of ``out``; JournalError if there is none or a line (not the last) is
    damaged. A last line without its newline is a torn write: left out."""
    where = f"--resume {out}"
    path = out / NAME
    if out.is_dir():
        check_private(out, where)  # RunDirError: another user's, or writable by others
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise JournalError(f"{where}: no {NAME} (not a stress run directory)") from None
    except OSError as exc:
        raise JournalError(f"{where}: cannot read {NAME}: {exc.strerror}") from None
    lines, end = [], 0
    for raw in data.splitlines(keepends=True):
        if not raw.endswith(b"\n"):
            break  # torn
        lines.append(raw)
        end += len(raw)
    records: list[Any] = []
    for n, raw in enumerate(lines, 1):
        try:
            records.append(json.loads(raw))
        except ValueError:
            raise JournalError(f"{where}: {NAME} line {n} is damaged") from None
    if not records or not isinstance(records[0], dict) or records[0].get("journal") != FORMAT:
        raise JournalError(f"{where}: {NAME} does not start with a stress run's record")
    recorded = Recorded(records[0], _sweep(records[0], where), end=end)
    points = recorded.sweep.points
    for n, rec in enumerate(records[1:], 2):
        if isinstance(rec, dict) and set(rec) == {"session"}:
            recorded.sessions.append({**rec["session"], "trials": 0})
            continue
        try:
            key, row = decode(rec)
            ok = bool(recorded.sessions) and 0 <= key[0] < len(points) \
                and row.policy in points[key[0]].policies \
                and 0 <= row.trial < points[key[0]].trials
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise JournalError(f"{where}: {NAME} line {n} is not a trial of this run")
        recorded.done[key] = row
        recorded.sessions[-1]["trials"] += 1
    return recorded


def check(recorded: Recorded, sweep: Sweep, where: str) -> None:
    """Refuse to resume with other code or another run than the recorded one."""
    head = recorded.header
    if (head.get("rangeswarm"), head.get("code")) != (version(), code_digest()):
        raise JournalError(
            f"{where}: started by rangeswarm {head.get('rangeswarm')} (code sha256:"
            f"{str(head.get('code'))[:12]}), this is {version()} (code sha256:"
            f"{code_digest()[:12]}): resume with the code that started it")
    there, here = recorded.sweep, sweep
    if len(there.points) != len(here.points):
        raise JournalError(f"{where}: the recorded run has {len(there.points)} point(s), "
                           f"these arguments make {len(here.points)}")
    shape = [(g.axes, g.zipped, g.relative) for g in (there.grid, here.grid)]  # not labels:
    if shape[0] != shape[1]:  # the points' values differ then, and say so below
        raise JournalError(f"{where}: the recorded run sweeps "
                           f"{', '.join(there.grid.axes) or 'nothing'}, these arguments "
                           f"{', '.join(here.grid.axes) or 'nothing'}"
                           + ("" if there.grid.axes != here.grid.axes else
                              " (zipped or relative otherwise)"))
    for i, (a, b) in enumerate(zip(there.points, here.points, strict=True)):
        for name, value in asdict(a).items():
            if value != getattr(b, name):
                raise JournalError(f"{where}: point {i}: {name} is {value!r} in the recorded "
                                   f"run, {getattr(b, name)!r} here")


class Journal:
    """Appends to a journal: a session line, then trial lines, each batch flushed to disk
    (``fsync``) before the run goes on. Use as the ``sink`` of ``stress.run_points``."""

    def __init__(self, path: Path, file: IO[bytes], base: int | None = None) -> None:
        self.path, self.file = path, file
        self.base = base  # the length before this session (None: created by it)
        self.session_info: dict[str, Any] = {}
        self.written = 0  # trial lines written by this session

    @classmethod
    def create(cls, out: Path, sweep: Sweep) -> Journal:
        """A new journal in ``out`` (which must not have one)."""
        path = out / NAME
        journal = cls(path, path.open("xb"))
        journal._write([header(sweep)])
        return journal

    @classmethod
    def reopen(cls, out: Path, recorded: Recorded) -> Journal:
        """The journal ``recorded`` was read from, its torn last line cut off."""
        path = out / NAME
        file = path.open("r+b")
        file.truncate(recorded.end)
        file.seek(recorded.end)
        return cls(path, file, recorded.end)

    def start_session(self) -> dict[str, Any]:
        """Record this process as a session of the run; its record."""
        self.session_info = {"started": now(), "host": socket.gethostname(), "pid": os.getpid(),
                             "command": command_line()}
        self._write([{"session": self.session_info}])
        return self.session_info

    def __call__(self, batch: Batch, rows: list[TrialResult]) -> None:
        self._write([encode(batch.point, r) for r in rows])
        self.written += len(rows)

    def _write(self, records: list[dict[str, Any]]) -> None:
        self.file.write(b"".join(json.dumps(r).encode() + b"\n" for r in records))
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()

    def undo(self) -> None:
        """After a failure before any trial: the journal as it was before this session
        (none, if this session created it)."""
        if self.base is None:
            self.file.close()
            self.path.unlink(missing_ok=True)
        else:
            self.file.truncate(self.base)


def run_record(recorded: Recorded | None, journal: Journal, elapsed: float,
               where: dict[str, Any] | None) -> dict[str, Any]:
    """The ``run`` member of stress.json: this session's host, elapsed seconds and Dask
    cluster (None: local), and every session of the run with the trials it finished."""
    sessions = list(recorded.sessions if recorded else [])
    sessions.append({**journal.session_info, "trials": journal.written})
    return {"host": journal.session_info.get("host"), "elapsed": round(elapsed, 3),
            "cluster": where or None, "sessions": sessions}


def run_journaled(sweep: Sweep, out: Path, recorded: Recorded | None = None,
                  progress: Progress | None = None, batch: int | None = None,
                  workers: int | None = None, scheduler: str | None = None,
                  ) -> tuple[list[StressResult], dict[str, Any]]:
    """Run the sweep's trials (those missing from ``recorded``, a resume) locally or on Dask
    (``workers``, ``scheduler``: rangeswarm.study.cluster), each finished batch appended to
    ``out/journal.jsonl``; the results of the whole run and stress.json's ``run`` member.
    Ctrl-C raises Interrupted (what the journal keeps); cluster.ClusterError as it comes."""
    began = time.monotonic()
    journal = Journal.reopen(out, recorded) if recorded else Journal.create(out, sweep)
    done = recorded.done if recorded else None
    where: dict[str, Any] = {}
    try:
        journal.start_session()
        if workers or scheduler:
            from rangeswarm.study.cluster import run_on_cluster

            results = run_on_cluster(sweep.points, progress, workers, scheduler, batch, done,
                                     journal, where)
        else:
            results = run_points(sweep.points, progress, batch=batch or CHUNK, done=done,
                                 sink=journal)
    except KeyboardInterrupt:
        journal.close()
        total = sum(p.trials * len(p.policies) for p in sweep.points)
        raise Interrupted(len(read(out).done), total) from None  # what the disk has
    except Exception:
        if journal.written == 0:  # e.g. no cluster: leave the directory as it was
            journal.undo()
        raise
    finally:
        journal.close()
    if recorded:
        for r in results:
            r.started = recorded.header["started"]  # the provenance's start: the run's
    return results, {"run": run_record(recorded, journal, time.monotonic() - began, where)}
