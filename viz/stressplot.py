"""`swarm plot DIR`: figures of a stress run (its stress.json), matplotlib with Agg.

One group per point of the grid (labelled by its swept values), one colour per policy:
- energy: the spread of the total transmit energy over the trials (box: quartiles and
  median; whiskers: 1.5 IQR; outliers as dots), log scale when the medians span > 20x;
- lossy: the share of trials that lost at least one edge;
- consensus: the share of trials that reached consensus within K steps;
- stress: the three panels stacked;
- on a sweep with a numeric parameter, each metric against it (viz/sweepplot.py).
Each is written as PNG and, by default, PDF (``--format png,svg`` etc.).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rangeswarm.viz.options import VizError, add_figure_options
from rangeswarm.viz.sweepplot import choose_x, facets, line_figure, metrics, sweep_of

PANELS = ("energy", "lossy", "consensus")


@dataclass(frozen=True)
class Cell:
    """The trials of one (point, policy)."""

    point: int
    policy: str
    energy: list[float]
    lossy: float
    consensus: float


@dataclass(frozen=True)
class StressData:
    title: str
    labels: list[str]  # per point
    policies: list[str]
    cells: dict[tuple[int, str], Cell]


def read_stress(run_dir: Path) -> dict[str, Any]:
    """A stress directory's stress.json."""
    path = run_dir / "stress.json"
    if not run_dir.is_dir():
        raise NotADirectoryError(f"{run_dir}: not a directory")
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no stress.json (not a `swarm stress` directory)")
    try:
        doc = json.loads(path.read_text())
    except ValueError as exc:
        raise VizError(f"{path}: not a stress.json this version reads ({exc!r})") from None
    if not isinstance(doc, dict):
        raise VizError(f"{path}: not a stress.json this version reads (not an object)")
    return doc


def load_stress(run_dir: Path, doc: dict[str, Any] | None = None) -> StressData:
    """The cells of a stress directory's stress.json (older files without a grid: one
    point)."""
    path = run_dir / "stress.json"
    doc = read_stress(run_dir) if doc is None else doc
    try:
        trials: list[dict[str, Any]] = doc["trials"]
        sweep = doc.get("sweep") or {"axes": [], "points": [{"point": 0, **doc["config"]}]}
        axes, points = list(sweep["axes"]), sweep["points"]
        policies = list(dict.fromkeys(str(t["policy"]) for t in trials))
        groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
        for t in trials:
            groups.setdefault((int(t.get("point", 0)), str(t["policy"])), []).append(t)
        cells = {key: Cell(key[0], key[1], [float(t["energy"]) for t in rows],
                           sum(int(t["lost_edges"]) > 0 for t in rows) / len(rows),
                           sum(t["consensus_step"] is not None for t in rows) / len(rows))
                 for key, rows in groups.items()}
        labels = [p["label"].replace(", ", "\n") if p.get("label") is not None else
                  "\n".join(f"{a}={_show(p[a])}" for a in axes) for p in points]
        labels = [label or "all" for label in labels]
        first = points[0]
        relative = dict(sweep.get("relative") or {})  # T, steps given relative to N
        keys = [k for k in ("agents", "steps", "schedule", "T") if k not in axes
                and (k in relative or (k != "T" and len({str(p[k]) for p in points}) == 1))]
        fixed = ", ".join(f"{k} {relative.get(k) or _show(first[k])}" for k in keys)
        title = f"stress: {first['trials']} trials per point, {fixed}, seed {first['seed']}"
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise VizError(f"{path}: not a stress.json this version reads ({exc!r})") from None
    if not cells:
        raise VizError(f"{path}: no trials")
    return StressData(title, labels, policies, cells)


