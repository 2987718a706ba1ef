"""Log a run to a Rerun RecordingStream, one StepRecord at a time.

The same ``Recorder`` serves the simulator (``records(trace)``) and the live telemetry of the
emulator. Per step k it logs, on timelines ``step`` (k) and ``sim_time`` (k T):

- ``world/agents``: one batched Points2D of r[k] with the scenario's names;
- ``world/ranges``: Ellipses2D of the ranges transmitted at k (empty when nobody sends);
- ``world/links``: Arrows2D i -> j for every delivery, shortened so the heads show;
- ``world/trails``: the segments r[k] -> r[k+1] (the blueprint shows them from the start);
- ``world/grid`` and ``world/ticks`` (static): grid lines at a round spacing over the
  initial team, their coordinates, and a scale bar, since a 2D view has no axes;
- ``world/lost`` and ``events``: lost edges (those the trace counts: in range and up at the
  sender's previous transmission, not now), as red marks and WARN text lines; a numerical
  loss (beyond the range by at most the tolerance, rangeswarm.model.numerical) in orange, its
  line saying so and by how much; every fault
  (an agent going down or coming back, deliveries dropped by a loss fault) as a WARN line,
  and the fault events of the real-time clock (``EventRecord``) as WARN lines at their step;
- ``series/range`` (each agent's latest transmitted range, held between transmissions),
  ``series/energy`` (each agent's and the team's cumulative energy), ``series/fixed`` (the
  team's beside the same team keeping its initial ranges, in its own view: that baseline is
  often ten times larger and would flatten the other lines), ``series/spread``: the curves
  of the paper's figures; ``series/log_spread``: log10 of the spread beside log10 of the
  consensus tolerance (Rerun 0.41's plots have no log axis);
- ``series/instants``, ``series/transmissions`` and ``world/senders``: each agent's
  transmission instants, its running count of them, and a ring around this step's
  senders (rangeswarm.viz.instants);
- ``data/step``: exact copies of what ``swarm review`` reads back (AnyValues).

The scenario TOML is logged once as the static TextDocument ``scenario``.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from rangeswarm.model.laws import BoolArray, FloatArray, delivery, pairwise_distances, spread
from rangeswarm.model.numerical import is_numerical
from rangeswarm.spec.scenario import Scenario, to_toml
from rangeswarm.viz import instants
from rangeswarm.viz.palette import (
    FEW,
    FIXED_COLOR,
    GRID_COLOR,
    SPREAD_COLOR,
    TEAM_COLOR,
    TOLERANCE_COLOR,
    agent_colors,
)
from rangeswarm.wire.telemetry import EndRecord, EventRecord, StepRecord

TIMELINES = ("step", "sim_time")
WORLD = ("world/agents", "world/ranges", "world/links", "world/trails", "world/lost",
         "world/grid", "world/ticks", instants.SENDERS)
LABELLED = 16  # agents' labels shown up to this many agents,
LABEL_GAP = 0.04  # while no two are closer than this share of the initial view's extent
LOG_FLOOR = 10.0  # decades below the tolerance where log10(spread) stops (0 has no log)
# Rerun's 2D views draw y downwards; the paper's plots have y upwards. Mirroring each world
# entity keeps the logged (and hovered) coordinates true while the picture matches the paper.
Y_UP = rr.Transform3D(scale=[1.0, -1.0, 1.0])
LOST_COLOR = (230, 30, 30)
INFO_COLOR = (110, 110, 110)
WARN_COLOR = (230, 140, 0)


def shorten(origins: FloatArray, targets: FloatArray, gap: float) -> FloatArray:
    """Vectors origin -> target shortened by ``gap`` at the head (never reversed)."""
    vectors = targets - origins
    length = np.hypot(vectors[:, 0], vectors[:, 1])
    keep = np.clip(length - gap, 0.0, None) / np.where(length > 0.0, length, 1.0)
    return vectors * keep[:, None]


def padded_box(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The initial team's bounding box, padded: (low, high) corners."""
    pos = scenario.positions()
    low, high = pos.min(axis=0), pos.max(axis=0)
    pad = 0.15 * float(np.max(high - low)) + 0.5
    return low - pad, high + pad


def world_bounds(scenario: Scenario) -> rrb.VisualBounds2D:
    """The padded initial box as the world view's initial bounds."""
    low, high = padded_box(scenario)
    return rrb.VisualBounds2D(x_range=[low[0], high[0]],
                              y_range=[-high[1], -low[1]])  # y up: see Y_UP


