"""The figures of the paper's Section V for one run (matplotlib, Agg), PNG, PDF or SVG.

From a run directory: trace.npz if present, else its recording (session.rrd), so that a run
cut short still gets its figures. Partial runs (fewer steps than planned) say so in titles.

Readable from 2 to 1000 agents: up to ``FEW`` agents every agent has a legend entry (and
a label on the graphs); above, thin per-agent lines in a colour map (a colour bar names
the agents) under the team's aggregates (mean, median, envelope), and no legend per agent.
Time axes end at consensus plus a margin (``horizon``) unless the full horizon is asked.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from rangeswarm.model.laws import delivery, pairwise_distances
from rangeswarm.runs.atomic import replacing
from rangeswarm.runs.trace import RunDirError, Trace, load_run
from rangeswarm.viz.palette import FEW, MARGIN, MIN_TAIL, TEAM_COLOR, agent_colors, unit

__all__ = ["FIGURES", "MARGIN", "consensus_step", "held_ranges", "horizon", "load_trace",
           "make_figures", "save", "write_figures"]
FIGURES = ("trajectories", "topology", "x", "y", "ranges", "instants", "energy")
TEAM = unit(TEAM_COLOR)


def _warn(message: str) -> None:
    print(f"swarm: warning: {message}", file=sys.stderr)


def _from_log(run_dir: Path, warn: Callable[[str], None]) -> Trace:
    from rangeswarm.engine.steplog import read_log

    log = read_log(run_dir)
    if log.damage is not None:
        warn(log.damage)
    return log.trace


def _from_recording(run_dir: Path, warn: Callable[[str], None]) -> Trace:
    from rangeswarm.viz.review import read_recording

    return read_recording(run_dir).trace


def load_trace(run_dir: Path, warn: Callable[[str], None] = _warn) -> Trace:
    """The run's trace: trace.npz, else the emulator's step log steps.bin (a launcher
    killed by SIGKILL, or a full disk, leaves no trace.npz), else rebuilt from the run's
    recording. A source that is damaged is warned about (``warn``, one line) and the next
    one is read; of a damaged steps.bin, the steps before the first damaged record are
    (warned about). RunDirError (or RecordingError) when no source is usable."""
    from rangeswarm.viz.review import RecordingError

    readers: tuple[tuple[str, Callable[[], Trace]], ...] = (
        ("trace.npz", lambda: load_run(run_dir)),
        ("steps.bin", lambda: _from_log(run_dir, warn)),
        ("session.rrd", lambda: _from_recording(run_dir, warn)))
    sources = [(name, read) for name, read in readers if (run_dir / name).is_file()]
    if not sources:
        return _from_recording(run_dir, warn)  # says that there is no recording
    for at, (_, read) in enumerate(sources):
        try:
            return read()
        except (RunDirError, RecordingError) as exc:
            if at == len(sources) - 1:
                raise
            warn(f"{exc}; reading {sources[at + 1][0]} instead")
    raise AssertionError("unreachable")



def consensus_step(trace: Trace) -> int | None:
    """The first recorded step whose spread is within the scenario's tolerance."""
    hits = np.flatnonzero(trace.spread() <= trace.scenario.tolerance)
    return int(hits[0]) if hits.size else None


def horizon(trace: Trace, margin: float | None = MARGIN) -> int:
    """The steps the time axes show: consensus step c plus ``max(MIN_TAIL, margin c)``,
    within the run; all of them without consensus or with ``margin`` None."""
    c = consensus_step(trace)
    if margin is None or c is None:
        return trace.steps
    return min(trace.steps, c + max(MIN_TAIL, int(np.ceil(margin * c))))


def held_ranges(trace: Trace, k: int) -> np.ndarray:
    """(k, N) range of each agent's latest transmission up to each step (NaN before it)."""
    sent = trace.sent[:k]
    last = np.maximum.accumulate(np.where(sent, np.arange(k)[:, None], -1), axis=0)
    held = trace.ranges[:k][np.clip(last, 0, None), np.arange(trace.scenario.n)]
    return np.where(last >= 0, held, np.nan)


