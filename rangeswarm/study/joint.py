"""The joint clairvoyant bound (docs/stress.md, "/joint"): the least energy any choice of
transmission instants and ranges could have cost without losing an edge, along a trace's
realised trajectory.

Agent i's first transmission is the trace's (at step s_i, with its initial range d_i[0]);
later instants are free, gaps in [1, max_gap], the last within max_gap of the end (the next
one falls beyond the run, as a send policy's does); a step at which i is down is an instant
that costs nothing (a table's instant while crashed: no transmission). Every lossless
later transmission at t' reaches every agent R_i reached at s_i, and everyone within
``c_i[t]`` of i at i's previous transmission t, so it costs at least ``epsilon *
max(c_i[t'], m_i(t, t'))^alpha`` (``reach_floor``, ``step_costs``); the minimum over instant
sequences is a shortest path (``joint_energies``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rangeswarm.model.faults import alive_table
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray, pairwise_distances
from rangeswarm.runs.trace import Trace
from rangeswarm.study.audit import in_range


def first_sends(trace: Trace) -> IntArray:
    """(N,): s_i, the step of each agent's first transmission (-1: none in the run)."""
    sent = trace.sent
    out: IntArray = np.where(sent.any(axis=0), np.argmax(sent, axis=0), -1)
    return out


def reach_floor(trace: Trace, dist: FloatArray | None = None) -> FloatArray:
    """(K, N): c_i[t] = max over j in R_i of ||r_i[t] - r_j[t]|| (0 where R_i is empty or i
    never transmits), R_i the agents in range at i's first transmission. ``dist``: the
    trace's (K, N, N) distances, if already computed."""
    first = first_sends(trace)
    n = first.size
    if dist is None:
        dist = pairwise_distances(trace.positions[:-1])  # (K, N, N), symmetric
    reach = in_range(trace, dist)[np.maximum(first, 0), np.arange(n)] & (first >= 0)[:, None]
    out: FloatArray = np.max(np.where(reach.T[None], dist, 0.0), axis=1)  # [t, j, i]: over j
    return out


def step_costs(trace: Trace, max_gap: int) -> FloatArray:
    """(K, max_gap, N): [t, g - 1, i] the least energy of i's instant t after its instant
    t - g (inf before the run; 0 where i is down at t): ``epsilon * max(c_i[t], m)^alpha``,
    m the farthest at t of B_i(t - g) = {j != i up at t - g, within c_i[t - g] of i then}
    if i is up at t - g (it transmitted then, with a range >= c_i[t - g]), else 0."""
    e = trace.scenario.energy
    steps, n = trace.sent.shape
    # distances are symmetric: [t, j, i] is ||r_i - r_j||, and maxima over j run on axis 1
    # (a reduction across rows, much faster than along the short last axis)
    dist = pairwise_distances(trace.positions[:-1])  # (K, N, N)
    c = reach_floor(trace, dist)
    alive: BoolArray = alive_table(n, steps, trace.scenario.faults.crash_triples())
    near = (dist <= c[:, None, :]) & alive[..., None] & ~np.eye(n, dtype=np.bool_)  # [t, j, i]
    out: FloatArray = np.full((steps, max_gap, n), np.inf)
    for g in range(1, min(max_gap, steps - 1) + 1):
        m = np.max(np.where(near[:-g], dist[g:], 0.0), axis=1)  # (K - g, N)
        need = np.maximum(c[g:], np.where(alive[:-g], m, 0.0))
        out[g:, g - 1] = np.where(alive[g:], e.epsilon * need ** e.alpha, 0.0)
    return out


def joint_energies(trace: Trace, max_gap: int | None = None) -> FloatArray:
    """(N,): per agent the joint bound, the cheapest instant sequence under ``step_costs``
    (``max_gap``: the scenario's ``[policy] max_gap`` if None); 0 for an agent that never
    transmits. O(K max_gap N) after the costs."""
    gap = trace.scenario.max_gap if max_gap is None else max_gap
    return cheapest_instants(*_columns(trace, gap), gap)


def joint_energy(trace: Trace, max_gap: int | None = None) -> float:
    """The joint clairvoyant bound: the sum of ``joint_energies``."""
    return float(np.sum(joint_energies(trace, max_gap)))


def joint_energy_many(traces: Sequence[Trace], budget: int = 1 << 22) -> list[float]:
    """``joint_energy`` of each trace (its scenario's max_gap), the same numbers: traces of
    one shape share one shortest-path loop, about ``budget`` costs at a time."""
    out: list[float] = []
    i = 0
    while i < len(traces):
        k, n = traces[i].sent.shape
        gap = traces[i].scenario.max_gap
        j = i + 1
        while j < len(traces) and traces[j].sent.shape == (k, n) and \
                traces[j].scenario.max_gap == gap and (j - i + 1) * k * gap * n <= budget:
            j += 1
        first, start, w = zip(*(_columns(t, gap) for t in traces[i:j]), strict=True)
        cheapest = cheapest_instants(np.concatenate(first), np.concatenate(start),
                             np.concatenate(w, axis=-1), gap)
        out.extend(float(np.sum(c)) for c in np.split(cheapest, j - i))
        i = j
    return out


def _columns(trace: Trace, gap: int) -> tuple[IntArray, FloatArray, FloatArray]:
    """A trace's shortest-path input: first instants (N,), their costs (N,), step_costs."""
    e = trace.scenario.energy
    start = e.epsilon * trace.scenario.initial_ranges() ** e.alpha
    return first_sends(trace), start, step_costs(trace, gap)


def cheapest_instants(first: IntArray, start: FloatArray, w: FloatArray, gap: int
                      ) -> FloatArray:
    """(M,): per column the cheapest instant sequence from ``first`` (cost ``start``) with
    the costs ``w`` (K, gap, M; [t, g - 1]: instant t after instant t - g), ending within
    gap of K; 0 where ``first`` is -1. A shortest path, O(K gap M)."""
    steps, m = w.shape[0], first.size
    best = np.full((steps, m), np.inf)  # best[t, i]: cheapest sequence ending at instant t
    cols = np.flatnonzero(first >= 0)
    best[first[cols], cols] = start[cols]
    for t in range(1, steps):
        g = min(gap, t)
        via = best[t - g:t][::-1] + w[t, :g]  # (g, M): from t - 1, .., t - g
        best[t] = np.minimum(best[t], via.min(axis=0))
    last = np.arange(steps)[:, None] >= steps - gap  # instants within gap of the end
    out: FloatArray = np.where(first >= 0, np.where(last, best, np.inf).min(axis=0), 0.0)
    return out
