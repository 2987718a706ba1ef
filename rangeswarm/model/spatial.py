"""Sparse delivery with a uniform grid (cell list): who hears whom without the N x N matrix.

``sparse_delivery`` returns exactly the pairs for which ``laws.delivery`` is True, with the
very same floating-point distances as ``laws.pairwise_distances`` (``np.hypot`` of
``x_i - x_j`` and ``y_i - y_j``), sorted by sender then receiver. The grid only proposes
candidates; every candidate is then decided by the same ``distance <= range`` test as the
dense law, so the result is bitwise identical, not approximately equal.

Why no pair is missed: if ``hypot(dx, dy) <= d`` then ``|dx| <= d`` (a faithfully rounded
hypot is never below ``|dx|``), so the receiver lies in the closed strip
``[x_i - d, x_i + d]`` up to rounding. Each transmitter scans the cells of that box widened
by a pad (``2**-40`` relative to the coordinates and range, far above any rounding error),
and the float cell index ``floor((v - x0) / h)`` is monotone in v, so the receiver's cell is
inside the scanned window. Cost: O(N log N) for the grid plus O(candidates) for the scan,
where candidates are about (2d + 2h)^2 / (pi d^2) times the deliveries for cell side h.

Teams of at most ``DENSE_UP_TO`` agents take the dense law itself (faster there, the same
pairs by construction). ``one_sender`` is the same law for one transmitter (the real-time
channel judges each report on arrival): O(N), the same pairs and bits. ``lost_edges``
counts lost edges (docs/semantics.md §4) on sparse reach sets. Together they are what a
channel needs per step without any N x N array. Nothing here imports zenoh, rerun or
asyncio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray, delivery, pairwise_distances

PAD = 2.0**-40  # relative widening of each scan window (rounding errors are ~2**-53)
CHUNK = 1 << 21  # candidate pairs tested at once (bounds the scan's memory)
DENSE_UP_TO = 128  # teams this small are faster with the N x N law (bench/bench_spatial.py)


@dataclass(frozen=True)
class Deliveries:
    """The deliveries of one step in sparse form, D pairs, sorted by sender then receiver.

    sender, receiver: (D,) int64 agent indices (sender i was heard by receiver j);
    distance: (D,) float64, ||r_i - r_j|| exactly as ``laws.pairwise_distances`` gives it;
    n: the team size N.
    """

    sender: IntArray
    receiver: IntArray
    distance: FloatArray
    n: int

    def dense(self) -> BoolArray:
        """The (N, N) matrix of ``laws.delivery``: out[i, j] when j heard i."""
        out = np.zeros((self.n, self.n), dtype=np.bool_)
        out[self.sender, self.receiver] = True
        return out


def _empty(n: int) -> Deliveries:
    none = np.zeros(0, dtype=np.int64)
    return Deliveries(none, none.copy(), np.zeros(0), n)


@dataclass(frozen=True)
class _Grid:
    """Points bucketed in square cells of side h; cells numbered cx * gy + cy."""

    x0: float
    y0: float
    h: float
    gx: int
    gy: int
    order: IntArray  # point indices sorted by cell
    start: IntArray  # (gx * gy + 1,) offsets of each cell's points in ``order``

    def cx(self, v: FloatArray) -> IntArray:
        return _cell(v, self.x0, self.h, self.gx)

    def cy(self, v: FloatArray) -> IntArray:
        return _cell(v, self.y0, self.h, self.gy)


def _cell(v: FloatArray, origin: float, h: float, size: int) -> IntArray:
    """Cell coordinate floor((v - origin) / h), clipped to 0..size-1: monotone in v, and
    defined for infinite v."""
    return np.clip(np.floor((v - origin) / h), 0, size - 1).astype(np.int64)


def _grid(x: FloatArray, y: FloatArray, typical: float, cell: float | None) -> _Grid:
    n = x.shape[0]
    x0, y0 = float(x.min()), float(y.min())  # the span is finite (_check_span)
    g = max(1.0, float(np.ceil(np.sqrt(n))))  # at most about N cells in all
    span_h = max(float(x.max()) / g - x0 / g, float(y.max()) / g - y0 / g)
    h = max(typical if cell is None else cell, span_h)
    if not (np.isfinite(h) and h > 0.0):
        h = 1.0  # all points coincide and ranges are zero: one cell
    gx = int(np.floor((float(x.max()) - x0) / h)) + 1
    gy = int(np.floor((float(y.max()) - y0) / h)) + 1
    ids = _cell(x, x0, h, gx) * gy + _cell(y, y0, h, gy)
    order = np.argsort(ids, kind="stable").astype(np.int64)
    start = np.zeros(gx * gy + 1, dtype=np.int64)
    np.cumsum(np.bincount(ids, minlength=gx * gy), out=start[1:])
    return _Grid(x0, y0, h, gx, gy, order, start)


def _check_span(x: FloatArray, y: FloatArray) -> None:
    # Python floats: an overflow is inf, without numpy's warning machinery (errstate)
    spans = (float(x.max()) - float(x.min()), float(y.max()) - float(y.min()))
    if not (math.isfinite(spans[0]) and math.isfinite(spans[1])):
        raise ValueError("position: coordinate span overflows float64")


def _ranks(counts: IntArray) -> IntArray:
    """0..c-1 for each c in counts, concatenated."""
    total = int(counts.sum())
    return np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)


def sparse_delivery(
    position: ArrayLike, ranges: ArrayLike, sent: ArrayLike, cell: float | None = None,
    index: bool | None = None,
) -> Deliveries:
    """The pairs of ``laws.delivery(laws.pairwise_distances(position), ranges, sent)``.

    position: (N, 2) finite coordinates; ranges: (N,) transmit ranges (negative or NaN
    ranges reach nobody, inf reaches everyone, as in the dense law); sent: (N,) bool.
    cell: grid cell side (default: the median finite range of the transmitters, at least
    span / ceil(sqrt(N)) so that the grid has about N cells or fewer). index: use the grid
    index (True) or the dense law (False); default: the grid above DENSE_UP_TO agents or
    when ``cell`` is given. Both give the same pairs and bits.
    """
    pos = np.asarray(position, dtype=np.float64)
    d_all = np.asarray(ranges, dtype=np.float64)
    on = np.asarray(sent, dtype=np.bool_)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ValueError(f"position: expected shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if d_all.shape != (n,) or on.shape != (n,):
        raise ValueError(f"ranges and sent: expected shape ({n},)")
    if not np.all(np.isfinite(pos)):
        raise ValueError("position: coordinates must be finite")
    if n:
        _check_span(pos[:, 0], pos[:, 1])
    use_grid = (n > DENSE_UP_TO or cell is not None) if index is None else index
    if not use_grid:
        return _dense(pos, d_all, on)
    active = np.flatnonzero(on & (d_all >= 0.0))  # NaN and negative ranges reach nobody
    if active.size == 0:
        return _empty(n)
    x = np.ascontiguousarray(pos[:, 0])
    y = np.ascontiguousarray(pos[:, 1])
    d = d_all[active]
    finite = d[np.isfinite(d)]
    median = float(np.partition(finite, finite.size // 2)[finite.size // 2]) if finite.size else 0.0
    grid = _grid(x, y, median, cell)

    # Scan window of each transmitter: columns cxlo..cxhi, rows cylo..cyhi.
    # Huge windows may overflow to +-inf: intended, they are clipped to the grid.
    with np.errstate(over="ignore"):
        pad = PAD * (float(np.max(np.abs(pos))) + d) + 1e-300
        xa, ya = x[active], y[active]
        cxlo, cxhi = grid.cx(xa - d - pad), grid.cx(xa + d + pad)
        cylo, cyhi = grid.cy(ya - d - pad), grid.cy(ya + d + pad)

    # One (transmitter, column) pair per column: the column's cells cylo..cyhi are
    # consecutive in the cell numbering, so their points form one slice of grid.order.
    ncol = cxhi - cxlo + 1
    owner = np.repeat(np.arange(active.size, dtype=np.int64), ncol)
    column = np.repeat(cxlo, ncol) + _ranks(ncol)
    lo = grid.start[column * grid.gy + cylo[owner]]
    count = grid.start[column * grid.gy + cyhi[owner] + 1] - lo
    per_sender = np.add.reduceat(count, np.cumsum(ncol) - ncol)
    pair_end = np.cumsum(ncol)

    senders: list[IntArray] = []
    receivers: list[IntArray] = []
    distances: list[FloatArray] = []
    cum = np.cumsum(per_sender)
    first = 0
    while first < active.size:
        base = int(cum[first - 1]) if first else 0
        last = max(first + 1, int(np.searchsorted(cum, base + CHUNK, side="right")))
        p0 = int(pair_end[first - 1]) if first else 0
        p1 = int(pair_end[last - 1])
        c = count[p0:p1]
        cand_i = active[np.repeat(owner[p0:p1], c)]
        cand_j = grid.order[np.repeat(lo[p0:p1], c) + _ranks(c)]
        dist = np.hypot(x[cand_i] - x[cand_j], y[cand_i] - y[cand_j])
        keep = (dist <= d_all[cand_i]) & (cand_i != cand_j)
        i, j, dist = cand_i[keep], cand_j[keep], dist[keep]
        sort = np.argsort(i * n + j, kind="stable")
        senders.append(i[sort])
        receivers.append(j[sort])
        distances.append(dist[sort])
        first = last
    return Deliveries(
        np.concatenate(senders), np.concatenate(receivers), np.concatenate(distances), n
    )


def one_sender(position: FloatArray, i: int, d: float) -> tuple[IntArray, FloatArray]:
    """The receivers of ``i``'s transmission with range ``d`` and their distances: row i
    of ``laws.delivery(laws.pairwise_distances(position), ...)``, in increasing order of
    receiver, with the same bits (``np.hypot`` of ``x_i - x_j`` and ``y_i - y_j``).

    position: (N, 2); i: the sender; d: its range (NaN or negative reach nobody)."""
    dist = np.hypot(position[i, 0] - position[:, 0], position[i, 1] - position[:, 1])
    heard = dist <= d
    heard[i] = False
    j = np.flatnonzero(heard)
    return j, dist[j]


def _dense(pos: FloatArray, ranges: FloatArray, sent: BoolArray) -> Deliveries:
    """The dense law's pairs, already sorted by sender then receiver (np.nonzero order)."""
    dist = pairwise_distances(pos)
    i, j = np.nonzero(delivery(dist, ranges, sent))
    return Deliveries(i.astype(np.int64), j.astype(np.int64), dist[i, j], pos.shape[0])


