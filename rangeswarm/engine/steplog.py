"""Completed steps on disk as they happen, and the run directory built from them.

``steps.bin`` in the run directory is append-only: a short header, then one record per
completed step, flushed to the OS after every step. A record is a fixed-size part (numpy
structured dtype ``record_dtype(N)``: positions, controls, sent, ranges, energy, lost,
dropped, up and the number D of deliveries) followed by D little-endian int64 keys
``i * N + j`` (j heard i), sorted: about 82 N + 8 D bytes per step, never N x N. A run
that is interrupted, or whose channel is killed, keeps every completed step: ``recover``
reads the whole records (a torn last record is ignored) back into a Trace whose
``delivered`` stays sparse (rangeswarm.runs.tracefile.SparseDelivered) until it is read (then
K N^2 bytes in memory, e.g. 250 MB for 10 steps of 5000 agents), and ``finish`` writes
trace.npz and summary.json from it (docs/semantics.md §8), ``delivered`` sparse for teams above 256.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from rangeswarm.engine.world import StepRow
from rangeswarm.model.laws import IntArray
from rangeswarm.runs.trace import RunDirError, Trace, save_run
from rangeswarm.runs.tracefile import SparseDelivered
from rangeswarm.spec.scenario import Scenario, ScenarioError, load, to_toml

MAGIC = b"RSWSTEP4"  # fixed part with "dropped" and "up", then the sorted delivery keys
LOG_NAME = "steps.bin"


def record_dtype(n: int) -> np.dtype[Any]:
    """The on-disk layout of the fixed-size part of one step of an N-agent run."""
    return np.dtype([
        ("k", "<i8"),
        ("positions", "<f8", (n, 2)),
        ("next_positions", "<f8", (n, 2)),
        ("controls", "<f8", (n, 2)),
        ("sent", "?", (n,)),
        ("ranges", "<f8", (n,)),
        ("energy", "<f8", (n,)),
        ("lost", "<i8", (n,)),
        ("dropped", "<i8", (n,)),
        ("up", "?", (n,)),
        ("deliveries", "<i8"),
    ])


def _header(n: int) -> bytes:
    return MAGIC + np.int64(n).tobytes()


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
        rec["lost"] = row.air.lost
        if row.air.dropped is not None:
            rec["dropped"] = row.air.dropped
        rec["up"] = True if row.air.up is None else row.air.up
        pairs = row.air.pairs
        keys = pairs.sender.astype("<i8") * pairs.n + pairs.receiver
        rec["deliveries"] = keys.size
        self._file.write(rec.tobytes() + keys.tobytes())
        self._file.flush()
        self.steps += 1

    def close(self) -> None:
        self._file.close()


def _records(raw: bytes, n: int) -> tuple[list[np.void], list[IntArray]]:
    """The complete records of a step log's bytes (after the header): fixed parts, keys."""
    dtype = record_dtype(n)
    fixed: list[np.void] = []
    keys: list[IntArray] = []
    at = len(_header(n))
    while at + dtype.itemsize <= len(raw):
        rec = np.frombuffer(raw, dtype=dtype, count=1, offset=at)[0]
        d = int(rec["deliveries"])
        end = at + dtype.itemsize + 8 * d
        if d < 0 or end > len(raw):
            break  # a torn last record
        step_keys = np.frombuffer(raw, dtype="<i8", count=d, offset=at + dtype.itemsize)
        if d and not (step_keys[0] >= 0 and step_keys[-1] < n * n):
            raise RunDirError(f"{LOG_NAME}: step {len(fixed)}: delivery key out of range")
        fixed.append(rec)
        keys.append(step_keys.astype(np.int64))
        at = end
    return fixed, keys


def _read(run_dir: Path) -> tuple[Scenario, bytes]:
    """The run's scenario (its policy not imported) and the bytes of its step log;
    RunDirError if either is missing or not what it should be."""
    try:
        scenario = load(run_dir / "scenario.toml", import_policy=False)
        raw = (run_dir / LOG_NAME).read_bytes()
    except ScenarioError as exc:
        raise RunDirError(f"{run_dir}: {exc}") from None
    except OSError as exc:
        raise RunDirError(f"{run_dir / LOG_NAME}: cannot read: {exc.strerror}") from None
    if raw[: len(_header(scenario.n))] != _header(scenario.n):
        raise RunDirError(f"{run_dir / LOG_NAME}: not a step log of {scenario.n} agents")
    return scenario, raw


def recover(run_dir: Path) -> Trace:
    """The Trace of every complete step recorded in ``run_dir/steps.bin``."""
    scenario, raw = _read(run_dir)
    n = scenario.n
    fixed, keys = _records(raw, n)
    count = len(fixed)
    recs = np.array(fixed, dtype=record_dtype(n)).reshape(count)
    if not np.array_equal(recs["k"], np.arange(count)) or count > scenario.steps:
        raise RunDirError(f"{run_dir / LOG_NAME}: steps out of order")
    delivered = SparseDelivered.from_steps(n, keys)  # dense only when read
    positions = np.concatenate([scenario.positions()[None], recs["next_positions"]])
    return Trace(
        scenario=scenario,
        positions=positions,
        controls=recs["controls"].copy(),
        sent=recs["sent"].copy(),
        ranges=recs["ranges"].copy(),
        energy=recs["energy"].copy(),
        delivered=delivered,  # type: ignore[arg-type]  # Trace densifies it when read
        lost=recs["lost"].copy(),
        dropped=recs["dropped"].copy(),
        up=recs["up"].copy(),
    )


def steps_on_disk(run_dir: Path) -> int:
    """How many complete steps ``run_dir/steps.bin`` holds (0 if it is missing)."""
    try:
        scenario, raw = _read(run_dir)
        return len(_records(raw, scenario.n)[0])
    except (OSError, ValueError):
        return 0


def finish(run_dir: Path, extra: dict[str, Any] | None = None) -> Trace:
    """Write trace.npz and summary.json of whatever ``steps.bin`` holds; return the Trace."""
    trace = recover(run_dir)
    save_run(trace, run_dir, extra)
    return trace
