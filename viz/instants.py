"""Transmission instants in recordings: who transmits at each step, drawn and read back.

What the agents' schedules or their send policy (docs/policies.md, section 9) made them do,
per step k, on timelines ``step`` and ``sim_time``, from the StepRecords' ``sent`` (so under
either clock):

- ``series/instants``: SeriesPoints, one series per agent: a marker at value i + 1 (agent
  i's row, counted from 1 as the default names are) at each step where agent i transmits;
  NaN, which draws nothing, where it is silent;
- ``series/transmissions``: Scalars (N), each agent's running count of its transmissions,
  step k included;
- ``world/senders``: Ellipses2D, a ring in the agent's colour around each agent that
  transmits at k (empty when nobody does): a range of 0 draws no disk in ``world/ranges``.

``disagreement`` checks both series of a recording read back against a trace's ``sent``
(rangeswarm.viz.readback, summary.json's ``recording``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rangeswarm.model.laws import BoolArray

INSTANTS = "series/instants"
COUNTS = "series/transmissions"
SENDERS = "world/senders"
SCALARS = "Scalars:scalars"
RING = 2.2  # a sender's ring, in agents' radii
WINDOW = 100  # steps up to the cursor that the instants' view shows

Send = Callable[..., None]  # the Recorder's send(entity, *column groups)


def views(T: float, n: int) -> tuple[rrb.TimeSeriesView, rrb.TimeSeriesView]:
    """The instants' view (a row per agent, the WINDOW steps up to the cursor) and the
    running counts' (the agents' colours are named in the ranges' legend)."""
    window = [rrb.VisibleTimeRange("step", start=rrb.TimeRangeBoundary.cursor_relative(
                  seq=-WINDOW), end=rrb.TimeRangeBoundary.cursor_relative()),
              rrb.VisibleTimeRange("sim_time", start=rrb.TimeRangeBoundary.cursor_relative(
                  seconds=-WINDOW * T), end=rrb.TimeRangeBoundary.cursor_relative())]
    return (rrb.TimeSeriesView(origin=INSTANTS, name=f"transmission instants, last {WINDOW} "
                               "steps (row = agent)", time_ranges=window,
                               axis_y=rrb.ScalarAxis(range=(0.5, n + 0.5), zoom_lock=True),
                               plot_legend=rrb.PlotLegend("RightTop", visible=False)),
            rrb.TimeSeriesView(origin=COUNTS, name="transmissions per agent (running count)",
                               plot_legend=rrb.PlotLegend("LeftTop", visible=False)))


class Instants:
    """The Recorder's part for the instants: the static styles, each batch's columns (the
    running counts carried from batch to batch), the senders cleared at the end."""

    def __init__(self, names: list[str], colors: np.ndarray, radius: float) -> None:
        self.names, self.colors, self.radius = names, colors, radius
        n = len(names)
        self.rows = np.arange(1, n + 1, dtype=np.float64)  # 1-based, as default names are
        self.count = np.zeros(n, dtype=np.int64)  # transmissions so far, per agent

    def static(self, log: Callable[..., None]) -> None:
        """What does not change: colours, names, marker sizes, the rings' width."""
        log(INSTANTS, rr.SeriesPoints(colors=self.colors, names=self.names,
                                      marker_sizes=3.0), static=True)
        log(COUNTS, rr.SeriesLines(colors=self.colors, names=self.names, widths=1.5,
                                   interpolation_mode="StepAfter"), static=True)
        log(SENDERS, rr.Ellipses2D.from_fields(line_radii=0.5 * self.radius, draw_order=25.0),
            static=True)

    def send(self, send: Send, sent: BoolArray, pos: np.ndarray,
             who: tuple[np.ndarray, ...]) -> None:
        """The columns of a batch of steps: ``sent`` (B, N), ``pos`` (B, N, 2), ``who``
        = np.nonzero(sent)."""
        b, n = sent.shape
        counts = self.count + np.cumsum(sent, axis=0)
        self.count = counts[-1]
        per_row = [n] * b
        send(INSTANTS, rr.Scalars.columns(
            scalars=pa.array(np.where(sent, self.rows, np.nan).ravel())).partition(per_row))
        send(COUNTS, rr.Scalars.columns(
            scalars=pa.array(counts.ravel().astype(np.float64))).partition(per_row))
        ring = np.full((who[0].size, 2), RING * self.radius)
        send(SENDERS, rr.Ellipses2D.columns(centers=pos[who], half_sizes=ring,
                                            colors=self.colors[who[1]])
             .partition(sent.sum(axis=1)))

    def finish(self, log: Callable[..., None]) -> None:
        """Nobody transmits at step K: no ring."""
        log(SENDERS, rr.Ellipses2D.from_fields(centers=np.zeros((0, 2)),
                                               half_sizes=np.zeros((0, 2))))


@dataclass(frozen=True)
class Logged:
    """The instants' series as read back: per series, its steps and rows (steps, N)."""

    instants: tuple[np.ndarray, np.ndarray]
    counts: tuple[np.ndarray, np.ndarray]


def logged(batches: dict[str, list[pa.RecordBatch]], n: int) -> Logged | None:
    """The two series from the record batches of their entities (``/series/...``); None
    if the recording has neither (made before they were recorded)."""
    got = []
    for entity in (INSTANTS, COUNTS):
        parts = [b for b in batches.get(f"/{entity}", []) if SCALARS in b.schema.names]
        ks = [b.column("step").to_numpy() for b in parts]
        rows = [np.asarray(b.column(SCALARS).flatten().to_numpy(zero_copy_only=False),
                           dtype=np.float64).reshape(-1, n) for b in parts]
        got.append((np.concatenate(ks) if ks else np.zeros(0, dtype=np.int64),
                    np.concatenate(rows) if rows else np.zeros((0, n))))
    if not got[0][0].size and not got[1][0].size:
        return None
    return Logged(got[0], got[1])


def prefix(series: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The rows of the consecutive steps 0, 1, ... that a series holds, in step order (a
    recording cut short may end in the middle of a batch)."""
    ks, rows = series
    unique, first = np.unique(ks, return_index=True)
    gap = np.flatnonzero(unique != np.arange(unique.size))
    count = int(gap[0]) if gap.size else int(unique.size)
    return rows[first[:count]]


def disagreement(got: Logged, sent: BoolArray, steps: int) -> str | None:
    """Which series disagrees with ``sent`` over the first ``steps`` steps (those it
    holds), or None: the markers exactly where each agent transmits, at its row, and the
    running counts."""
    sent = np.asarray(sent[:steps], dtype=np.bool_)
    rows = np.broadcast_to(np.arange(1, sent.shape[1] + 1, dtype=np.float64), sent.shape)
    for name, series, want in (
            ("transmission instants", got.instants, np.where(sent, rows, np.nan)),
            ("transmission counts", got.counts, np.cumsum(sent, axis=0))):
        held = prefix(series)[:steps]
        if not np.array_equal(held, want[: len(held)], equal_nan=True):
            return name
    return None
