"""trace.npz: the one writer and the one reader of a run's arrays (docs/formats.md).

The file is a numpy .npz (a zip of .npy members) holding the arrays of ``trace.ARRAYS``
plus ``schema.json``, a JSON member that names every array with its shape, dtype and unit
(``unzip -p trace.npz schema.json``). ``delivered`` (K, N, N) bool is stored as such for
teams of up to ``SPARSE_ABOVE`` agents; larger teams store it sparse, as
``delivered_counts`` (K,) int64, the deliveries of each step, and ``delivered_keys`` (D,)
int64, the keys ``i * N + j`` (j heard i) of step 0, then step 1, ..., sorted within a step
(D = the sum of the counts): about 8 D bytes instead of K N^2. ``read_trace`` returns the
sparse form as a ``SparseDelivered``, which ``Trace`` densifies only when ``delivered`` is
asked for; ``load_arrays`` gives every array dense. The real-time clock's ``dropped_to`` is
a set of pairs per step like ``delivered`` and stored by the same rule; its
``delivery_latency`` holds one value per delivery, in the order of ``delivered``'s keys
(version 3; a version-2 file holds it as (K, N, N), which ``load_arrays`` also reads).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.model.laws import BoolArray, IntArray
from rangeswarm.runs.atomic import replacing

SPARSE_ABOVE = 256  # teams larger than this store ``delivered`` sparse
SCHEMA_MEMBER = "schema.json"
FORMAT, VERSION = "rangeswarm-trace", 3
PAIR_SETS = ("delivered", "dropped_to")  # (K, N, N) bool, stored dense or sparse by one rule

# name: (shape, dtype, unit, meaning); K steps, N agents, D deliveries
SCHEMA: dict[str, tuple[str, str, str, str]] = {
    "positions": ("K+1, N, 2", "float64", "length", "r[k], k = 0..K (x, y)"),
    "controls": ("K, N, 2", "float64", "length / time", "u[k], the bounded control of step k"),
    "sent": ("K, N", "bool", "", "whether agent i transmitted at step k"),
    "ranges": ("K, N", "float64", "length", "range transmitted with at k (NaN where silent)"),
    "energy": ("K, N", "float64", "energy", "charged at k: epsilon * range ** alpha"),
    "delivered": ("K, N, N", "bool", "",
                  "[k, i, j]: j received i's step-k transmission (dense form, N <= 256)"),
    "delivered_counts": ("K", "int64", "count",
                         "sparse form of delivered (N > 256): deliveries of each step"),
    "delivered_keys": ("D", "int64", "",
                       "sparse form of delivered: i * N + j of each delivery, step after "
                       "step, sorted within a step; D = sum(delivered_counts)"),
    "lost": ("K, N", "int64", "count", "edges i lost at its step-k transmission"),
    "dropped": ("K, N", "int64", "count",
                "deliveries of i's step-k transmission dropped by the loss fault"),
    "up": ("K, N", "bool", "", "whether agent i was up at step k (False while crashed)"),
}
# arrays only the real-time clock writes (docs/emulator.md, "Real-time clock")
EXTRAS: dict[str, tuple[str, str, str, str]] = {
    "send_time": ("K+1, N", "float64", "s", "agent's stamp of its report, since the epoch"),
    "latency": ("K+1, N", "float64", "s", "arrival at the channel minus the send stamp"),
    "delivery_latency": ("D", "float64", "s",
                         "per delivery, in the order of delivered's keys (step, then i * N + "
                         "j): publication to j minus i's send stamp (NaN: not published)"),
    "dropped_to_counts": ("K", "int64", "count", "sparse form of dropped_to (N > 256)"),
    "dropped_to_keys": ("D'", "int64", "", "sparse form of dropped_to, as delivered_keys"),
    "dropped_to": ("K, N, N", "bool", "",
                   "[k, i, j]: the loss fault dropped i -> j (sparse as dropped_to_counts, "
                   "dropped_to_keys above 256 agents, like delivered)"),
}


class TraceFileError(ValueError):
    """A trace.npz that is not a readable rangeswarm trace."""


@dataclass(frozen=True)
class SparseDelivered:
    """``delivered`` (K, N, N) bool as per-step sorted keys ``i * N + j`` and counts."""

    n: int
    counts: IntArray  # (K,)
    keys: IntArray  # (sum(counts),)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (int(self.counts.size), self.n, self.n)

    @classmethod
    def from_dense(cls, delivered: BoolArray) -> SparseDelivered:
        k, n = delivered.shape[0], delivered.shape[-1]
        step, key = np.nonzero(delivered.reshape(k, n * n))  # row-major: sorted per step
        return cls(n, np.bincount(step, minlength=k).astype(np.int64), key.astype(np.int64))

    @classmethod
    def from_steps(cls, n: int, steps: Sequence[IntArray]) -> SparseDelivered:
        """From each step's sorted keys (e.g. the step log's records)."""
        counts = np.array([s.size for s in steps], dtype=np.int64)
        keys = np.concatenate(steps).astype(np.int64) if steps else np.zeros(0, np.int64)
        return cls(n, counts, keys)

    def check(self) -> None:
        """Raise TraceFileError unless the counts and keys describe a (K, N, N) array."""
        if self.counts.ndim != 1 or self.keys.ndim != 1 or (self.counts < 0).any():
            raise TraceFileError("delivered_counts, delivered_keys: not a sparse delivered")
        if int(self.counts.sum()) != self.keys.size:
            raise TraceFileError("delivered_keys: length differs from sum(delivered_counts)")
        if self.keys.size and not (self.keys.min() >= 0 and self.keys.max() < self.n ** 2):
            raise TraceFileError("delivered_keys: a key outside 0..N^2-1")
        step = np.repeat(np.arange(self.counts.size), self.counts)
        if self.keys.size > 1 and not (
                (np.diff(self.keys) > 0) | (np.diff(step) > 0)).all():
            raise TraceFileError("delivered_keys: not strictly increasing within a step")

    def step(self, k: int) -> IntArray:
        """The sorted keys of step k."""
        start = int(self.counts[:k].sum())
        out: IntArray = self.keys[start:start + int(self.counts[k])]
        return out

    def dense(self) -> BoolArray:
        k, n = self.counts.size, self.n
        out = np.zeros((k, n * n), dtype=np.bool_)
        out[np.repeat(np.arange(k), self.counts), self.keys] = True
        return out.reshape(k, n, n)


def schema(arrays: Mapping[str, np.ndarray], n: int, sparse: bool) -> dict[str, Any]:
    """The schema.json member of a trace file with these stored arrays."""
    table = SCHEMA | EXTRAS
    return {
        "format": FORMAT,
        "version": VERSION,
        "agents": n,
        "delivered": "sparse" if sparse else "dense",
        "arrays": {
            name: {"shape": list(a.shape), "dtype": str(a.dtype),
                   "dims": table[name][0] if name in table else "",
                   "unit": table[name][2] if name in table else "",
                   "meaning": table[name][3] if name in table else ""}
            for name, a in arrays.items()
        },
    }


def write_trace(path: Path, arrays: Mapping[str, np.ndarray | SparseDelivered],
                n: int) -> None:
    """Write ``arrays`` (``delivered`` dense or sparse) to ``path`` with its schema, whole
    or not at all (rangeswarm.runs.atomic: WriteFailed on a full disk, the old file kept)."""
    stored: dict[str, np.ndarray] = {}
    sparse = n > SPARSE_ABOVE
    for name, value in arrays.items():
        if name not in PAIR_SETS:
            assert isinstance(value, np.ndarray)
            stored[name] = value
        elif sparse:
            keys = value if isinstance(value, SparseDelivered) else \
                SparseDelivered.from_dense(value)
            stored[f"{name}_counts"], stored[f"{name}_keys"] = keys.counts, keys.keys
        else:
            stored[name] = value.dense() if isinstance(value, SparseDelivered) else value
    with replacing(path) as f:
        np.savez_compressed(f, **stored)  # type: ignore[arg-type]
        f.seek(0)
        with zipfile.ZipFile(f, "a", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr(SCHEMA_MEMBER, json.dumps(schema(stored, n, sparse), indent=1) + "\n")


def read_schema(path: Path) -> dict[str, Any] | None:
    """The file's schema.json (None for files written before it existed)."""
    try:
        with zipfile.ZipFile(path) as z:
            if SCHEMA_MEMBER not in z.namelist():
                return None
            doc: Any = json.loads(z.read(SCHEMA_MEMBER))
    except Exception as exc:  # zipfile, zlib, json: any failure to read it
        raise TraceFileError(f"{path}: not a trace file: {exc}") from exc
    if not isinstance(doc, dict):
        raise TraceFileError(f"{path}: not a trace file: {SCHEMA_MEMBER} is not an object")
    return doc


