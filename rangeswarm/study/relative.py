"""Values of a stress run given relative to the team (docs/stress.md, "Relative T and K").

``T = "C/N"`` is the sampling period C / N (the paper needs T < 1/N, so 0 < C < 1), and
``steps = "Ctc"`` the horizon K = ceil(C t_c / T), C times the consensus time scale
``t_c = spacing sqrt(N) / gamma`` (generate.consensus_time) in steps of the point's T.
Both resolve per point, T first, so that one setting or axis value ties T and K to every
N (and K to gamma and the spacing) of a grid.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from rangeswarm.study.generate import consensus_time, default_T

FORMS = {"T": "C/N (a fraction of 1/N)", "steps": "Ctc (a multiple of the consensus time)"}
_NUMBER = r"([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)"
_PATTERNS = {"T": re.compile(_NUMBER + r"\s*/\s*N"), "steps": re.compile(_NUMBER + r"\s*tc")}


@dataclass(frozen=True)
class Relative:
    """``factor`` of the unit of ``name``: 1/N for T, t_c / T steps for steps."""

    name: str
    factor: float

    def __str__(self) -> str:
        return f"{self.factor:g}/N" if self.name == "T" else f"{self.factor:g}tc"


def parse_relative(name: str, text: str) -> Relative | None:
    """``"0.5/N"`` for T, ``"3tc"`` for steps; None if ``text`` is not of that form (or the
    parameter takes no relative value). The factor must be finite and > 0."""
    pattern = _PATTERNS.get(name)
    match = pattern.fullmatch(text.strip()) if pattern else None
    if match is None:
        return None
    factor = float(match.group(1))
    if not (math.isfinite(factor) and factor > 0.0):
        return None
    return Relative(name, factor)


def resolve(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` (agents, T, steps, gamma, spacing of one point) with T, then steps,
    resolved to numbers when they are Relative."""
    out = dict(values)
    n = out["agents"]
    if isinstance(out.get("T"), Relative):
        out["T"] = out["T"].factor / n
    if isinstance(out.get("steps"), Relative):
        T = default_T(n) if out.get("T") is None else out["T"]
        gamma, spacing = out.get("gamma", 1.0), out.get("spacing", 1.5)
        if min(T, gamma, spacing) <= 0.0:
            raise ValueError(f"steps = {out['steps']} needs T, gamma and spacing > 0, got "
                             f"{T:g}, {gamma:g} and {spacing:g}")
        tc = consensus_time(n, gamma, spacing)
        out["steps"] = max(1, math.ceil(round(out["steps"].factor * tc / T, 6)))
    return out
