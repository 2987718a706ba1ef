"""Completed steps on disk as they happen, and the run directory built from them.

``steps.bin`` in the run directory is append-only: a short header, then one record per
completed step, written to the OS after every step. A record is a fixed-size part (numpy
structured dtype ``record_dtype(N)``: positions, controls, sent, ranges, energy, lost,
dropped, up and the number D of deliveries), D little-endian int64 keys ``i * N + j``
(j heard i), sorted, and the CRC-32 of both (little-endian uint32): about 82 N + 8 D + 4
bytes per step, never N x N (docs/formats.md). A run that is interrupted, or whose channel
is killed, keeps every completed step: ``read_log`` reads the records up to the first one
that is not whole or whose checksum fails (and says so) back into a Trace whose
``delivered`` stays sparse (rangeswarm.runs.tracefile.SparseDelivered) until it is read (then
K N^2 bytes in memory, e.g. 250 MB for 10 steps of 5000 agents), and ``finish`` writes
trace.npz and summary.json from it (docs/semantics.md §8), ``delivered`` sparse for teams
above 256. A write that fails (a full disk) removes its partial record and raises
rangeswarm.runs.atomic.WriteFailed: the file always ends with a whole record.
"""

from __future__ import annotations

import contextlib
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.engine.core import StepRow
from rangeswarm.model.laws import IntArray
from rangeswarm.runs.atomic import WriteFailed, write_text
from rangeswarm.runs.trace import RunDirError, Trace, save_run
from rangeswarm.runs.tracefile import SparseDelivered
from rangeswarm.spec.scenario import Scenario, ScenarioError, load, to_toml

MAGIC = b"RSWSTEP5"  # fixed part, the sorted delivery keys, then the CRC-32 of both
OLD_MAGICS = (b"RSWSTEP4",)  # the same without a checksum: refused (read by its version)
LOG_NAME = "steps.bin"
CRC = np.dtype("<u4")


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


def seal(body: bytes) -> bytes:
    """A record on disk: its bytes followed by their CRC-32."""
    return body + np.array(zlib.crc32(body), dtype=CRC).tobytes()


class StepLog:
    """Append-only writer of completed steps; also writes scenario.toml at open."""

    def __init__(self, out: Path, scenario: Scenario) -> None:
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "scenario.toml", to_toml(scenario), mode=0o600)  # the children read it
        self.path = out / LOG_NAME
        self.dtype = record_dtype(scenario.n)
        self.steps = 0
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self._size = 0
        self._write(_header(scenario.n))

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
        self._write(seal(rec.tobytes() + keys.astype("<i8").tobytes()))
        self.steps += 1

    def _write(self, data: bytes) -> None:
        """Append ``data`` whole, or cut the file back to its last whole record and raise
        WriteFailed (``kept``: the steps on disk)."""
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self._fd, view):]
        except OSError as exc:
            with contextlib.suppress(OSError):  # else the reader stops at the torn one
                os.ftruncate(self._fd, self._size)
            raise WriteFailed(self.path, exc) from exc
        self._size += len(data)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass(frozen=True)
class Log:
    """A step log read back: the Trace of its intact records and, when the file goes on
    after them (a torn record, a failed checksum), where and what (``damage``: one line)."""

    trace: Trace
    damage: str | None


def _records(raw: bytes, n: int, path: Path) -> tuple[list[np.void], list[IntArray], bool]:
    """The intact records of a step log's bytes (after the header): fixed parts, keys, and
    whether anything follows them (a record that is not whole or fails its checksum)."""
    dtype = record_dtype(n)
    fixed: list[np.void] = []
    keys: list[IntArray] = []
    at, view = len(_header(n)), memoryview(raw)
    while at + dtype.itemsize + CRC.itemsize <= len(raw):
        rec = np.frombuffer(raw, dtype=dtype, count=1, offset=at)[0]
        d = int(rec["deliveries"])
        if not 0 <= d <= (len(raw) - at) // 8:
            break  # a damaged or torn record
        body = at + dtype.itemsize + 8 * d
        end = body + CRC.itemsize
        if end > len(raw) or zlib.crc32(view[at:body]) != \
                int(np.frombuffer(raw, dtype=CRC, count=1, offset=body)[0]):
            break
        step_keys = np.frombuffer(raw, dtype="<i8", count=d, offset=at + dtype.itemsize)
        if int(rec["k"]) != len(fixed) or (d and not (step_keys[0] >= 0 and
                                                     step_keys[-1] < n * n)):
            raise RunDirError(f"{path}: step {len(fixed)}: a record out of order or "
                              "with a delivery key out of range (not written by rangeswarm)")
        fixed.append(rec)
        keys.append(step_keys.astype(np.int64))
        at = end
    return fixed, keys, at < len(raw)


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
    if raw[:len(MAGIC)] in OLD_MAGICS:
        raise RunDirError(f"{run_dir / LOG_NAME}: a step log of format "
                          f"{raw[:len(MAGIC)].decode()} (no checksums), written by an older "
                          "rangeswarm: read its trace.npz, or read it with that version")
    if raw[: len(_header(scenario.n))] != _header(scenario.n):
        raise RunDirError(f"{run_dir / LOG_NAME}: not a step log of {scenario.n} agents "
                          f"(format {MAGIC.decode()})")
    return scenario, raw


def read_log(run_dir: Path) -> Log:
    """The Trace of the intact records of ``run_dir/steps.bin`` (from step 0 up to the
    first record that is not whole or fails its checksum), and what follows them.
    RunDirError when the file holds bytes but no intact step."""
    scenario, raw = _read(run_dir)
    n = scenario.n
    path = run_dir / LOG_NAME
    fixed, keys, damaged = _records(raw, n, path)
    count = len(fixed)
    if count > scenario.steps:
        raise RunDirError(f"{path}: {count} steps, more than the scenario's {scenario.steps}")
    damage = f"{path} is damaged at step {count}; the first {count} steps are intact" \
        if damaged else None
    if damaged and count == 0:
        raise RunDirError(f"{path} is damaged at step 0; no step is intact")
    recs = np.array(fixed, dtype=record_dtype(n)).reshape(count)
    delivered = SparseDelivered.from_steps(n, keys)  # dense only when read
    positions = np.concatenate([scenario.positions()[None], recs["next_positions"]])
    trace = Trace(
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
    return Log(trace, damage)


def recover(run_dir: Path) -> Trace:
    """The Trace of the intact steps recorded in ``run_dir/steps.bin`` (``read_log``)."""
    return read_log(run_dir).trace


def steps_on_disk(run_dir: Path) -> int:
    """How many complete steps ``run_dir/steps.bin`` holds (0 if it is missing)."""
    try:
        scenario, raw = _read(run_dir)
        return len(_records(raw, scenario.n, run_dir / LOG_NAME)[0])
    except (OSError, ValueError):
        return 0


def finish(run_dir: Path, extra: dict[str, Any] | None = None) -> Trace:
    """Write trace.npz and summary.json of whatever ``steps.bin`` holds; return the Trace."""
    trace = recover(run_dir)
    save_run(trace, run_dir, extra)
    return trace
