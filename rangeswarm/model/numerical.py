"""Numerical lost edges (docs/stress.md, "Definitions"): the rule, and its count in a trace.

A lost edge ``i -> j`` at i's step-k transmission (docs/semantics.md §4) is **numerical**
when its receiver j is up and lies beyond i's range by no more than the scenario's
tolerance: ``d < ||r_i[k] - r_j[k]|| <= d + tolerance``. A range larger by the tolerance
would have kept it; such losses come from rounding (or from a team already within the
tolerance of consensus), not from a policy's plan. A loss to a receiver that is down is
never numerical. The trace's ``lost`` keeps counting every lost edge; the numerical ones
are a separate count (``numerical_lost_edges`` of summary.json, trials.csv and the tables).
"""

from __future__ import annotations

import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray


def is_numerical(distance: FloatArray, range_: FloatArray | float, up: BoolArray,
                 tolerance: float) -> BoolArray:
    """Whether each lost edge (receiver at ``distance``, sender's ``range_``, receiver
    ``up``) is numerical: up, beyond the range, by at most ``tolerance``."""
    d = np.asarray(distance, dtype=np.float64)
    out: BoolArray = np.asarray(up, dtype=np.bool_) & (d > range_) & (d <= range_ + tolerance)
    return out


def reached(positions: FloatArray, sender: int, range_: float, up: BoolArray
            ) -> tuple[BoolArray, FloatArray]:
    """Who is within ``sender``'s range and up at positions (N, 2), and the distances
    (laws.delivery's inclusive test on laws.pairwise_distances' row of ``sender``)."""
    x, y = positions[:, 0], positions[:, 1]
    dist: FloatArray = np.hypot(x[sender] - x, y[sender] - y)
    inside: BoolArray = (dist <= range_) & up
    inside[sender] = False
    return inside, dist


def numerical_lost(positions: FloatArray, ranges: FloatArray, sent: BoolArray, up: BoolArray,
                   lost: IntArray, tolerance: float) -> IntArray:
    """(K, N): how many of the edges i lost at its step-k transmission are numerical.

    Only the transmissions that lost an edge are examined (their receivers at the sender's
    previous transmission against those at this one), so a long lossless trace costs
    nothing but the scan of ``lost``."""
    out: IntArray = np.zeros(lost.shape, dtype=np.int64)
    for k, i in np.argwhere(lost > 0):
        before = np.flatnonzero(sent[:k, i])
        if before.size == 0:
            continue
        p = int(before[-1])
        had, _ = reached(positions[p], int(i), float(ranges[p, i]), up[p])
        has, dist = reached(positions[k], int(i), float(ranges[k, i]), up[k])
        gone = had & ~has
        out[k, i] = int(np.count_nonzero(gone & is_numerical(dist, float(ranges[k, i]),
                                                             up[k], tolerance)))
    return out