def _show(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _positions(data: StressData) -> tuple[list[int], float]:
    return list(range(len(data.labels))), 0.8 / len(data.policies)


def _offset(data: StressData, j: int, width: float) -> float:
    return (j - (len(data.policies) - 1) / 2) * width


def draw(ax: Any, data: StressData, panel: str) -> None:
    """One panel on a matplotlib Axes."""
    import matplotlib.pyplot as plt

    xs, width = _positions(data)
    cmap = plt.get_cmap("tab10")
    medians = []
    for j, policy in enumerate(data.policies):
        color = cmap(j % 10)
        here = [(x, data.cells[(x, policy)]) for x in xs if (x, policy) in data.cells]
        pos = [x + _offset(data, j, width) for x, _ in here]
        if panel == "energy":
            box = ax.boxplot([c.energy for _, c in here], positions=pos, widths=width * 0.85,
                             patch_artist=True, manage_ticks=False,
                             flierprops={"marker": ".", "markersize": 3, "alpha": 0.5})
            for patch in box["boxes"]:
                patch.set(facecolor=color, alpha=0.55, edgecolor=color)
            for line in box["medians"]:
                line.set(color="black")
            ax.plot([], [], "s", color=color, alpha=0.55, label=policy)
            medians += [sorted(c.energy)[len(c.energy) // 2] for _, c in here]
        else:
            share = [c.lossy if panel == "lossy" else c.consensus for _, c in here]
            ax.bar(pos, share, width=width * 0.9, color=color, label=policy)
    if panel == "energy":
        low = min((m for m in medians if m > 0), default=1.0)
        if max(medians, default=1.0) / low > 20:
            ax.set_yscale("log")
        ax.set_ylabel("total transmit energy")
    else:
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("share of trials lossy" if panel == "lossy" else "share reaching consensus")
    turn = len(xs) > 8  # many points: one line per label, turned
    labels = [label.replace("\n", " ") for label in data.labels] if turn else data.labels
    ax.set_xticks(xs, labels, fontsize=7 if turn else 8, rotation=50 if turn else 0,
                  ha="right" if turn else "center", rotation_mode="anchor")
    ax.set_xlim(-0.6, len(xs) - 0.4)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="policy",
              title_fontsize=8)


def write_plots(run_dir: Path, out: Path | None = None,
                formats: Sequence[str] = ("png", "pdf"), dpi: float = 150.0,
                x: str | None = None, chosen: Sequence[str] = (), xscale: str = "auto",
                yscale: str = "auto") -> list[Path]:
    """Write energy, lossy, consensus and stress (all three) figures, and on a numeric
    sweep each metric (``chosen``, default all) against ``x``; their paths."""
    import matplotlib

    matplotlib.use("Agg")

    doc = read_stress(run_dir)
    data = load_stress(run_dir, doc)
    sweep = sweep_of(doc, data.title)
    x = choose_x(sweep, x)
    known = metrics(sweep)
    unknown = [m for m in chosen if m not in known]
    if unknown:
        raise VizError(f"--metric {unknown[0]}: not a metric of this run (known: "
                       f"{', '.join(known)})")
    if chosen and x is None:
        raise VizError("--metric: this run sweeps no numeric parameter to plot it against")
    out = out or run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    figures = categorical(data)
    if x is not None:
        for metric in chosen or known:
            figures[f"{metric}-vs-{x}"] = line_figure(sweep, metric, x, facets(sweep, x),
                                                     xscale, yscale)
    from rangeswarm.viz.figures import save

    return [p for name, figure in figures.items() for p in save(figure, out, name, formats, dpi)]


def categorical(data: StressData) -> dict[str, Any]:
    """The box and bar figures, one group per point: at most 14 inches wide (more points:
    narrower groups)."""
    import matplotlib.pyplot as plt

    chars = max(len(line) for label in data.labels for line in label.split("\n"))
    per_point = max(0.45, 0.3 * len(data.policies), 0.07 * chars)
    wide = min(14.0, max(6.0, len(data.labels) * per_point + 2.5))
    titles = {"energy": "Energy by policy and point (box: quartiles, whiskers: 1.5 IQR)",
              "lossy": "Trials that lost an edge", "consensus": "Trials reaching consensus"}
    figures = {}
    for panel in PANELS:
        fig, ax = plt.subplots(figsize=(wide, 4.6), layout="constrained")
        draw(ax, data, panel)
        ax.set_title(f"{titles[panel]}\n{data.title}", fontsize=9)
        figures[panel] = fig
    fig, axs = plt.subplots(3, 1, figsize=(wide, 11.0), sharex=True, layout="constrained")
    for ax, panel in zip(axs, PANELS, strict=True):
        draw(ax, data, panel)
        ax.set_title(titles[panel], fontsize=9)
    fig.suptitle(data.title, fontsize=10)
    figures["stress"] = fig
    return figures


def metric_list(text: str) -> list[str]:
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    if not chosen:
        raise argparse.ArgumentTypeError(f"expected metric names, got {text!r}")
    return chosen


def cmd_plot(args: argparse.Namespace) -> int:
    for path in write_plots(Path(args.run_dir), Path(args.out) if args.out else None,
                            args.format, args.dpi, args.x, args.metric or (),
                            args.xscale, args.yscale):
        print(path)
    return 0


def add_plot_command(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``plot`` on the ``swarm`` subcommand parser."""
    p = sub.add_parser("plot", help="plot a stress run: energy, lossy and consensus shares",
                       description="Plot a `swarm stress` directory (its stress.json): the "
                       "energy spread, the share of lossy trials and the share reaching "
                       "consensus, per policy and point of the grid; on a sweep of a numeric "
                       "parameter, each metric against it, a line per policy, a panel per "
                       "value of the other swept parameters (docs/stress.md).")
    p.add_argument("run_dir", help="a stress directory (with stress.json)")
    p.add_argument("--out", help="output directory (default RUN_DIR/plots)")
    add_figure_options(p, ["png", "pdf"])
    p.add_argument("--x", metavar="PARAM",
                   help="the numeric swept parameter on the x axis (default: the first)")
    p.add_argument("--metric", type=metric_list, metavar="M[,M]",
                   help="the summary columns to plot against it (default: the medians, "
                   "consensus_rate, lossy_share and any with _lo/_hi columns)")
    for axis in ("x", "y"):
        p.add_argument(f"--{axis}scale", choices=("auto", "linear", "log"), default="auto",
                       help=f"{axis} axis scale (auto: log when the values span a decade)")
    p.set_defaults(func=cmd_plot)