@dataclass(frozen=True)
class View:
    """A trace as drawn: its colours, whether it has many agents, the steps shown."""

    trace: Trace
    k: int  # steps shown: positions 0..k, steps 0..k-1
    colors: np.ndarray  # (N, 3) in 0..1

    @property
    def many(self) -> bool:
        return self.trace.scenario.n > FEW

    @property
    def width(self) -> float:
        """Per-agent line width: thinner as the team grows."""
        return 1.8 if not self.many else float(np.clip(6.0 / np.sqrt(self.trace.scenario.n),
                                                       0.35, 1.2))

    def time(self, points: int) -> np.ndarray:
        return np.arange(points) * self.trace.scenario.T

    def title(self, what: str) -> str:
        tr, s = self.trace, self.trace.scenario
        text = f"{what} ({s.name}, {s.n} agents, policy {s.policy})"
        if self.k < tr.steps:
            text += f"\nshown to step {self.k} of {tr.steps}: consensus plus a margin"
        if tr.steps < s.steps:
            text += f"\npartial run: {tr.steps} of {s.steps} steps"
        return text


def view(trace: Trace, margin: float | None = MARGIN) -> View:
    colors = agent_colors(trace.scenario.n).astype(np.float64) / 255.0
    return View(trace, horizon(trace, margin), colors)


def agent_lines(ax: Axes, v: View, xs: np.ndarray, ys: np.ndarray, **kw: object) -> None:
    """One line per agent (columns of ``xs``/``ys``); many agents: one LineCollection."""
    if not v.many:
        for i, name in enumerate(v.trace.scenario.names()):
            ax.plot(xs[:, i], ys[:, i], color=v.colors[i], lw=v.width, label=f"agent {name}",
                    **kw)  # type: ignore[arg-type]
        return
    segments = [np.column_stack([xs[:, i], ys[:, i]]) for i in range(xs.shape[1])]
    ax.add_collection(LineCollection(segments, colors=v.colors, linewidths=v.width,
                                     alpha=0.75, zorder=1))
    ax.autoscale_view()


def agent_colorbar(fig: Figure, ax: Axes, v: View) -> None:
    """Above FEW agents the colour bar is the agents' legend (numbered 1..N)."""
    n = v.trace.scenario.n
    norm = (BoundaryNorm(np.arange(n + 1) + 0.5, n) if n <= 32  # else continuous
            else Normalize(1, n))
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=ListedColormap(v.colors))
    bar = fig.colorbar(mappable, ax=ax, fraction=0.04, pad=0.02, aspect=30)
    bar.set_label("agent")
    bar.ax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(8, integer=True))


def legend(ax: Axes, v: View, loc: Any = "best") -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc=loc)


def team_band(ax: Axes, t: np.ndarray, values: np.ndarray, centre: str) -> None:
    """The team's median or mean (``centre``) and its min..max envelope over agents."""
    with np.errstate(all="ignore"):
        ok = ~np.all(np.isnan(values), axis=1)
        low = np.where(ok, np.nanmin(np.where(ok[:, None], values, 0.0), axis=1), np.nan)
        high = np.where(ok, np.nanmax(np.where(ok[:, None], values, 0.0), axis=1), np.nan)
        mid = (np.nanmedian if centre == "median" else np.nanmean)(
            np.where(ok[:, None], values, 0.0), axis=1)
    ax.fill_between(t, low, high, color="0.6", alpha=0.25, lw=0, label="team min..max",
                    zorder=0)
    ax.plot(t, np.where(ok, mid, np.nan), color=TEAM, lw=2.4, label=f"team {centre}",
            zorder=3)


def mark_consensus(ax: Axes, v: View) -> None:
    c = consensus_step(v.trace)
    if c is not None and c <= v.k:
        ax.axvline(c * v.trace.scenario.T, color="0.35", ls=":", lw=1.2,
                   label=f"consensus, step {c}")


def trajectories(v: View) -> Figure:
    fig, ax = plt.subplots(figsize=(6.5, 5.5), layout="constrained")
    pos, names = v.trace.positions[: v.k + 1], v.trace.scenario.names()
    agent_lines(ax, v, pos[:, :, 0], pos[:, :, 1])
    size = 7.0 if not v.many else float(np.clip(20.0 / np.sqrt(v.trace.scenario.n), 1.5, 5.0))
    ax.scatter(pos[0, :, 0], pos[0, :, 1], s=size ** 2, facecolors="white",
               edgecolors=v.colors.tolist(), linewidths=1.5 if not v.many else 0.6, zorder=4)
    ax.scatter(pos[-1, :, 0], pos[-1, :, 1], s=(1.6 * size) ** 2, marker="*", c=v.colors,
               zorder=5)
    if not v.many:
        for i, name in enumerate(names):
            ax.annotate(name, tuple(pos[0, i]), textcoords="offset points", xytext=(7, 5),
                        color=v.colors[i], fontweight="bold")
    else:
        centre = pos.mean(axis=1)
        ax.plot(centre[:, 0], centre[:, 1], color=TEAM, lw=2.2, label="team centroid",
                zorder=6)
        agent_colorbar(fig, ax, v)
    ax.scatter([], [], s=49, facecolors="white", edgecolors="gray", label="start r[0]")
    ax.scatter([], [], s=121, marker="*", color="gray", label=f"end r[{v.k}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x", ylabel="y", title=v.title("Trajectories"))
    ax.grid(alpha=0.3)
    legend(ax, v)
    return fig


