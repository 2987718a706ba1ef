"""Completed steps on disk as they happen, and the run directory built from them.

``steps.bin`` in the run directory is append-only: a short header, then one fixed-size
binary record per completed step (numpy structured dtype), flushed to the OS after every
step. A run that is interrupted, or whose channel is killed, keeps every completed step:
``recover`` reads the whole records (a torn last record is ignored) back into a Trace, and
``finish`` writes trace.npz and summary.json from it (DESIGN §5).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from channel.world import StepRow
from rangeswarm.scenario import Scenario, load, to_toml
from rangeswarm.trace import Trace, save_run

MAGIC = b"RSWSTEP2"  # records with "dropped"; RSWSTEP1 logs (without it) are still read
OLD_MAGIC = b"RSWSTEP1"
LOG_NAME = "steps.bin"


def record_dtype(n: int, dropped: bool = True) -> np.dtype[Any]:
    """The on-disk layout of one step of an N-agent run (``dropped``: the current layout;
    False: the RSWSTEP1 layout)."""
    return np.dtype([
        ("k", "<i8"),
        ("positions", "<f8", (n, 2)),
        ("next_positions", "<f8", (n, 2)),
        ("controls", "<f8", (n, 2)),
        ("sent", "?", (n,)),
        ("ranges", "<f8", (n,)),
        ("energy", "<f8", (n,)),
        ("delivered", "?", (n, n)),
        ("lost", "<i8", (n,)),
        *([("dropped", "<i8", (n,))] if dropped else []),
    ])


def _header(n: int, magic: bytes = MAGIC) -> bytes:
    return magic + np.int64(n).tobytes()


class StepLog:
    """Append-only writer of completed steps; also writes scenario.toml at open."""

    def __init__(self, out: Path, scenario: Scenario) -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "scenario.toml").write_text(to_toml(scenario))
        self.path = out / LOG_NAME
        self.dtype = record_dtype(scenario.n)
        self.steps = 0
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._file.write(_header(scenario.n))
        self._file.flush()

    def append(self, row: StepRow) -> None:
        if row.air.k != self.steps:
            raise ValueError(f"step log: expected step {self.steps}, got {row.air.k}")
        rec = np.zeros((), dtype=self.dtype)
        rec["k"] = row.air.k
        rec["positions"] = row.air.positions
        rec["next_positions"] = row.next_positions
        rec["controls"] = row.controls
        rec["sent"] = row.air.sent
        rec["ranges"] = row.air.ranges
        rec["energy"] = row.air.energy
        rec["delivered"] = row.air.heard
        rec["lost"] = row.air.lost
        if row.air.dropped is not None:
            rec["dropped"] = row.air.dropped
        self._file.write(rec.tobytes())
        self._file.flush()
        self.steps += 1

    def close(self) -> None:
        self._file.close()


def recover(run_dir: Path) -> Trace:
    """The Trace of every complete step recorded in ``run_dir/steps.bin``."""
    scenario = load(run_dir / "scenario.toml")
    n = scenario.n
    raw = (run_dir / LOG_NAME).read_bytes()
    head = _header(n)
    old = raw[: len(head)] == _header(n, OLD_MAGIC)
    if raw[: len(head)] != head and not old:
        raise ValueError(f"{run_dir / LOG_NAME}: not a step log of {n} agents")
    dtype = record_dtype(n, dropped=not old)
    count = (len(raw) - len(head)) // dtype.itemsize
    recs = np.frombuffer(raw, dtype=dtype, count=count, offset=len(head))
    if not np.array_equal(recs["k"], np.arange(count)):
        raise ValueError(f"{run_dir / LOG_NAME}: steps out of order")
    positions = np.concatenate([scenario.positions()[None], recs["next_positions"]])
    return Trace(
        scenario=scenario,
        positions=positions,
        controls=recs["controls"].copy(),
        sent=recs["sent"].copy(),
        ranges=recs["ranges"].copy(),
        energy=recs["energy"].copy(),
        delivered=recs["delivered"].copy(),
        lost=recs["lost"].copy(),
        **({} if old else {"dropped": recs["dropped"].copy()}),
    )


def finish(run_dir: Path, extra: dict[str, Any] | None = None) -> Trace:
    """Write trace.npz and summary.json of whatever ``steps.bin`` holds; return the Trace."""
    trace = recover(run_dir)
    save_run(trace, run_dir, extra)
    return trace
