"""Read a recording back: the run's Trace and summary from the .rrd alone.

The Recorder logs the scenario TOML (static ``scenario``) and exact float64 copies of each
step (``data/step``); this module rebuilds the Trace from them with ``rerun.chunk`` and
computes the summary with the very function that wrote ``summary.json``.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import ScenarioError, parse, toml_document
from rangeswarm.viz.instants import COUNTS, INSTANTS, Logged, logged
from rangeswarm.viz.options import RECORDING, VizError

STEP_ENTITY = "/data/step"
FIELDS = ("positions", "next_positions", "controls", "ranges", "energy", "sent", "lost",
          "delivered", "dropped", "up")
# absent from recordings made before faults existed: their value then
OPTIONAL = {"dropped": 0, "up": True}


class RecordingError(VizError, ValueError):
    """A file that is not a readable rangeswarm recording."""


@dataclass(frozen=True)
class Recording:
    """A recording read back: the trace of its first ``trace.steps`` consecutive steps, the
    steps logged beyond a gap (never silently dropped: reported), and how many bytes of a
    truncated file (a recorder killed while writing) could be read (None: all); the
    transmission instants' series as logged (None: not in this recording)."""

    path: Path
    trace: Trace
    run: str
    beyond_gap: tuple[int, ...]
    salvaged: int | None = None
    instants: Logged | None = None


RRD_HEADER = 12  # b"RRF2", version, options
FRAME_HEADER = 16  # kind and payload length, little-endian u64 each


def complete_prefix(data: bytes) -> int:
    """Length of the longest prefix of an .rrd made of whole frames."""
    end = RRD_HEADER
    while end + FRAME_HEADER <= len(data):
        length = int.from_bytes(data[end + 8: end + 16], "little")
        if end + FRAME_HEADER + length > len(data):
            break
        end += FRAME_HEADER + length
    return end


def _read(path: Path) -> list[Any]:
    with warnings.catch_warnings():
        # a file whose writer died has no footer: rerun then scans it whole, and says so
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return list(RrdReader(path).stream().collect().stream().to_chunks())


def _chunks(path: Path) -> tuple[list[Any], int | None]:
    """The recording's chunks; a file cut short while being written is read up to its last
    whole frame (then the prefix length is returned too)."""
    try:
        return _read(path), None
    except Exception as exc:  # rerun raises its own error types for unreadable files
        data = path.read_bytes()
        keep = complete_prefix(data)
        if not data.startswith(b"RRF2") or keep >= len(data):
            raise RecordingError(f"{path}: not a readable .rrd file: {exc}") from exc
    with tempfile.TemporaryDirectory() as tmp:
        cut = Path(tmp) / "prefix.rrd"
        cut.write_bytes(data[:keep])
        try:
            return _read(cut), keep
        except Exception as exc:
            raise RecordingError(f"{path}: not a readable .rrd file: {exc}") from exc


def recording_path(path: Path) -> Path:
    """An .rrd file, or the session.rrd of a run directory."""
    if path.is_dir():
        path = path / RECORDING
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    return path


def _column(batch: pa.RecordBatch, name: str) -> pa.Array:
    index = batch.schema.get_field_index(name)
    if index < 0:
        raise RecordingError(f"{STEP_ENTITY} has no column {name!r}")
    return batch.column(index)


def _field(batch: pa.RecordBatch, name: str, dtype: type, width: int) -> np.ndarray:
    if name in OPTIONAL and batch.schema.get_field_index(name) < 0:
        return np.full((batch.num_rows, width), OPTIONAL[name], dtype=dtype)
    return _rows(_column(batch, name), dtype, width)


def _rows(column: pa.Array, dtype: type, width: int) -> np.ndarray:
    """A list<...> column of equal-length rows as an array (rows, width)."""
    values: np.ndarray = np.asarray(column.flatten().to_numpy(zero_copy_only=False), dtype=dtype)
    if values.size != len(column) * width:
        raise RecordingError(f"rows of unexpected length in {STEP_ENTITY}")
    return values.reshape(len(column), width)