def topology(v: View) -> Figure:
    """The initial graph G[0] with the initial range disks (an arrow i -> j: j hears i)."""
    s = v.trace.scenario
    pos, d0 = s.positions(), s.initial_ranges()
    heard = delivery(pairwise_distances(pos), d0, np.ones(s.n, dtype=np.bool_))
    fig, ax = plt.subplots(figsize=(6.0, 5.5), layout="constrained")
    src, dst = np.nonzero(heard)
    ax.add_collection(PatchCollection(
        [Circle(tuple(p), r) for p, r in zip(pos, d0, strict=True)], facecolors="none",
        edgecolors=v.colors, linestyles="--", linewidths=1.0 if not v.many else 0.4,
        alpha=0.7 if not v.many else 0.35))
    if not v.many:
        for i, j in zip(src.tolist(), dst.tolist(), strict=True):
            ax.annotate("", xy=tuple(pos[j]), xytext=tuple(pos[i]),
                        arrowprops={"arrowstyle": "-|>", "color": v.colors[i], "lw": 1.5,
                                    "shrinkA": 9, "shrinkB": 9, "mutation_scale": 14})
        for i, name in enumerate(s.names()):
            ax.plot(pos[i, 0], pos[i, 1], "o", color=v.colors[i], ms=16)
            ax.text(pos[i, 0], pos[i, 1], name, ha="center", va="center", color="white",
                    fontweight="bold")
        what = "arrow i -> j: j hears i"
    else:
        ax.add_collection(LineCollection(list(np.stack([pos[src], pos[dst]], axis=1)),
                                         colors=v.colors[src], linewidths=0.5, alpha=0.5))
        ax.scatter(pos[:, 0], pos[:, 1], s=10, c=v.colors, zorder=3)
        agent_colorbar(fig, ax, v)
        what = f"{src.size} edges i -> j (j hears i), coloured by the sender i"
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set(xlabel="x", ylabel="y",
           title=f"Initial graph G[0] and ranges d[0] ({s.name}, {s.n} agents)\n{what}")
    ax.grid(alpha=0.3)
    return fig


def component(v: View, axis: int) -> Figure:
    fig, ax = plt.subplots(figsize=(7.0, 4.2), layout="constrained")
    t = v.time(v.k + 1)
    values = v.trace.positions[: v.k + 1, :, axis]
    agent_lines(ax, v, np.repeat(t[:, None], values.shape[1], axis=1), values)
    label = "xy"[axis]
    if v.many:
        team_band(ax, t, values, "mean")
        agent_colorbar(fig, ax, v)
    mark_consensus(ax, v)
    ax.set(xlabel="time $t = kT$", ylabel=f"${label}_i$",
           title=v.title(f"{label} components of the trajectories"))
    ax.grid(alpha=0.3)
    legend(ax, v)
    return fig


