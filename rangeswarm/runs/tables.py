"""Tidy tables (pandas DataFrames) of traces and stress results; columns in docs/api.md.

pandas is an optional dependency (``pip install 'rangeswarm[analysis]'``), imported only
when a table is asked for. One row per observation, one column per variable:

- ``agent_table(trace)``: one row per step k = 0..K-1 and agent i.
- ``step_table(trace)``: one row per step k = 0..K-1 (team totals and the spread).
- ``delivery_table(trace)``: one row per delivery (k, sender i, receiver j), read from the
  sparse form of ``delivered`` (no K N^2 array).
- stress results: ``StressResult.to_frame`` (rangeswarm.study.stress), trials.csv's rows.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.runs.tracefile import SparseDelivered
from rangeswarm.spec.scenario import Scenario


class Trace(Protocol):
    """What a table reads of a trace (rangeswarm.runs.trace.Trace has it all); the trace
    module builds its frames here, so this module does not import it."""

    @property
    def scenario(self) -> Scenario: ...
    @property
    def positions(self) -> FloatArray: ...
    @property
    def controls(self) -> FloatArray: ...
    @property
    def sent(self) -> BoolArray: ...
    @property
    def ranges(self) -> FloatArray: ...
    @property
    def energy(self) -> FloatArray: ...
    @property
    def lost(self) -> IntArray: ...
    @property
    def dropped(self) -> IntArray: ...
    @property
    def up(self) -> BoolArray: ...
    @property
    def steps(self) -> int: ...
    def delivered_sparse(self) -> SparseDelivered: ...
    def spread(self) -> FloatArray: ...


class MissingPandas(ImportError):
    """pandas is needed for tables and is not installed."""


def pandas() -> Any:
    """The pandas module, or MissingPandas saying how to install it."""
    try:
        return importlib.import_module("pandas")
    except ImportError:
        raise MissingPandas("tables need pandas, an optional dependency: "
                            "pip install 'rangeswarm[analysis]' (or pip install pandas)") \
            from None


def agent_table(trace: Trace) -> Any:
    """Columns: step, time (k T), agent (0-based id), name, x, y (r_i[k]), ux, uy
    (u_i[k]), sent, range (NaN if silent), energy, reached (receivers of i's step-k
    transmission), heard (step-k messages i received), lost, dropped, up."""
    pd = pandas()
    k, n = trace.sent.shape
    sparse = trace.delivered_sparse()
    step = np.repeat(np.arange(k), sparse.counts)
    sender, receiver = np.divmod(sparse.keys, n)
    reached = np.zeros((k, n), dtype=np.int64)
    heard = np.zeros((k, n), dtype=np.int64)
    np.add.at(reached, (step, sender), 1)
    np.add.at(heard, (step, receiver), 1)
    names = np.array(trace.scenario.names(), dtype=object)
    return pd.DataFrame({
        "step": np.repeat(np.arange(k), n),
        "time": np.repeat(np.arange(k) * trace.scenario.T, n),
        "agent": np.tile(np.arange(n), k),
        "name": np.tile(names, k),
        "x": trace.positions[:k, :, 0].ravel(),
        "y": trace.positions[:k, :, 1].ravel(),
        "ux": trace.controls[:, :, 0].ravel(),
        "uy": trace.controls[:, :, 1].ravel(),
        "sent": trace.sent.ravel(),
        "range": trace.ranges.ravel(),
        "energy": trace.energy.ravel(),
        "reached": reached.ravel(),
        "heard": heard.ravel(),
        "lost": trace.lost.ravel(),
        "dropped": trace.dropped.ravel(),
        "up": trace.up.ravel(),
    })


def step_table(trace: Trace) -> Any:
    """Columns: step, time, spread (max pairwise distance at k), transmissions, deliveries,
    energy (team, at k), cumulative_energy (through k), lost."""
    pd = pandas()
    k = trace.steps
    energy = trace.energy.sum(axis=1)
    return pd.DataFrame({
        "step": np.arange(k),
        "time": np.arange(k) * trace.scenario.T,
        "spread": trace.spread()[:k],
        "transmissions": trace.sent.sum(axis=1),
        "deliveries": trace.delivered_sparse().counts,
        "energy": energy,
        "cumulative_energy": np.cumsum(energy),
        "lost": trace.lost.sum(axis=1),
    })


def delivery_table(trace: Trace) -> Any:
    """Columns: step, sender, receiver (0-based ids: receiver heard sender's step-k
    transmission), distance (between them at k)."""
    pd = pandas()
    sparse = trace.delivered_sparse()
    n = trace.scenario.n
    step = np.repeat(np.arange(trace.steps), sparse.counts)
    sender, receiver = np.divmod(sparse.keys, n)
    gap = trace.positions[step, sender] - trace.positions[step, receiver]
    return pd.DataFrame({"step": step, "sender": sender, "receiver": receiver,
                         "distance": np.hypot(gap[:, 0], gap[:, 1])})
