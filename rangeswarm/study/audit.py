"""What a trace says about the paper's claims: which edges were lost, and what the same
transmissions would have cost a clairvoyant (docs/stress.md defines both precisely)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from rangeswarm.model.faults import alive_table
from rangeswarm.model.laws import BoolArray, FloatArray, IntArray, delivery, pairwise_distances
from rangeswarm.runs.trace import Trace


class Edge(NamedTuple):
    """A lost edge: at ``step``, ``sender`` (0-based id) no longer reached ``receiver``."""

    step: int
    sender: int
    receiver: int


def previous_send(sent: BoolArray) -> IntArray:
    """(K, N): the step of each agent's previous transmission before k (-1 if none)."""
    steps = sent.shape[0]
    stamp = np.where(sent, np.arange(steps)[:, None], -1)
    before = np.maximum.accumulate(stamp, axis=0)
    out: IntArray = np.vstack([np.full((1, sent.shape[1]), -1), before[:-1]])
    return out


def in_range(trace: Trace, dist: FloatArray | None = None) -> BoolArray:
    """(K, N, N): [k, i, j] j was within i's range at i's step-k transmission and up.

    The lost edges of docs/semantics.md §4: with delivery loss this includes the dropped deliveries
    (``delivered`` does not), exactly as the simulator counts lost edges. ``dist``: the
    trace's (K, N, N) distances, if already computed.
    """
    if dist is None:
        dist = pairwise_distances(trace.positions[:-1])
    ranges = np.where(trace.sent, trace.ranges, 0.0)
    alive = alive_table(trace.sent.shape[1], trace.steps, trace.scenario.faults.crash_triples())
    out: BoolArray = delivery(dist, ranges, trace.sent) & alive[:, None, :]
    return out


def previous_receivers(trace: Trace) -> BoolArray:
    """(K, N, N): [k, i, j] is True when i transmits at k and had j in range at its previous
    transmission."""
    prev = previous_send(trace.sent)
    n = trace.sent.shape[1]
    rows = in_range(trace)[np.maximum(prev, 0), np.arange(n)[None, :]]  # (K, N, N)
    out: BoolArray = rows & ((prev >= 0) & trace.sent)[..., None]
    return out


def lost_edges(trace: Trace) -> list[Edge]:
    """Every lost edge in order of step, sender, receiver (docs/semantics.md §4)."""
    lost = previous_receivers(trace) & ~in_range(trace)
    return [Edge(int(k), int(i), int(j)) for k, i, j in np.argwhere(lost)]


def first_lost_edge(trace: Trace) -> Edge | None:
    """The first lost edge (smallest step, then sender, then receiver), or None."""
    lost = previous_receivers(trace) & ~in_range(trace)
    hits = np.argwhere(lost)
    return Edge(*(int(v) for v in hits[0])) if hits.size else None


def needed_ranges(trace: Trace) -> FloatArray:
    """(K, N): the smallest range that keeps every edge of i's previous transmission at k,
    from the true positions r[k] (0 if that transmission reached nobody; the initial range
    for a first transmission; NaN where i is silent)."""
    dist = pairwise_distances(trace.positions[:-1])  # (K, N, N)
    need = np.max(np.where(previous_receivers(trace), dist, 0.0), axis=-1)
    first = trace.sent & (previous_send(trace.sent) < 0)
    need = np.where(first, trace.scenario.initial_ranges()[None, :], need)
    out: FloatArray = np.where(trace.sent, need, np.nan)
    return out


def clairvoyant_energy(trace: Trace) -> float:
    """The clairvoyant lower bound: the trace's transmissions, each charged
    epsilon * needed_range**alpha instead of its actual range."""
    e = trace.scenario.energy
    need = needed_ranges(trace)
    return float(np.sum(np.where(trace.sent, e.epsilon * np.nan_to_num(need) ** e.alpha, 0.0)))
