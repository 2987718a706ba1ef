"""`swarm figures RUN1 RUN2 ... --compare`: one figure comparing several runs (policies,
engines, parameters), a colour and a line per run.

Panels: the spread on a log axis with the consensus tolerance; the team's cumulative
energy (a dot where the run reaches consensus); the team's median held range; and per
run the energy to consensus (the total without consensus, hatched). The time axes end at
the latest consensus plus the margin of ``figures.horizon``, or at the longest run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rangeswarm.runs.trace import Trace
from rangeswarm.viz.figures import (
    MARGIN,
    consensus_step,
    held_ranges,
    horizon,
    load_trace,
    save,
)
from rangeswarm.viz.palette import PALETTE, unit


def run_labels(run_dirs: Sequence[Path], traces: Sequence[Trace]) -> list[str]:
    """The policy of each run, with its directory name where policies repeat."""
    policies = [t.scenario.policy for t in traces]
    return [p if policies.count(p) == 1 else f"{d.name} ({p})"
            for d, p in zip(run_dirs, policies, strict=True)]


def comparison(traces: Sequence[Trace], labels: Sequence[str],
               margin: float | None = MARGIN) -> Figure:
    """The comparison figure of ``traces`` (one label each)."""
    import matplotlib.pyplot as plt

    k = max(horizon(t, margin) for t in traces)
    fig, axs = plt.subplots(2, 2, figsize=(11.0, 7.5), layout="constrained")
    (spread_ax, energy_ax), (range_ax, bar_ax) = axs
    totals, reached = [], []
    for j, (tr, label) in enumerate(zip(traces, labels, strict=True)):
        color = unit(PALETTE[j % len(PALETTE)])
        style = "-" if j < len(PALETTE) else "--"  # past ten runs the colours come back
        steps = min(k, tr.steps)
        t = np.arange(steps + 1) * tr.scenario.T
        c = consensus_step(tr)
        floor = 1e-3 * tr.scenario.tolerance  # exactly 0 drawn at the axis' floor
        spread_ax.plot(t, np.maximum(tr.spread()[: steps + 1], floor), style, color=color,
                       lw=1.8, label=label)
        cumulative = np.concatenate([[0.0], np.cumsum(tr.energy[:steps].sum(axis=1))])
        energy_ax.plot(t, cumulative, style, color=color, lw=1.8, label=label)
        if c is not None and c <= steps:
            energy_ax.plot(t[c], cumulative[c], "o", color=color, ms=6)
        with np.errstate(all="ignore"):
            median = np.nanmedian(held_ranges(tr, steps), axis=1) if steps else np.zeros(0)
        range_ax.plot(t[:-1], median, style, color=color, lw=1.8, drawstyle="steps-post",
                      label=label)
        totals.append(float(tr.energy[: c if c is not None else tr.steps].sum()))
        reached.append(c)
    tolerance = traces[0].scenario.tolerance
    spread_ax.axhline(tolerance, color="0.35", ls=":", lw=1.2,
                      label=f"consensus tolerance {tolerance:g}")
    spread_ax.set_yscale("log")
    spread_ax.set(title="spread (largest pairwise distance)", ylabel="spread",
                  xlabel="time $t = kT$")
    energy_ax.set(title="team cumulative energy (dot: consensus)", ylabel="energy",
                  xlabel="time $t = kT$")
    range_ax.set(title="team median range (held between transmissions)", ylabel="range",
                 xlabel="time $t = kT$")
    positive = [m for m in totals if m > 0]
    if positive and max(positive) / min(positive) > 20:
        energy_ax.set_yscale("log")
    range_ax.set_yscale("log")
    xs = np.arange(len(traces))
    bars = bar_ax.bar(xs, totals, color=[unit(PALETTE[j % len(PALETTE)]) for j in xs])
    for bar, c, tr in zip(bars, reached, traces, strict=True):
        if c is None:
            bar.set_hatch("//")
        note = f"k={c}" if c is not None else "no consensus"
        lost = int(tr.lost.sum())
        bar_ax.annotate(note + (f"\n{lost} lost edges" if lost else ""),
                        (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        ha="center", va="bottom", fontsize=8)
    bar_ax.set_xticks(xs, labels, fontsize=8, rotation=20 if len(xs) > 4 else 0)
    bar_ax.set(title="energy to consensus (hatched: to the end, no consensus)",
               ylabel="energy")
    bar_ax.margins(y=0.15)
    for ax in axs.flat:
        ax.grid(alpha=0.3)
    spread_ax.legend(fontsize=8, loc="upper right",
                     ncol=1 if len(traces) <= 6 else 2)
    names = sorted({t.scenario.name for t in traces})
    shown = f", shown to step {k}" if k < max(t.steps for t in traces) else ""
    fig.suptitle(f"{len(traces)} runs of {', '.join(names[:3])}"
                 f"{' ...' if len(names) > 3 else ''}{shown}", fontsize=11)
    return fig


def write_comparison(run_dirs: Sequence[Path], out: Path, formats: Sequence[str] = ("png",),
                     dpi: float = 150.0, margin: float | None = MARGIN) -> list[Path]:
    """Write ``out/compare.FORMAT`` comparing the runs in ``run_dirs``."""
    traces = [load_trace(d) for d in run_dirs]
    out.mkdir(parents=True, exist_ok=True)
    return save(comparison(traces, run_labels(run_dirs, traces), margin), out, "compare",
                formats, dpi)
