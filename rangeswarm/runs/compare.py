"""Compare two runs array by array (docs/semantics.md §10: engines agree to 1e-9 on every array)."""

from __future__ import annotations

import numpy as np

from rangeswarm.runs.trace import ARRAYS, Trace


def compare_traces(a: Trace, b: Trace, atol: float = 1e-9) -> list[str]:
    """Differences between two traces, one line per disagreeing array (empty: they agree).

    Float arrays agree when every entry differs by at most ``atol`` (NaN matches NaN only);
    bool and int arrays must be equal. Each line names the array, how many entries differ and
    the first one (its index and both values).
    """
    out: list[str] = []
    for name in ARRAYS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if x.shape != y.shape:
            out.append(f"{name}: shape {x.shape} != {y.shape}")
            continue
        if x.dtype.kind == "f" or y.dtype.kind == "f":
            xf, yf = x.astype(np.float64), y.astype(np.float64)
            nan_x, nan_y = np.isnan(xf), np.isnan(yf)
            with np.errstate(invalid="ignore"):
                bad = (nan_x != nan_y) | (~nan_x & ~nan_y & ~(np.abs(xf - yf) <= atol))
        else:
            bad = x != y
        if np.any(bad):
            first = tuple(int(v) for v in np.argwhere(bad)[0])
            worst = ""
            if x.dtype.kind == "f":
                with np.errstate(invalid="ignore"):
                    gaps = np.abs(x - y)[bad & np.isfinite(x) & np.isfinite(y)]
                worst = f", max |diff| {gaps.max():.3g}" if gaps.size else ""
            out.append(f"{name}: {int(bad.sum())} of {bad.size} entries differ{worst}; "
                       f"first at {first}: {x[first].item()!r} vs {y[first].item()!r}")
    return out