def ranges(v: View) -> Figure:
    """Ranges transmitted with; intermittent senders drawn as held steps with dots (few
    agents), or held between transmissions under the team's median (many)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2), layout="constrained")
    tr, t = v.trace, v.time(v.k)
    if not v.many:
        for i, name in enumerate(tr.scenario.names()):
            sent = tr.sent[: v.k, i]
            sparse = bool(sent.sum() < v.k)
            ax.plot(t[sent], tr.ranges[: v.k][sent, i], color=v.colors[i], lw=1.6,
                    drawstyle="steps-post" if sparse else "default",
                    marker="." if sparse else None, ms=4, label=f"agent {name}")
    else:
        held = held_ranges(tr, v.k)
        agent_lines(ax, v, np.repeat(t[:, None], held.shape[1], axis=1), held,
                    drawstyle="steps-post")
        team_band(ax, t, held, "median")
        agent_colorbar(fig, ax, v)
    positive = tr.ranges[: v.k][np.isfinite(tr.ranges[: v.k])]
    positive = positive[positive > 0]
    if positive.size and positive.max() / positive.min() > 1e3:
        ax.set_yscale("log")
    mark_consensus(ax, v)
    ax.set(xlabel="time $t = kT$", ylabel="range $d_i$",
           title=v.title("Communication ranges"))
    ax.grid(alpha=0.3)
    legend(ax, v)
    return fig


def instants(v: View) -> Figure:
    """When each agent transmitted (its schedule or its send policy): a mark per
    transmission on the agent's row, each row naming its count (few agents), or one pixel
    per agent and step (many)."""
    tr, sent = v.trace, v.trace.sent[: v.k]
    n, T = tr.scenario.n, tr.scenario.T
    fig, ax = plt.subplots(figsize=(7.0, float(np.clip(1.6 + 0.4 * n, 3.2, 5.5))),
                           layout="constrained")
    counts = sent.sum(axis=0)
    if not v.many:
        t = v.time(v.k)
        for i in range(n):
            ax.plot(t[sent[:, i]], np.full(int(counts[i]), i), "|", color=v.colors[i],
                    ms=10, mew=1.6)
        ax.set_yticks(range(n), [f"{name} ({c})" for name, c in
                                 zip(tr.scenario.names(), counts.tolist(), strict=True)])
        ax.set_ylim(n - 0.5, -0.5)
    else:
        ax.imshow(sent.T, aspect="auto", interpolation="nearest", cmap="Greys", vmin=0,
                  vmax=1, extent=(0.0, v.k * T, n + 0.5, 0.5))
    mark_consensus(ax, v)
    ax.set(xlabel="time $t = kT$", ylabel="agent (transmissions)" if not v.many else "agent",
           title=v.title(f"Transmission instants: {int(counts.sum())} in all, sends "
                         f"{tr.scenario.send_policy}"))
    ax.grid(alpha=0.3, axis="x")
    legend(ax, v)
    return fig


def _cumulative(ax: Axes, v: View, per_step: np.ndarray, what: str) -> None:
    t = v.time(v.k + 1)
    per_step = per_step[: v.k]
    cumulative = np.concatenate([np.zeros((1, per_step.shape[1])), np.cumsum(per_step, axis=0)])
    total = cumulative.sum(axis=1)
    agent_lines(ax, v, np.repeat(t[:, None], cumulative.shape[1], axis=1), cumulative)
    if not v.many:
        ax.plot(t, total, color="black", lw=2.2, label="team")
    else:
        ax.plot(t, total / cumulative.shape[1], color=TEAM, lw=2.4, label="team total / N")
    mark_consensus(ax, v)
    ax.set(xlabel="time $t = kT$", title=f"{what}\nteam total {total[-1]:.4g}"
           + (f" by step {v.k}" if v.k < v.trace.steps else ""))
    ax.grid(alpha=0.3)


def energy(v: View) -> Figure:
    """Cumulative energy of the run beside the same team keeping its initial ranges."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11.0, 4.6), layout="constrained")
    tr = v.trace
    e = tr.scenario.energy
    _cumulative(a, v, tr.energy, f"policy {tr.scenario.policy}")
    _cumulative(b, v, tr.fixed_range_energy(), "fixed initial ranges $d_i[0]$")
    a.set_ylabel(rf"cumulative energy ($\epsilon$ = {e.epsilon:g}, $\alpha$ = {e.alpha:g})")
    legend(a, v, "upper left")
    if v.many:
        agent_colorbar(fig, b, v)
    fig.suptitle(v.title("Communication energy"), fontsize=11)
    return fig


MAKERS = {"trajectories": trajectories, "topology": topology,
          "x": lambda v: component(v, 0), "y": lambda v: component(v, 1),
          "ranges": ranges, "instants": instants, "energy": energy}


def make_figures(trace: Trace, margin: float | None = MARGIN) -> dict[str, Figure]:
    """The figures of ``trace`` by name (``margin`` None: the full horizon)."""
    v = view(trace, margin)
    return {name: MAKERS[name](v) for name in FIGURES}


def save(fig: Figure, out: Path, name: str, formats: Sequence[str], dpi: float) -> list[Path]:
    """Write ``fig`` as ``out/name.FORMAT`` for each format, then close it."""
    paths = []
    for fmt in formats:
        path = out / f"{name}.{fmt}"
        with replacing(path) as f:  # whole or not at all
            fig.savefig(f, dpi=dpi, format=fmt)
        paths.append(path)
    plt.close(fig)
    return paths


def write_figures(run_dir: Path, out: Path | None = None, formats: Sequence[str] = ("png",),
                  dpi: float = 150.0, margin: float | None = MARGIN) -> list[Path]:
    """Write the figures of the run in ``run_dir`` (default ``run_dir/figures``)."""
    trace = load_trace(run_dir)
    out = out or run_dir / "figures"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from rangeswarm.viz.options import VizError

        raise VizError(f"{out}: cannot create the figures' directory: {exc.strerror}") from None
    return [p for name, fig in make_figures(trace, margin).items()
            for p in save(fig, out, name, formats, dpi)]