def _member(z: zipfile.ZipFile, name: str, path: Path) -> np.ndarray:
    """The array ``name``.npy of the archive, read to its end so that the zip's CRC-32 of
    the member is checked (a flipped bit anywhere in it is an error, not a value), with the
    dtype its schema gives it."""
    with z.open(f"{name}.npy") as member:
        array: np.ndarray = np.lib.format.read_array(member, allow_pickle=False)
        if member.read():
            raise TraceFileError(f"{path}: {name}: bytes after the array")
    table = SCHEMA | EXTRAS
    if name in table and array.dtype != np.dtype(table[name][1]):
        raise TraceFileError(f"{path}: {name} has dtype {array.dtype}, expected "
                             f"{table[name][1]}")
    return array


def read_trace(path: Path, names: Sequence[str] | None = None
               ) -> dict[str, np.ndarray | SparseDelivered]:
    """The arrays of a trace file by name (default: all), ``delivered`` as stored: a dense
    array, or a SparseDelivered for a sparse file. TraceFileError for a file that is not
    whole (truncated, a flipped bit: each member's CRC-32 is checked) or not a trace."""
    doc = read_schema(path)
    try:
        with zipfile.ZipFile(path) as z:
            files = [f.removesuffix(".npy") for f in z.namelist() if f != SCHEMA_MEMBER]
            parts = {f"{s}_{p}" for s in PAIR_SETS for p in ("counts", "keys")}
            out: dict[str, np.ndarray | SparseDelivered] = {
                f: _member(z, f, path) for f in files
                if f not in parts and (names is None or f in names)}
            for name in PAIR_SETS:
                if f"{name}_keys" not in files or (names is not None and name not in names):
                    continue
                if name in files:
                    raise TraceFileError(f"{path}: {name} both dense and sparse")
                n = int(doc["agents"]) if doc else int(_member(z, "positions", path).shape[1])
                sparse = SparseDelivered(n, _member(z, f"{name}_counts", path),
                                         _member(z, f"{name}_keys", path))
                sparse.check()
                out[name] = sparse
    except TraceFileError:
        raise
    except Exception as exc:  # any failure to parse these bytes: not readable
        # zipfile, zlib and numpy's header parser raise many kinds (BadZipFile, zlib.error,
        # EOFError, ValueError, tokenize.TokenError, MemoryError for an absurd shape, ...)
        raise TraceFileError(f"{path}: not a readable trace file: {exc}") from exc
    return out


def load_arrays(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """``read_trace`` with every array dense, whatever the stored form: ``delivered`` and
    ``dropped_to`` (K, N, N) bool, ``delivery_latency`` (K, N, N) float64 (NaN where no
    delivery was published)."""
    raw = read_trace(path, None if names is None else [*names, "delivered"])
    out = {name: value.dense() if isinstance(value, SparseDelivered) else value
           for name, value in raw.items()}
    lat = out.get("delivery_latency")
    if lat is not None and lat.ndim == 1:  # one per delivery (version 3)
        delivered = raw["delivered"]
        pairs = delivered if isinstance(delivered, SparseDelivered) else \
            SparseDelivered.from_dense(delivered)
        dense = np.full(pairs.counts.size * pairs.n ** 2, np.nan)
        dense[np.repeat(np.arange(pairs.counts.size), pairs.counts) * pairs.n ** 2
              + pairs.keys] = lat
        out["delivery_latency"] = dense.reshape(pairs.counts.size, pairs.n, pairs.n)
    return {k: v for k, v in out.items() if names is None or k in names}
