"""The figures of the paper's Section V for one run, as PNG files (matplotlib, Agg).

From a run directory: trace.npz if present, else its recording (session.rrd), so that a run
cut short still gets its figures. Partial runs (fewer steps than planned) say so in titles.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from rangeswarm.atomic import replacing
from rangeswarm.laws import delivery, pairwise_distances
from rangeswarm.trace import RunDirError, Trace, load_run
from rangeswarm.viz.recorder import agent_colors

FIGURES = ("trajectories", "topology", "x", "y", "ranges", "energy")


def _warn(message: str) -> None:
    print(f"swarm: warning: {message}", file=sys.stderr)


def _from_log(run_dir: Path, warn: Callable[[str], None]) -> Trace:
    from rangeswarm.channel.steplog import read_log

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


def _colors(trace: Trace) -> list[tuple[float, float, float]]:
    return [(r / 255.0, g / 255.0, b / 255.0) for r, g, b in agent_colors(trace.scenario.n)]


def _title(trace: Trace, what: str) -> str:
    s = trace.scenario
    text = f"{what} ({s.name}, policy {s.policy})"
    if trace.steps < s.steps:
        text += f"\npartial run: {trace.steps} of {s.steps} steps"
    return text


def _time(trace: Trace, points: int) -> np.ndarray:
    return np.arange(points) * trace.scenario.T


def trajectories(trace: Trace) -> Figure:
    fig, ax = plt.subplots(figsize=(6.0, 5.5))
    names, colors = trace.scenario.names(), _colors(trace)
    for i, (name, c) in enumerate(zip(names, colors, strict=True)):
        x, y = trace.positions[:, i, 0], trace.positions[:, i, 1]
        ax.plot(x, y, color=c, lw=1.8, label=f"agent {name}")
        ax.plot(x[0], y[0], "o", color=c, ms=7, mfc="white", mew=2)
        ax.plot(x[-1], y[-1], "*", color=c, ms=11)
        ax.annotate(name, (x[0], y[0]), textcoords="offset points", xytext=(7, 5),
                    color=c, fontweight="bold")
    ax.plot([], [], "o", color="gray", mfc="white", mew=2, label="start r[0]")
    ax.plot([], [], "*", color="gray", ms=11, label=f"end r[{trace.steps}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x", ylabel="y", title=_title(trace, "Trajectories"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def topology(trace: Trace) -> Figure:
    """The initial graph G[0] with the initial range disks (an arrow i -> j: j hears i)."""
    s = trace.scenario
    pos, d0 = s.positions(), s.initial_ranges()
    heard = delivery(pairwise_distances(pos), d0, np.ones(s.n, dtype=np.bool_))
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    colors = _colors(trace)
    for i in range(s.n):
        ax.add_patch(Circle(tuple(pos[i]), d0[i], color=colors[i], fill=False, ls="--",
                                lw=1.0, alpha=0.7))
    for i, j in zip(*np.nonzero(heard), strict=True):
        ax.annotate("", xy=tuple(pos[j]), xytext=tuple(pos[i]),
                    arrowprops={"arrowstyle": "-|>", "color": colors[i], "lw": 1.5,
                                "shrinkA": 9, "shrinkB": 9, "mutation_scale": 14})
    for i, name in enumerate(s.names()):
        ax.plot(pos[i, 0], pos[i, 1], "o", color=colors[i], ms=16)
        ax.text(pos[i, 0], pos[i, 1], name, ha="center", va="center", color="white",
                fontweight="bold")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set(xlabel="x", ylabel="y",
           title=f"Initial graph G[0] and ranges d[0] ({s.name})")
    ax.grid(alpha=0.3)
    return fig


def component(trace: Trace, axis: int) -> Figure:
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    t = _time(trace, trace.steps + 1)
    label = "xy"[axis]
    for i, (name, c) in enumerate(zip(trace.scenario.names(), _colors(trace), strict=True)):
        ax.plot(t, trace.positions[:, i, axis], color=c, lw=1.8, label=f"agent {name}")
    ax.set(xlabel="time $t = kT$", ylabel=f"${label}_i$",
           title=_title(trace, f"{label} components of the trajectories"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def ranges(trace: Trace) -> Figure:
    """Ranges transmitted with; intermittent senders drawn as held steps with dots."""
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    t = _time(trace, trace.steps)
    for i, (name, c) in enumerate(zip(trace.scenario.names(), _colors(trace), strict=True)):
        sent = trace.sent[:, i]
        sparse = bool(sent.sum() < trace.steps)
        ax.plot(t[sent], trace.ranges[sent, i], color=c, lw=1.6,
                drawstyle="steps-post" if sparse else "default",
                marker="." if sparse else None, ms=4, label=f"agent {name}")
    ax.set(xlabel="time $t = kT$", ylabel="range $d_i$",
           title=_title(trace, "Communication ranges"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _cumulative(ax: Axes, t: np.ndarray, per_step: np.ndarray, trace: Trace,
                what: str) -> None:
    cumulative = np.concatenate([np.zeros((1, per_step.shape[1])), np.cumsum(per_step, axis=0)])
    for i, (name, c) in enumerate(zip(trace.scenario.names(), _colors(trace), strict=True)):
        ax.plot(t, cumulative[:, i], color=c, lw=1.5, label=f"agent {name}")
    ax.plot(t, cumulative.sum(axis=1), color="black", lw=2.2, label="team")
    ax.set(xlabel="time $t = kT$", title=f"{what}\nteam total {cumulative[-1].sum():.4g}"
           if len(t) else what)
    ax.grid(alpha=0.3)


def energy(trace: Trace) -> Figure:
    """Cumulative energy of the run beside the same team keeping its initial ranges."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11.0, 4.2))
    t = _time(trace, trace.steps + 1)
    e = trace.scenario.energy
    _cumulative(a, t, trace.energy, trace, f"policy {trace.scenario.policy}")
    _cumulative(b, t, trace.fixed_range_energy(), trace, "fixed initial ranges $d_i[0]$")
    a.set_ylabel(rf"cumulative energy ($\epsilon$ = {e.epsilon:g}, $\alpha$ = {e.alpha:g})")
    a.legend(fontsize=8)
    fig.suptitle(_title(trace, "Communication energy"), fontsize=11)
    return fig


def write_figures(run_dir: Path, out: Path | None = None) -> list[Path]:
    """Write the PNG figures of the run in ``run_dir`` (default ``run_dir/figures``)."""
    trace = load_trace(run_dir)
    out = out or run_dir / "figures"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from rangeswarm.viz.options import VizError

        raise VizError(f"{out}: cannot create the figures' directory: {exc.strerror}") from None
    makers = {"trajectories": trajectories, "topology": topology,
              "x": lambda tr: component(tr, 0), "y": lambda tr: component(tr, 1),
              "ranges": ranges, "energy": energy}
    paths = []
    for name in FIGURES:
        fig = makers[name](trace)
        fig.tight_layout()
        path = out / f"{name}.png"
        with replacing(path) as f:  # whole or not at all
            fig.savefig(f, dpi=120, format="png")
        plt.close(fig)
        paths.append(path)
    return paths
