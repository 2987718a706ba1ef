"""Medians with percentile-bootstrap 95 % intervals, reproducible from a run's root seed
(docs/stress.md, "Horizon-free metrics").

A value that never happened within the horizon (a trial that never reached consensus) is
censored: it counts as +infinity, larger than every observed value, so that the median of
B trials is still defined while fewer than half of them are censored. A median or bound
that falls on a censored value is None (null in JSON, empty in CSV).

The resamples draw trial indices from the stream ``(streams.BOOTSTRAP,)`` of the root seed:
for one root seed and one number of trials they are the same for every point, policy and
metric (paired resampling, like the trials themselves), so that an interval depends on the
trials' values only, never on the order of points or policies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rangeswarm.model import streams

RESAMPLES = 2000
LEVEL = 0.95
BUDGET = 1 << 22  # floats of resampled values held at once


def resample_indices(seed: int, trials: int, resamples: int = RESAMPLES) -> np.ndarray:
    """(resamples, trials) trial indices, drawn with replacement from the root seed."""
    return streams.rng(seed, streams.BOOTSTRAP).integers(0, trials, size=(resamples, trials))


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def median_interval(values: Sequence[float | None], seed: int, resamples: int = RESAMPLES
                    ) -> tuple[float | None, float | None, float | None]:
    """(median, low, high): the median of ``values`` (None: censored, +inf) and the 2.5 %
    and 97.5 % quantiles of the medians of ``resamples`` bootstrap resamples."""
    x = np.array([math.inf if v is None else v for v in values], dtype=np.float64)
    if x.size == 0:
        return None, None, None
    median = float(np.median(x))
    index = resample_indices(seed, x.size, resamples)
    rows = max(1, BUDGET // x.size)
    medians = np.concatenate([np.median(x[index[a:a + rows]], axis=1)
                              for a in range(0, resamples, rows)])
    tail = (1.0 - LEVEL) / 2.0
    low, high = np.quantile(medians, [tail, 1.0 - tail], method="inverted_cdf")
    return _finite(median), _finite(float(low)), _finite(float(high))
