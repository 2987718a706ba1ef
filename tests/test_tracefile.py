"""trace.npz: schema member, dense and sparse ``delivered``, one loader for every reader."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.compare import compare_traces
from rangeswarm.runs.trace import ARRAYS, Trace, load_run, save_run
from rangeswarm.runs.tracefile import (
    SCHEMA_MEMBER,
    SPARSE_ABOVE,
    SparseDelivered,
    TraceFileError,
    load_arrays,
    read_schema,
    read_trace,
    write_trace,
)
from rangeswarm.spec.scenario import PAPER, to_toml
from rangeswarm.study.generate import random_scenario

ROOT = Path(__file__).resolve().parent.parent


def members(path: Path) -> set[str]:
    with zipfile.ZipFile(path) as z:
        return set(z.namelist())


def test_small_team_keeps_the_dense_array_and_documents_it(tmp_path: Path) -> None:
    trace = simulate(replace(PAPER, steps=50))
    save_run(trace, tmp_path)
    path = tmp_path / "trace.npz"
    assert members(path) == {f"{a}.npy" for a in ARRAYS} | {SCHEMA_MEMBER}
    with zipfile.ZipFile(path) as z:
        doc = json.loads(z.read(SCHEMA_MEMBER))  # readable without numpy
    assert doc["format"] == "rangeswarm-trace" and doc["delivered"] == "dense"
    assert doc["agents"] == 4 and set(doc["arrays"]) == set(ARRAYS)
    assert doc["arrays"]["delivered"] == {
        "shape": [50, 4, 4], "dtype": "bool", "dims": "K, N, N", "unit": "",
        "meaning": doc["arrays"]["delivered"]["meaning"]}
    assert doc["arrays"]["positions"]["shape"] == [51, 4, 2]
    assert doc["arrays"]["ranges"]["unit"] == "length"
    assert compare_traces(load_run(tmp_path), trace, atol=0.0) == []
    assert isinstance(read_trace(path)["delivered"], np.ndarray)


def test_sparse_round_trip_equals_the_dense_trace(tmp_path: Path) -> None:
    s = random_scenario(SPARSE_ABOVE + 4, seed=2, schedule="random:1-3", steps=6)
    trace = simulate(s)
    assert trace.delivered.any()
    save_run(trace, tmp_path)
    path = tmp_path / "trace.npz"
    assert "delivered.npy" not in members(path)
    assert {"delivered_keys.npy", "delivered_counts.npy"} <= members(path)
    doc = read_schema(path)
    assert doc is not None and doc["delivered"] == "sparse"
    assert doc["arrays"]["delivered_keys"]["shape"] == [int(trace.delivered.sum())]
    back = load_run(tmp_path)
    # the sparse form stays sparse until delivered is read
    assert isinstance(back.__dict__["_delivered"], SparseDelivered)
    assert back.summary() == trace.summary()
    assert isinstance(back.__dict__["_delivered"], SparseDelivered)
    np.testing.assert_array_equal(back.delivered, trace.delivered)  # now dense, equal
    assert compare_traces(back, trace, atol=0.0) == []
    np.testing.assert_array_equal(load_arrays(path)["delivered"], trace.delivered)
    sparse = SparseDelivered.from_dense(trace.delivered)
    for k in range(trace.steps):
        i, j = np.nonzero(trace.delivered[k])
        np.testing.assert_array_equal(sparse.step(k), i * s.n + j)


def test_a_large_team_does_not_need_k_n_squared_bytes(tmp_path: Path) -> None:
    """1000 agents, 1000 steps: about 8 bytes per delivery on disk, not K N^2 = 1 GB, and
    read back without densifying (only a step's keys are asked for)."""
    n, k = 1000, 1000
    s = random_scenario(n, seed=1, steps=k)
    rng = np.random.default_rng(0)
    steps = [np.unique(rng.integers(0, n * n, size=40)) for _ in range(k)]
    delivered = SparseDelivered.from_steps(n, steps)
    sent = np.ones((k, n), dtype=np.bool_)
    trace = Trace(scenario=s, positions=np.zeros((k + 1, n, 2)), controls=np.zeros((k, n, 2)),
                  sent=sent, ranges=np.ones((k, n)), energy=np.ones((k, n)),
                  delivered=delivered,  # type: ignore[arg-type]
                  lost=np.zeros((k, n), dtype=np.int64))
    tmp_path.joinpath("scenario.toml").write_text(to_toml(s))
    from rangeswarm.runs.trace import trace_arrays

    write_trace(tmp_path / "trace.npz", trace_arrays(trace), n)
    assert isinstance(trace.__dict__["_delivered"], SparseDelivered)  # never densified
    with zipfile.ZipFile(tmp_path / "trace.npz") as z:
        raw = sum(i.file_size for i in z.infolist() if i.filename.startswith("delivered"))
    assert raw < 8 * delivered.keys.size + 16 * k + 1024 < k * n * n // 1000
    back = load_run(tmp_path)
    got = back.delivered_sparse()
    np.testing.assert_array_equal(got.counts, delivered.counts)
    np.testing.assert_array_equal(got.keys, delivered.keys)
    np.testing.assert_array_equal(got.step(k - 1), steps[-1])
    assert isinstance(back.__dict__["_delivered"], SparseDelivered)


@pytest.mark.parametrize(
    ("counts", "keys", "message"),
    [
        ([2, 1], [0, 5], "length differs"),
        ([2, 1], [0, 5, 16], "outside"),
        ([2, 1], [5, 3, 1], "strictly increasing"),
        ([-1, 4], [1, 2, 3], "not a sparse"),
    ],
)
def test_corrupt_sparse_delivered_is_refused(tmp_path: Path, counts: list[int],
                                             keys: list[int], message: str) -> None:
    path = tmp_path / "trace.npz"
    np.savez_compressed(path, positions=np.zeros((3, 4, 2)),
                        delivered_counts=np.array(counts), delivered_keys=np.array(keys))
    with pytest.raises(TraceFileError, match=message):
        read_trace(path)


def test_files_without_schema_still_load(tmp_path: Path) -> None:
    """A trace.npz written before the schema member existed (plain np.savez)."""
    trace = simulate(replace(PAPER, steps=20))
    save_run(trace, tmp_path)
    np.savez_compressed(tmp_path / "trace.npz", **trace.arrays())  # type: ignore[arg-type]
    assert read_schema(tmp_path / "trace.npz") is None
    assert compare_traces(load_run(tmp_path), trace, atol=0.0) == []


def test_review_and_figures_load_a_sparse_run(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    s = random_scenario(SPARSE_ABOVE + 1, seed=3, steps=3)
    run = tmp_path / "run"
    assert main(["simulate", str(_write(tmp_path, s)), "--out", str(run), "--quiet",
                 "--no-record"]) == 0
    assert "delivered_keys.npy" in members(run / "trace.npz")
    capsys.readouterr()
    assert main(["review", str(run), "--json"]) == 0
    reviewed = json.loads(capsys.readouterr().out)
    written = json.loads((run / "summary.json").read_text())
    assert reviewed == {k: written[k] for k in reviewed}
    from rangeswarm.viz.figures import load_trace  # what `swarm figures` draws from

    assert compare_traces(load_trace(run), simulate(s), atol=0.0) == []


def _write(tmp_path: Path, s: object) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(to_toml(s))  # type: ignore[arg-type]
    return path


def test_only_the_loader_opens_trace_files() -> None:
    """Every module and test that reads trace.npz does it through rangeswarm.runs.tracefile."""
    offenders = []
    for folder in ("rangeswarm", "channel", "agents", "viz", "bench", "deploy", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            if path.name in ("tracefile.py", "test_tracefile.py"):
                continue
            if "trace.npz" in text and ("np.load(" in text or "np.savez" in text):
                offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []


@pytest.mark.parametrize("n", [5, SPARSE_ABOVE + 1])
def test_real_time_extras_round_trip_in_both_forms(tmp_path: Path, n: int) -> None:
    """dropped_to follows delivered's dense-or-sparse rule; delivery_latency is one value
    per delivery in delivered's key order, read back dense with NaN elsewhere."""
    rng = np.random.default_rng(n)
    k = 3
    delivered = rng.random((k, n, n)) < 0.01
    dropped = (rng.random((k, n, n)) < 0.01) & ~delivered
    pairs = SparseDelivered.from_dense(delivered)
    lat = rng.random(pairs.keys.size)
    arrays = {"positions": np.zeros((k + 1, n, 2)), "delivered": pairs,
              "dropped_to": SparseDelivered.from_dense(dropped), "delivery_latency": lat}
    write_trace(tmp_path / "t.npz", arrays, n)
    stored = set(np.load(tmp_path / "t.npz").files)
    assert ("dropped_to_keys" in stored) == (n > SPARSE_ABOVE)
    back = load_arrays(tmp_path / "t.npz")
    np.testing.assert_array_equal(back["dropped_to"], dropped)
    want = np.full((k, n, n), np.nan)
    want[delivered] = lat
    np.testing.assert_array_equal(back["delivery_latency"], want)
    assert back["delivery_latency"].shape == (k, n, n)