def round_step(extent: float, lines: int = 6) -> float:
    """A spacing of 1, 2 or 5 times a power of ten giving about ``lines`` lines."""
    raw = extent / lines
    power = 10.0 ** np.floor(np.log10(raw))
    return float(min((m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw),
                     default=10.0 * power))


def world_grid(scenario: Scenario) -> tuple[np.ndarray, list[str], np.ndarray, float]:
    """Grid lines over the padded initial box and a scale bar at its lower left: strips
    (M, 2, 2), the labels of their ends (the coordinates), where those labels go, the
    spacing."""
    low, high = padded_box(scenario)
    step = round_step(float(np.max(high - low)))
    xs = np.arange(np.ceil(low[0] / step), np.floor(high[0] / step) + 1) * step
    ys = np.arange(np.ceil(low[1] / step), np.floor(high[1] / step) + 1) * step
    strips = [[[x, low[1]], [x, high[1]]] for x in xs] + [[[low[0], y], [high[0], y]]
                                                         for y in ys]
    labels = [f"x={x:g}" for x in xs] + [f"y={y:g}" for y in ys]
    at = [[x, low[1]] for x in xs] + [[low[0], y] for y in ys]
    bar = [low[0] + 0.5 * step, low[1] + 0.5 * step]
    strips.append([bar, [bar[0] + step, bar[1]]])
    labels.append(f"scale {step:g}")
    at.append([bar[0] + 0.5 * step, bar[1]])
    return np.array(strips), labels, np.array(at), step


def labels_shown(pos: np.ndarray, extent: float) -> np.ndarray:
    """(B,) whether the agents' labels show at each of the steps ``pos`` (B, N, 2): up to
    LABELLED agents, while no two are closer than LABEL_GAP of ``extent`` (the labels of
    a team near consensus would pile up)."""
    b, n = pos.shape[:2]
    if n > LABELLED:
        return np.zeros(b, dtype=np.bool_)
    if n < 2:
        return np.ones(b, dtype=np.bool_)
    gaps = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    gaps[:, np.arange(n), np.arange(n)] = np.inf
    shown: np.ndarray = gaps.min(axis=(1, 2)) >= LABEL_GAP * extent
    return shown


def log_spread(spread_k: np.ndarray, tolerance: float) -> np.ndarray:
    """(B, 2): log10 of the spread (floored LOG_FLOOR decades below the tolerance) and
    log10 of the tolerance."""
    floor = np.log10(tolerance) - LOG_FLOOR
    with np.errstate(divide="ignore"):
        logs = np.maximum(np.log10(spread_k), floor)
    return np.column_stack([logs, np.full_like(logs, np.log10(tolerance))])