def sender_block(keys: IntArray, i: int, n: int) -> tuple[int, int]:
    """Where sender i's pairs lie in sorted keys ``i * N + j``: ``keys[a:b]``."""
    return int(keys.searchsorted(i * n)), int(keys.searchsorted((i + 1) * n))


def lost_edges(
    reached: IntArray, now: Deliveries, sent: ArrayLike
) -> tuple[IntArray, IntArray]:
    """docs/semantics.md §4 on sparse sets: edges lost at this step, and the updated reach.

    reached: sorted keys ``i * N + j`` of the pairs each agent i reached at its previous
    transmission (start with an empty array); now: this step's deliveries; sent: (N,) bool.
    Returns (lost (N,) int64: for each transmitter, the agents it reached last time and
    misses now; 0 for silent agents, as in the simulator's ``lost``), and the new sorted
    keys, where each transmitter's previous reach is replaced by this step's.
    """
    n = now.n
    on = np.asarray(sent, dtype=np.bool_)
    keys = np.asarray(reached, dtype=np.int64)
    current = now.sender * n + now.receiver  # sorted: pairs are by sender, then receiver
    senders = np.flatnonzero(on)
    if senders.size == 1:  # one report on arrival (real time): splice i's block, O(keys)
        i = int(senders[0])
        a, b = sender_block(keys, i, n)
        lost = np.zeros(n, dtype=np.int64)
        if b > a:  # a set difference of a few ints: far cheaper than np.isin at this size
            lost[i] = len(set(keys[a:b].tolist()).difference(current.tolist()))
        return lost, np.concatenate([keys[:a], current, keys[b:]])
    owner = keys // n
    renewed = on[owner]
    everyone = bool(renewed.all())  # e.g. synchronous schedules: no mask, no merge
    previous = keys if everyone else keys[renewed]
    at = np.minimum(np.searchsorted(current, previous), max(current.size - 1, 0))
    still = current[at] == previous if current.size else np.zeros(previous.size, np.bool_)
    gone = previous[~still] // n
    lost = np.bincount(gone, minlength=n).astype(np.int64)
    if everyone:
        return lost, current
    return lost, np.sort(np.concatenate([keys[~renewed], current]), kind="stable")
