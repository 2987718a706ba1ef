"""`swarm plot DIR`: a metric against a numeric swept parameter (matplotlib, Agg).

One line per policy over the values of the x parameter (by default the first numeric axis
of the sweep), log axes where the values span a decade or more, one panel (facet) per value
of the other swept parameters, and a band where the data has an interval:

- a column ``M_lo``/``M_hi`` beside a metric ``M`` (or ``B_lo``/``B_hi`` beside ``B_median``),
  whatever computed it; else ``B_q25``/``B_q75`` beside ``B_median`` (the quartiles);
- the shares of trials (``consensus_rate``, ``lossy_share``): Wilson's 95 % interval.

The metrics (``--metric``): the summary rows' medians (every ``*_median`` column),
``consensus_rate``, ``lossy_share`` (trials with a lost edge over trials) and any column
with ``_lo``/``_hi`` companions. One figure per metric, ``<metric>-vs-<x>.FORMAT``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rangeswarm.viz.options import VizError

SHARES = ("consensus_rate", "lossy_share")
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Sweep:
    """The summary rows of a stress run (one per point and policy) and its swept axes."""

    rows: list[dict[str, Any]]
    axes: list[str]
    policies: list[str]
    title: str
    zipped: tuple[tuple[str, ...], ...] = ()  # axes that advance together (--zip)


def sweep_of(doc: dict[str, Any], title: str) -> Sweep:
    """The rows of stress.json's ``policies`` with ``lossy_share`` added."""
    rows = [dict(r) for r in doc.get("policies") or []]
    for r in rows:
        if isinstance(r.get("trials"), int) and r["trials"] > 0 and \
                isinstance(r.get("trials_with_lost_edge"), int):
            r["lossy_share"] = r["trials_with_lost_edge"] / r["trials"]
    axes = [str(a) for a in (doc.get("sweep") or {}).get("axes") or []]
    zipped = tuple(tuple(str(a) for a in g) for g in (doc.get("sweep") or {}).get("zip") or [])
    policies = list(dict.fromkeys(str(r.get("policy")) for r in rows))
    return Sweep(rows, axes, policies, title, zipped)


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def numeric_axes(sweep: Sweep) -> list[str]:
    """The swept parameters whose values are numbers (at least two of them)."""
    return [a for a in sweep.axes
            if all(_number(r.get(a)) for r in sweep.rows)
            and len({r[a] for r in sweep.rows}) > 1]


def metrics(sweep: Sweep) -> list[str]:
    """The metrics the rows hold, in a stable order."""
    keys = list(dict.fromkeys(k for r in sweep.rows for k in r))
    numeric = [k for k in keys if any(_number(r.get(k)) for r in sweep.rows)]
    paired = {k for k in numeric if f"{k}_lo" in keys and f"{k}_hi" in keys}
    return [k for k in numeric
            if (k.endswith("_median") or k in SHARES or k in paired)
            and not k.endswith(("_lo", "_hi"))]


def interval(sweep: Sweep, metric: str) -> tuple[str, str, str] | None:
    """(low column, high column, what they are) of ``metric``, if the rows have them."""
    keys = set().union(*(r.keys() for r in sweep.rows)) if sweep.rows else set()
    base = metric.removesuffix("_median")
    for lo, hi in ((f"{metric}_lo", f"{metric}_hi"), (f"{base}_lo", f"{base}_hi")):
        if lo in keys and hi in keys:
            return lo, hi, f"interval {lo}..{hi}"
    if metric.endswith("_median") and {f"{base}_q25", f"{base}_q75"} <= keys:
        return f"{base}_q25", f"{base}_q75", "quartiles"
    return None


