"""The pure laws of the model (docs/semantics.md §1-2): numpy arrays in, numpy arrays out.

Every function accepts any number of leading batch axes ("...") so that the reference
simulator (all agents, many scenarios at once) and an agent process (one row) call the very
same code and get bitwise identical numbers. Positions and ranges are in length units,
controls in length per unit time. Nothing here imports zenoh, rerun or asyncio.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

# The relative rounding allowance of the policies ``safe`` and ``safe_rt`` (docs/policies.md,
# section 4.1), one value for their array forms (policies) and row forms (scalar).
SAFE_SLACK = 1e-10


def norm2(z: FloatArray) -> FloatArray:
    """Euclidean norm of planar vectors: (..., 2) -> (...)."""
    return np.hypot(z[..., 0], z[..., 1])


def saturate(z: FloatArray, gamma: ArrayLike) -> FloatArray:
    """The paper's sat_gamma: z where ||z|| <= gamma, else gamma z / ||z||.

    z: (..., 2); gamma: scalar or (...) broadcastable to z's leading axes.
    """
    n = norm2(z)
    g = np.asarray(gamma, dtype=np.float64)
    scale = np.where(n <= g, 1.0, g / np.where(n > g, n, 1.0))
    return z * scale[..., None]


def consensus_control(
    position: FloatArray, held: FloatArray, valid: BoolArray, gamma: ArrayLike
) -> FloatArray:
    """Bounded consensus control u = -sat_gamma(sum over valid j of (r - h_j)).

    position: (..., 2) own position r; held: (..., N, 2) held neighbour positions h_j
    (finite; entries where ``valid`` is False are ignored); valid: (..., N) which held
    values count. Returns u: (..., 2).

    The differences are added one neighbour at a time in increasing id order (numpy reduces
    a non-innermost axis sequentially), so coincident agents give exactly zero and each
    row's result does not depend on how many rows are passed: agents (one row) and the
    simulator (all rows) agree bitwise.
    """
    total = np.add.reduce(position[..., None, :] - held, axis=-2, where=valid[..., None])
    return -saturate(total, gamma)


def pairwise_distances(position: FloatArray) -> FloatArray:
    """All distances ||r_i - r_j||: (..., N, 2) -> (..., N, N), symmetric, zero diagonal."""
    x = position[..., 0]
    y = position[..., 1]
    return np.hypot(x[..., :, None] - x[..., None, :], y[..., :, None] - y[..., None, :])


def delivery(distance: FloatArray, ranges: FloatArray, sent: BoolArray) -> BoolArray:
    """Who hears whom: out[..., i, j] is True when i transmits and j != i lies within d_i.

    distance: (..., N, N) true distances; ranges: (..., N) transmit ranges d_i;
    sent: (..., N) which agents transmit. The range test is inclusive (<=).
    """
    n = distance.shape[-1]
    heard = (distance <= ranges[..., :, None]) & sent[..., :, None]
    heard &= ~np.eye(n, dtype=np.bool_)
    return heard


def transmit_energy(
    ranges: FloatArray, sent: BoolArray, epsilon: ArrayLike, alpha: ArrayLike
) -> FloatArray:
    """Energy charged for one step: epsilon * d**alpha per transmission, 0 when silent."""
    eps = np.asarray(epsilon, dtype=np.float64)
    alp = np.asarray(alpha, dtype=np.float64)
    safe = np.where(sent, ranges, 0.0)
    return np.where(sent, eps * safe**alp, 0.0)


def spread(position: FloatArray) -> FloatArray:
    """Maximal pairwise distance of a team: (..., N, 2) -> (...)."""
    out: FloatArray = np.max(pairwise_distances(position), axis=(-2, -1))
    return out


def has_spanning_tree(adjacency: BoolArray) -> bool:
    """Whether the directed graph adjacency[i, j] (i -> j: j hears i) has a directed spanning
    tree, i.e. some root reaches every agent.

    O(N^2) (breadth-first searches over the rows): the last agent from which a new search
    had to start reaches everyone if anyone does (the "mother vertex" argument); one more
    search from it decides.
    """
    adj = np.asarray(adjacency, dtype=np.bool_)
    n = adj.shape[0]
    if n == 0:
        return False

    def search(start: int, seen: BoolArray) -> None:
        seen[start] = True
        frontier = np.array([start])
        while frontier.size:
            new = adj[frontier].any(axis=0) & ~seen
            seen |= new
            frontier = np.flatnonzero(new)

    seen = np.zeros(n, dtype=np.bool_)
    root = 0
    for v in range(n):
        if not seen[v]:
            search(v, seen)
            root = v
    seen[:] = False
    search(root, seen)
    return bool(seen.all())