def read_recording(path: Path) -> Recording:
    """Rebuild the Trace recorded in ``path`` (an .rrd or a run directory)."""
    path = recording_path(path)
    chunks, salvaged = _chunks(path)
    toml_text, run = None, ""
    steps: list[pa.RecordBatch] = []
    sends: dict[str, list[pa.RecordBatch]] = {f"/{INSTANTS}": [], f"/{COUNTS}": []}
    for chunk in chunks:
        if chunk.entity_path == "/scenario":
            toml_text = _column(chunk.to_record_batch(), "TextDocument:text")[0][0].as_py()
        elif chunk.entity_path == "/run":
            run = str(_column(chunk.to_record_batch(), "run")[0][0].as_py())
        elif chunk.entity_path == STEP_ENTITY:
            steps.append(chunk.to_record_batch())
        elif chunk.entity_path in sends:
            sends[chunk.entity_path].append(chunk.to_record_batch())
    if toml_text is None:
        raise RecordingError(f"{path}: no scenario in this recording (not made by rangeswarm?)")
    try:
        doc = toml_document(toml_text, f"{path}: the recorded scenario")
    except ScenarioError as exc:
        raise RecordingError(str(exc)) from None
    # only displayed: a dotted policy path is not imported (its code not run)
    scenario = parse(doc, import_policy=False)
    n = scenario.n
    widths = {"positions": 2 * n, "next_positions": 2 * n, "controls": 2 * n,
              "delivered": n * n}
    dtypes: dict[str, type] = {"sent": np.bool_, "lost": np.int64, "delivered": np.bool_,
                               "dropped": np.int64, "up": np.bool_}
    ks = np.concatenate([_column(b, "step").to_numpy() for b in steps]) if steps else \
        np.zeros(0, dtype=np.int64)
    data = {
        f: np.concatenate([_field(b, f, dtypes.get(f, np.float64), widths.get(f, n))
                           for b in steps]) if steps else
        np.zeros((0, widths.get(f, n)), dtype=dtypes.get(f, np.float64))
        for f in FIELDS
    }
    order = np.argsort(ks, kind="stable")
    ks = ks[order]
    unique, first = np.unique(ks, return_index=True)
    gap = np.flatnonzero(unique != np.arange(unique.size))
    count = int(gap[0]) if gap.size else int(unique.size)
    take = order[first[:count]]
    beyond = tuple(int(k) for k in unique[count:])
    pos = data["positions"][take].reshape(count, n, 2)
    last = data["next_positions"][take[-1:]].reshape(-1, n, 2) if count else \
        scenario.positions()[None]
    trace = Trace(
        scenario=scenario,
        positions=np.concatenate([pos, last]),
        controls=data["controls"][take].reshape(count, n, 2),
        sent=data["sent"][take],
        ranges=data["ranges"][take],
        energy=data["energy"][take],
        delivered=data["delivered"][take].reshape(count, n, n),
        lost=data["lost"][take],
        dropped=data["dropped"][take],
        up=data["up"][take],
    )
    return Recording(path=path, trace=trace, run=run, beyond_gap=beyond, salvaged=salvaged,
                     instants=logged(sends, n))


def review_summary(path: Path) -> dict[str, Any]:
    """The run's summary (the keys of summary.json that a run's arrays determine)."""
    return read_recording(path).trace.summary()


def open_in_viewer(path: Path) -> str:
    """Open a recording in the Rerun viewer, its own process bound to 127.0.0.1: the native
    viewer if DISPLAY is set, else the web viewer. Returns what to tell the user."""
    from rangeswarm.viz.sinks import free_port, start_viewer, web_url

    rrd = str(recording_path(path))
    if os.environ.get("DISPLAY"):
        viewer = start_viewer(rrd)
        return f"opened {rrd} in the Rerun viewer (process {viewer.pid})"
    port, web = free_port(), free_port()
    viewer = start_viewer("--serve-web", "--port", str(port), "--web-viewer-port", str(web), rrd)
    return (f"no DISPLAY: serving {rrd} in the web viewer at {web_url(web, port)} "
            f"(process {viewer.pid}: kill it when done)")