def wilson(share: float, n: int) -> tuple[float, float]:
    """Wilson's 95 % interval of a share of ``n`` trials."""
    centre = (share + Z95 ** 2 / (2 * n)) / (1 + Z95 ** 2 / n)
    half = Z95 * math.sqrt(share * (1 - share) / n + Z95 ** 2 / (4 * n * n)) / (1 + Z95 ** 2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def choose_x(sweep: Sweep, x: str | None) -> str | None:
    """The x parameter: ``x`` (checked), else the first numeric axis, else None."""
    numeric = numeric_axes(sweep)
    if x is None:
        return numeric[0] if numeric else None
    if x not in numeric:
        known = ", ".join(numeric) or "none"
        raise VizError(f"--x {x}: not a numeric swept parameter of this run (numeric axes: "
                       f"{known})")
    return x


def facets(sweep: Sweep, x: str) -> list[str]:
    """The swept parameters other than ``x`` that vary at a given x (one panel per value
    of them); an axis zipped with x (one value per value of x, or a member of x's --zip
    group, whose values follow x's) is no facet."""
    out = []
    for a in sweep.axes:
        if a == x or any(a in g and x in g for g in sweep.zipped):
            continue
        per_x: dict[Any, set[Any]] = {}
        for r in sweep.rows:
            per_x.setdefault(r.get(x), set()).add(r.get(a))
        if any(len(v) > 1 for v in per_x.values()):
            out.append(a)
    return out


def _scale(values: Sequence[float], asked: str) -> str:
    if asked != "auto":
        return asked
    positive = [v for v in values if v > 0]
    return "log" if len(positive) == len(values) and positive and \
        max(positive) / min(positive) >= 10 else "linear"


def _show(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def line_figure(sweep: Sweep, metric: str, x: str, facet: Sequence[str] = (),
                xscale: str = "auto", yscale: str = "auto") -> Any:
    """``metric`` against ``x``, one line per policy, one panel per value of ``facet``."""
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in sweep.rows if _number(r.get(metric))]
    if not rows:
        raise VizError(f"--metric {metric}: no numeric values in this run")
    keys = list(dict.fromkeys(tuple(r.get(f) for f in facet) for r in rows))
    cols = min(len(keys), 4)
    lines = math.ceil(len(keys) / cols)
    fig, axs = plt.subplots(lines, cols, figsize=(4.2 * cols + 1.8, 3.6 * lines + 0.8),
                            sharex=True, sharey=True, squeeze=False, layout="constrained")
    band = interval(sweep, metric)
    cmap = plt.get_cmap("tab10")
    xs_all = sorted({float(r[x]) for r in rows})
    for ax, key in zip(axs.flat, keys, strict=False):
        here = [r for r in rows if tuple(r.get(f) for f in facet) == key]
        for j, policy in enumerate(sweep.policies):
            mine = sorted((r for r in here if r.get("policy") == policy),
                          key=lambda r: float(r[x]))
            if not mine:
                continue
            color = cmap(j % 10)
            xs = np.array([float(r[x]) for r in mine])
            ys = np.array([float(r[metric]) for r in mine])
            ax.plot(xs, ys, "o-", color=color, lw=1.8, ms=4.5, label=policy)
            if band is not None and all(_number(r.get(band[0])) and _number(r.get(band[1]))
                                        for r in mine):
                ax.fill_between(xs, [r[band[0]] for r in mine], [r[band[1]] for r in mine],
                                color=color, alpha=0.18, lw=0)
            elif metric in SHARES and all(isinstance(r.get("trials"), int) for r in mine):
                lo, hi = zip(*(wilson(float(r[metric]), int(r["trials"])) for r in mine),
                             strict=True)
                ax.fill_between(xs, lo, hi, color=color, alpha=0.18, lw=0)
        if facet:
            ax.set_title(", ".join(f"{f}={_show(v)}" for f, v in zip(facet, key, strict=True)),
                         fontsize=9)
        ax.grid(alpha=0.3, which="both" if len(keys) == 1 else "major")
    for ax in axs.flat[len(keys):]:
        ax.set_visible(False)
    first = axs.flat[0]
    first.set_xscale(_scale(xs_all, xscale))
    if metric in SHARES and yscale == "auto":
        first.set_ylim(-0.03, 1.03)
    else:
        first.set_yscale(_scale([float(r[metric]) for r in rows], yscale))
    if first.get_xscale() == "log":  # plain numbers: the values, or 1, 2, 5 per decade
        from matplotlib import ticker

        if len(xs_all) <= 8:
            first.xaxis.set_major_locator(ticker.FixedLocator(xs_all))
        else:
            first.xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        first.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        first.xaxis.set_minor_formatter(ticker.NullFormatter())
    for ax in axs[-1]:
        ax.set_xlabel(x)
    for ax in axs[:, 0]:
        ax.set_ylabel(metric)
    what = ""
    if band is not None:
        what = f"; band: {band[2]}"
    elif metric in SHARES:
        what = "; band: Wilson 95 % interval"
    fig.suptitle(f"{metric} against {x}{what}\n{sweep.title}", fontsize=10)
    handles: dict[str, Any] = {}
    for ax in axs.flat[:len(keys)]:
        drawn, names = ax.get_legend_handles_labels()
        handles.update(zip(names, drawn, strict=True))
    fig.legend(list(handles.values()), list(handles), loc="outside right upper",
               fontsize=8, title="policy", title_fontsize=8)
    return fig
