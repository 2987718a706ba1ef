"""The printed table of a stress run (`swarm stress`, docs/stress.md): one row per point
and policy, a column per swept parameter."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rangeswarm.study.stress import (
    CONFIG_COLUMNS,
    Grid,
    StressResult,
    as_grid,
    as_points,
    cell_text,
    policy_summary,
)


def format_table(results: StressResult | Sequence[StressResult],
                 axes: Sequence[str] | Grid = ()) -> str:
    """The printed table: one row per (point, policy), a column per swept parameter (and
    per parameter that varies across points without being swept: T and K given relative
    to N); the settings given relative to N in the heading."""
    points = as_points(results)
    grid = as_grid(axes)
    cfg = points[0].config
    varying = [c for c in CONFIG_COLUMNS if c not in grid.axes
               and len({cell_text(r.config.columns()[c]) for r in points}) > 1]
    relative = {name: spec for name, spec in grid.relative if name not in grid.axes}
    words = {"agents": f"{cfg.agents} agents", "steps": f"{cfg.steps} steps",
             "schedule": f"schedule {cfg.schedule}"} | {n: f"{n} {v}" for n, v in relative.items()}
    head = ", ".join(w for c, w in words.items()
                     if c in relative or (c not in grid.axes and c not in varying))
    lines = [f"stress: {cfg.trials} trials, {head}, seed {cfg.seed}"
             + (f"; swept: {', '.join(grid.axes)}" if grid.axes else "")]
    shown = [*grid.axes, *varying]
    figures = ("lossy", "lost", "num", "consensus", "t_cons", "E_cons",
               "energy med", "IQR", "/fixed", "/bound", "/joint")
    rows = []
    for r in points:
        cols = r.config.columns()
        for p in r.config.policies:
            s = policy_summary(r, p)
            rows.append([cell_text(cols[a]) for a in shown] + [p] + [
                str(s["trials_with_lost_edge"]), str(s["lost_edges"]),
                str(s["numerical_lost_edges"]), f"{s['consensus_rate']:.1%}",
                _interval(s, "consensus_time"), _interval(s, "consensus_energy"),
                f"{s['energy_median']:.4g}", f"{s['energy_iqr']:.4g}",
                f"{s['vs_fixed_median']:.3f}", f"{s['vs_bound_median']:.3f}",
                f"{s['vs_joint_median']:.3f}"])
    head_row = [*shown, "policy", *figures]
    width = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head_row)]
    left = len(shown) + 1  # parameters and policy: left-aligned; figures: right-aligned
    for row in (head_row, *rows):
        lines.append(" ".join(c.ljust(w) if i < left else c.rjust(w)
                              for i, (c, w) in enumerate(zip(row, width, strict=True))))
    lines.append("lossy: trials with a lost edge; num: lost edges beyond the range by at most "
                 "the tolerance (numerical)\nt_cons, E_cons: median time and energy to "
                 "consensus [95 % bootstrap interval] (inf: not reached within K); /fixed, "
                 "/bound, /joint: medians of per-trial ratios\nto the fixed-range energy, to "
                 "the clairvoyant bound of the same instants and to the joint bound (any "
                 "instants, gaps <= max_gap)")
    return "\n".join(lines)


def _interval(summary: dict[str, Any], name: str) -> str:
    med, low, high = (summary[f"{name}_{s}"] for s in ("median", "lo", "hi"))
    return f"{_g(med)}[{_g(low)},{_g(high)}]"  # no blank: one token per column


def _g(value: float | None) -> str:
    return "inf" if value is None else f"{value:.3g}"