def blueprint(scenario: Scenario) -> rrb.Blueprint:
    """World and transmission instants on the left; ranges, transmissions, energy and
    spread curves and the event log on the right. Above FEW agents the per-agent legends
    are hidden (hover names a line)."""
    few = scenario.n <= FEW
    since_start = [
        rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.cursor_relative())
        for t in TIMELINES
    ]
    world = rrb.Spatial2DView(
        origin="world", name="swarm", visual_bounds=world_bounds(scenario),
        overrides={"world/trails": rrb.VisibleTimeRanges(since_start),
                   "world/lost": rrb.VisibleTimeRanges(since_start)},
    )
    sends, counts = instants.views(scenario.T, scenario.n)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, sends, row_shares=[3, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="series/range", name="transmit ranges",
                                   plot_legend=rrb.PlotLegend("RightTop", visible=few)),
                counts,
                rrb.TimeSeriesView(origin="series/energy", name="cumulative energy",
                                   plot_legend=rrb.PlotLegend("LeftTop", visible=few)),
                rrb.TimeSeriesView(origin="series/fixed",
                                   name="team energy against fixed initial ranges",
                                   plot_legend=rrb.PlotLegend("LeftTop")),
                rrb.TimeSeriesView(origin="series/log_spread",
                                   name="log10 spread (max distance) and tolerance",
                                   plot_legend=rrb.PlotLegend("RightTop")),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[3, 2, 3, 2, 2, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class Recorder:
    """Logs one run of ``scenario`` to ``stream`` (never the global recording).

    Steps are buffered and sent as columns (``send_columns``, one call per entity) every
    ``batch`` steps, on ``flush()`` and on ``finish()``: one ``rr.log`` per entity and step
    would cost about a millisecond per step. Lost edges are logged at once. With
    ``up_events`` (the real-time clock) agents going down or coming back are logged from
    their EventRecords only, not again from the steps' ``up``.
    """

    def __init__(self, stream: rr.RecordingStream, scenario: Scenario, run: str = "",
                 batch: int = 256, up_events: bool = False) -> None:
        self.stream = stream
        self.up_events = up_events
        self.scenario = scenario
        self.run = run
        self.batch = batch
        n = scenario.n
        self.names = scenario.names()
        self.colors = agent_colors(n)
        self.steps = 0
        self.cumulative = np.zeros(n + 2)  # agents, team, team with fixed initial ranges
        e = scenario.energy
        self.fixed_cost = e.epsilon * scenario.initial_ranges() ** e.alpha
        self.last_reached = np.zeros((n, n), dtype=np.bool_)
        self.was_up = np.ones(n, dtype=np.bool_)
        self.scheduled = {(c.agent, c.step) for c in scenario.faults.crashes}
        self.last: StepRecord | None = None
        self.pending: list[tuple[StepRecord, np.ndarray]] = []  # with cumulative energy
        self.held = np.full(n, np.nan)  # range of each agent's latest transmission
        self.radius = 0.02 * max(1.0, float(spread(scenario.positions())))
        low, high = padded_box(scenario)
        self.extent = float(np.max(high - low))
        self.instants = instants.Instants(self.names, self.colors, self.radius)
        stream.send_blueprint(blueprint(scenario), make_active=True, make_default=True)
        self._static()

    def _static(self) -> None:
        s, log, r = self.scenario, self.stream.log, self.radius
        log("scenario", rr.TextDocument(to_toml(s)), static=True)
        for entity in WORLD:
            log(entity, Y_UP, static=True)
        log("run", rr.AnyValues(run=self.run, planned_steps=s.steps, T=s.T), static=True)
        # what does not change from step to step is logged once
        log("world/agents", rr.Points2D.from_fields(
            labels=self.names, colors=self.colors, radii=r, draw_order=30.0), static=True)
        strips, labels, at, _ = world_grid(s)
        log("world/grid", rr.LineStrips2D(
            strips, colors=[GRID_COLOR] * (len(strips) - 1) + [(60, 60, 60)],
            radii=[0.15 * r] * (len(strips) - 1) + [0.6 * r], draw_order=1.0), static=True)
        log("world/ticks", rr.Points2D(at, radii=0.01 * r, labels=labels, show_labels=True,
                                       colors=GRID_COLOR[:3], draw_order=2.0), static=True)
        log("world/trails", rr.LineStrips2D.from_fields(
            colors=self.colors, radii=0.3 * r, draw_order=5.0), static=True)
        log("world/ranges", rr.Ellipses2D.from_fields(line_radii=0.4 * r, draw_order=10.0),
            static=True)
        log("world/links", rr.Arrows2D.from_fields(radii=0.25 * r, draw_order=20.0),
            static=True)
        log("series/range", rr.SeriesLines(colors=self.colors, names=self.names, widths=1.5,
                                           interpolation_mode="StepAfter"), static=True)
        log("series/energy", rr.SeriesLines(
            colors=[*self.colors, TEAM_COLOR], names=[*self.names, "team"],
            widths=[1.5] * s.n + [2.5]), static=True)
        log("series/fixed", rr.SeriesLines(
            colors=[TEAM_COLOR, FIXED_COLOR], names=[f"team, {s.policy}",
                                                     "team, fixed initial ranges"],
            widths=[2.5, 2.5]), static=True)
        self.instants.static(log)
        log("series/spread", rr.SeriesLines(colors=[SPREAD_COLOR], names=["spread"],
                                            widths=2.0), static=True)
        log("series/log_spread", rr.SeriesLines(
            colors=[SPREAD_COLOR, TOLERANCE_COLOR],
            names=["log10 spread", f"log10 tolerance ({s.tolerance:g})"], widths=[2.0, 1.5]),
            static=True)
        self._time(0)
        log("events", rr.TextLog(
            f"run {self.run or '?'}: scenario {s.name}, {s.n} agents, {s.steps} steps planned, "
            f"policy {s.policy}, send policy {s.send_policy}", level=rr.TextLogLevel.INFO,
            color=INFO_COLOR))

    def _time(self, k: int) -> None:
        self.stream.set_time("step", sequence=k)
        self.stream.set_time("sim_time", duration=k * self.scenario.T)

    def log(self, r: StepRecord) -> None:
        """Log step ``r.k`` (records arrive in step order)."""
        if r.n != self.scenario.n:
            raise ValueError(f"step {r.k} has {r.n} agents, the scenario {self.scenario.n}")
        self._lost(r)
        self._faults(r)
        e = r.energy
        self.cumulative += np.concatenate([e, [e.sum(), self.fixed_cost[r.sent].sum()]])
        self.pending.append((r, self.cumulative.copy()))
        self.steps, self.last = r.k + 1, r
        if len(self.pending) >= self.batch:
            self.flush()

    def flush(self) -> None:
        """Send the buffered steps."""
        if not self.pending:
            return
        rs = [r for r, _ in self.pending]
        ks = np.array([r.k for r in rs])
        b, n = len(rs), self.scenario.n
        cumulative = np.stack([c for _, c in self.pending])
        self.pending = []
        pos = np.stack([r.positions for r in rs])  # (B, N, 2)
        nxt = np.stack([r.next_positions for r in rs])
        ranges = np.stack([r.ranges for r in rs])
        sent = np.stack([r.sent for r in rs])
        delivered = np.stack([r.delivered for r in rs])
        index = [rr.TimeColumn("step", sequence=ks),
                 rr.TimeColumn("sim_time", duration=ks * self.scenario.T)]

        def send(entity: str, *columns: rr.ComponentColumnList) -> None:
            self.stream.send_columns(entity, indexes=index,
                                     columns=[c for group in columns for c in group])

        def rows(width: int | np.ndarray) -> list[int]:
            return [int(w) for w in np.broadcast_to(width, (b,))]

        def flat(a: np.ndarray) -> pa.Array:  # a numpy array would be converted row by row
            return pa.array(a.ravel())

        send("data/step",
             rr.AnyValues.columns(positions=flat(pos), next_positions=flat(nxt),
                                  controls=flat(np.stack([r.controls for r in rs]))
                                  ).partition(rows(2 * n)),
             rr.AnyValues.columns(ranges=flat(ranges), sent=flat(sent),
                                  energy=flat(np.stack([r.energy for r in rs])),
                                  lost=flat(np.stack([r.lost for r in rs])),
                                  dropped=flat(np.stack([r.dropped_or_zeros() for r in rs])),
                                  up=flat(np.stack([r.up_or_ones() for r in rs]))
                                  ).partition(rows(n)),
             rr.AnyValues.columns(delivered=flat(delivered)).partition(rows(n * n)))
        send("world/agents", rr.Points2D.columns(positions=pos.reshape(-1, 2)).partition(rows(n)),
             rr.Points2D.columns(show_labels=labels_shown(pos, self.extent).tolist()))
        send("world/trails", rr.LineStrips2D.columns(
            strips=np.stack([pos, nxt], axis=2).reshape(-1, 2, 2).astype(np.float32)
        ).partition(rows(n)))
        who = np.nonzero(sent)  # (step row, agent) of every transmission
        send("world/ranges", rr.Ellipses2D.columns(
            centers=pos[who], half_sizes=np.repeat(ranges[who][:, None], 2, axis=1),
            colors=self.colors[who[1]]).partition(sent.sum(axis=1)))
        self.instants.send(send, sent, pos, who)
        row, src, dst = np.nonzero(delivered)
        origins = pos[row, src]
        send("world/links", rr.Arrows2D.columns(
            origins=origins, vectors=shorten(origins, pos[row, dst], 1.6 * self.radius),
            colors=self.colors[src]).partition(delivered.sum(axis=(1, 2))))
        held = np.empty_like(ranges)  # the range of each agent's latest transmission
        for i, row in enumerate(ranges):
            self.held = np.where(np.isnan(row), self.held, row)
            held[i] = self.held
        send("series/range", rr.Scalars.columns(scalars=held.ravel()).partition(rows(n)))
        send("series/energy", rr.Scalars.columns(scalars=cumulative[:, :n + 1].ravel())
             .partition(rows(n + 1)))
        send("series/fixed", rr.Scalars.columns(scalars=cumulative[:, n:].ravel())
             .partition(rows(2)))
        spread_k = spread(pos)
        send("series/spread", rr.Scalars.columns(scalars=spread_k))
        send("series/log_spread", rr.Scalars.columns(
            scalars=log_spread(spread_k, self.scenario.tolerance).ravel()).partition(rows(2)))

    def _faults(self, r: StepRecord) -> None:
        """Fault events of step k: agents down or back (``up``), dropped deliveries."""
        up = r.up_or_ones()
        if up.all() and self.was_up.all() and (r.dropped is None or not r.dropped.any()):
            return  # nothing to tell (the common step, at no cost)
        lines = []
        if self.up_events:  # the EventRecords say it (crash, died, restart, rejoin)
            self.was_up = up
        for i in np.flatnonzero(self.was_up & ~up).tolist():
            why = ("scheduled crash" if (i, r.k) in self.scheduled
                   else "its process died")
            lines.append(f"step {r.k}: agent {self.names[i]} down ({why})")
        lines += [f"step {r.k}: agent {self.names[i]} restarted, with no memory"
                  for i in np.flatnonzero(~self.was_up & up).tolist()]
        dropped = r.dropped_or_zeros()
        lines += [f"step {r.k}: loss fault dropped {dropped[i]} deliveries of "
                  f"{self.names[i]}'s transmission" for i in np.flatnonzero(dropped).tolist()]
        self.was_up = up
        if lines:
            self._time(r.k)
        for line in lines:
            self.stream.log("events", rr.TextLog(line, level=rr.TextLogLevel.WARN,
                                                 color=WARN_COLOR))

    def _lost(self, r: StepRecord) -> None:
        """Edges i -> j that i had in range (and up) at its previous transmission and not
        now: the trace's lost edges (a delivery dropped by the loss fault is not one).
        Without drops at k, who was in range is who was delivered to (the channel's own
        judgement); with drops, it is computed from the positions."""
        sent: BoolArray = r.sent
        if not sent.any():
            return
        up = r.up_or_ones()
        dist: FloatArray | None = None
        if r.dropped is None or not r.dropped.any():
            inside = r.delivered
        else:
            dist = pairwise_distances(r.positions)
            inside = delivery(dist, r.ranges, sent) & up[None, :]
        lost = self.last_reached & ~inside & sent[:, None]
        self.last_reached[sent] = inside[sent]
        src, dst = np.nonzero(lost)
        if src.size == 0:
            return
        if dist is None:
            dist = pairwise_distances(r.positions)
        tol = self.scenario.tolerance
        numerical = is_numerical(dist[src, dst], r.ranges[src], up[dst], tol)
        self._time(r.k)
        a, b = r.positions[src], r.positions[dst]
        self.stream.log("world/lost", rr.LineStrips2D(
            np.stack([a, b], axis=1), radii=0.6 * self.radius,
            colors=[WARN_COLOR if n else LOST_COLOR for n in numerical],
            labels=[f"{'numerical loss' if n else 'lost'} {self.names[i]}->{self.names[j]} "
                    f"@ {r.k}" for i, j, n in zip(src, dst, numerical, strict=True)],
            draw_order=40.0))
        for i, j, n in zip(src, dst, numerical, strict=True):
            gap, d = float(dist[i, j]), float(r.ranges[i])
            why = (f"numerical: distance {gap:.6g} exceeds range {d:.6g} by {gap - d:.2g} <= "
                   f"tolerance {tol:g}" if n else
                   f"distance {gap:.4g} > range {d:.4g}" if up[j] else
                   f"agent {self.names[j]} is down")
            self.stream.log("events", rr.TextLog(
                f"step {r.k}: edge {self.names[i]} -> {self.names[j]} lost ({why})",
                level=rr.TextLogLevel.WARN, color=WARN_COLOR if n else LOST_COLOR))

    def log_event(self, e: EventRecord) -> None:
        """A fault event as a WARN line of ``events`` at its step."""
        self._time(e.step)
        self.stream.log("events", rr.TextLog(f"step {e.step}: {e.text}",
                                             level=rr.TextLogLevel.WARN, color=WARN_COLOR))

    def finish(self, end: EndRecord | None = None) -> None:
        """Send what is buffered, show r[K] at step K, and log why the run ended (None: the
        stream was cut)."""
        self.flush()
        self._time(self.steps)
        if self.last is not None:
            final = self.last.next_positions
            self.stream.log("world/agents", rr.Points2D.from_fields(
                positions=final, show_labels=bool(labels_shown(final[None], self.extent)[0])))
            self.stream.log("world/ranges", rr.Ellipses2D.from_fields(
                centers=np.zeros((0, 2)), half_sizes=np.zeros((0, 2))))
            self.stream.log("world/links", rr.Arrows2D.from_fields(
                origins=np.zeros((0, 2)), vectors=np.zeros((0, 2))))
            self.instants.finish(self.stream.log)
        if end is None:
            text, level = f"stream ended after {self.steps} steps (interrupted)", "WARN"
        else:
            text = f"run ended after {end.steps} steps: {end.reason}"
            level = "INFO" if end.reason == "completed" else "WARN"
            if end.steps != self.steps:
                text += f" (recorded {self.steps} steps)"
                level = "WARN"
        self.stream.log("events", rr.TextLog(
            text, level=level, color=INFO_COLOR if level == "INFO" else WARN_COLOR))
