"""The scalar twin of one agent's step: plain Python floats, no numpy.

An agent process computes one row per step; numpy's per-call overhead on one-row arrays
costs several times the arithmetic. These functions repeat, operation for operation, what
``rangeswarm.model.laws.consensus_control`` and the built-in policies of
``rangeswarm.model.policies`` compute for one row, so that the results are bitwise the
same. The numpy functions remain the definition and the simulator's; these are their row
forms, which the registry (``policies.BUILTIN``) pairs with them: an agent process steps
on plain floats (``agents.state.ScalarAgentState``) when the scenario's policy has a row
form, and tests/test_scalar.py checks every row form of the registry against its array
form with hypothesis over random inputs.

Rules that make the bits agree:
- a norm is ``abs(complex(x, y))``, which calls the C library's ``hypot`` as ``np.hypot``
  does (``math.hypot`` has its own algorithm and differs in the last bit on about 0.15 % of
  inputs); where it raises OverflowError, numpy gives inf; a NaN is handled before it
  (with a NaN part and no infinite one, CPython returns NaN without resetting ``errno``, so
  a stale ERANGE left by an earlier overflow makes it raise);
- a sum over held neighbours starts from 0.0 and adds in increasing sender id, as
  ``np.add.reduce(..., where=)`` does along a non-innermost axis;
- ``min``/``max`` propagate NaN as ``np.minimum``/``np.maximum`` do;
- an integer times a float converts the integer first, as numpy's int64 * float64.
Nothing here imports zenoh, rerun or asyncio.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rangeswarm.model.laws import SAFE_SLACK

_INF = float("inf")
Vec = tuple[float, float]


def norm(x: float, y: float) -> float:
    """||(x, y)||, bitwise ``np.hypot(x, y)``."""
    if x != x or y != y:  # NaN: inf if the other is infinite, else NaN, as C's hypot does
        return _INF if _INF in (x, -x, y, -y) else x + y
    try:
        return abs(complex(x, y))
    except OverflowError:
        return _INF


def _min(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN propagates)."""
    if a != a or b != b:
        return a + b
    return a if a < b else b


def _max(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN propagates)."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


def control(position: Vec, held: Sequence[Vec], gamma: float) -> Vec:
    """u = -sat_gamma(sum over held h of (r - h)); ``held`` in increasing sender id.

    Bitwise ``consensus_control`` on one row (``laws.saturate`` included)."""
    px, py = position
    zx = zy = 0.0
    for hx, hy in held:
        zx += px - hx
        zy += py - hy
    n = norm(zx, zy)
    scale = 1.0 if n <= gamma else gamma / (n if n > gamma else 1.0)
    return -(zx * scale), -(zy * scale)


@dataclass(frozen=True, slots=True)
class RowPlan:
    """``policies.PlanInput`` of one row, sparse: what the agent knows when it plans.

    k: the step; reached, distance: the acked receivers (increasing ids) and their
    distances; held: sender id -> (x, y, valid while step < this, sent at step) of every
    message held valid at k, in increasing id; heard: the senders heard since the last
    step (None: those whose message was sent at k, the lockstep rule; a real-time agent's
    own steps are not its senders', so it names them), each one held; n: the team size.
    The other fields are PlanInput's, as plain numbers (``range`` is in ``rt``, the only
    row forms that read it); ``rt``: the real-time fields of a real-time agent's row, for
    the row forms that read them (rangeswarm.model.rtscalar), None in lockstep.
    """

    n: int
    k: int
    reached: Sequence[int]
    distance: Sequence[float]
    control: Vec
    delta: int
    initial_range: float
    T: float
    gamma: float
    position: Vec
    held: dict[int, tuple[float, float, int, int]]
    heard: frozenset[int] | None = None
    rt: RtRow | None = None


@dataclass(frozen=True, slots=True)
class RtRow:
    """``PlanInput``'s real-time fields of one row, as plain numbers (lists indexed by j)."""

    range: float  # d_k, the range transmitted with at k
    latency: float
    drift: float
    team_drift: Sequence[float]
    step: int
    seen_step: Sequence[int]  # -1 where no message of j was in
    ack_age: int
    ack_position: Vec
    announced: float | None = None  # safe_ann: the own bound of step k
    team_bound: Sequence[float] | None = None  # safe_ann: each j's bound (gamma: unknown)
    phase: float | None = None  # the own declared phase P_i (None: 0)
    team_phase: Sequence[float] | None = None  # each j's declared phase P_j (None: 0)


ScalarPolicy = Callable[[RowPlan], float]


def _farthest(plan: RowPlan) -> float:
    """``PlanInput.farthest``: the largest acked distance, 0 when nobody was reached."""
    far = 0.0
    for d in plan.distance:
        far = _max(far, d)
    return far


def fixed(plan: RowPlan) -> float:
    """``policies.fixed``."""
    return plan.initial_range


def _lemma(plan: RowPlan, farthest: float) -> float:
    return farthest + plan.delta * (norm(*plan.control) + plan.gamma) * plan.T


def lemma(plan: RowPlan) -> float:
    """``policies.lemma``."""
    return _lemma(plan, _farthest(plan))


def alg1(plan: RowPlan) -> float:
    """``policies.alg1``."""
    farthest = _farthest(plan)
    if len(plan.reached) == plan.n - 1:
        return 2.0 * farthest
    return _lemma(plan, farthest)


def safe(plan: RowPlan) -> float:
    """``policies.safe``, term for term (see its docstring for the argument).

    The numpy version runs over all N entries; every entry that is neither held nor
    reached contributes the same values as the agent's own entry (its own position,
    radius 0, no ack), so that entry is computed once here and the loop runs over the held
    and the reached entries only: O(held + reached)."""
    n, T, gamma, delta = plan.n, plan.T, plan.gamma, plan.delta
    ux, uy = plan.control
    ox, oy = plan.position
    nx, ny = ox + T * ux, oy + T * uy  # r_i[k+1]
    gT = gamma * T
    held, k, heard = plan.held, plan.k, plan.heard
    own = norm(nx - ox, ny - oy)  # to_held and to_heard of an entry not held
    to_held_max = own + 0.0 * gT
    by_u = T * norm(ux, uy)
    worst_b = 0.0
    for j, d in zip(plan.reached, plan.distance, strict=True):
        h = held.get(j)
        by_ack = d + by_u
        if h is None:
            b = by_ack
        elif h[3] == k if heard is None else j in heard:  # heard at k
            b = norm(nx - h[0], ny - h[1])
        else:
            b = _min(by_ack, norm(nx - h[0], ny - h[1]) + max(k - h[3], 0) * gT)
        worst_b = _max(worst_b, b)
    for hx, hy, _, at in held.values():
        to_held_max = _max(to_held_max, norm(nx - hx, ny - hy) + max(k - at, 0) * gT)
    certified = len(held) == n - 1 and T * (n - 1) <= 1.0
    g = gamma
    if certified:
        diameter, corner = _certified_box(plan, nx, ny, gT)
        g = _min(gamma, (n - 1) * diameter)
    worst = worst_b + (2 * delta - 1) * g * T
    triangle = worst if plan.reached else 0.0
    hull = _INF
    if certified:
        hull = _min(diameter, _min(to_held_max, corner) + (delta - 1) * g * T)
    bound = _min(triangle, hull)
    scale = 1.0 + _max(abs(ox), abs(oy)) + bound
    return bound + SAFE_SLACK * scale


def _certified_box(plan: RowPlan, nx: float, ny: float, gT: float) -> tuple[float, float]:
    """``policies._certified_box`` of one row: (B's diagonal, distance from r_i[k+1] to
    B's farthest corner). The entries not held (the own one among them) add the own
    position to every bound."""
    ox, oy = plan.position
    acked = dict(zip(plan.reached, plan.distance, strict=True))
    lo_x = hi_x = ox
    lo_y = hi_y = oy
    k = plan.k
    for j, (hx, hy, _, at) in plan.held.items():
        radius = max(k - at, 0) * gT
        xlo, xhi, ylo, yhi = hx - radius, hx + radius, hy - radius, hy + radius
        d = acked.get(j)
        if d is not None:
            xlo, xhi = _max(xlo, ox - d), _min(xhi, ox + d)
            ylo, yhi = _max(ylo, oy - d), _min(yhi, oy + d)
        lo_x, hi_x = _min(_min(lo_x, xlo), hx), _max(_max(hi_x, xhi), hx)
        lo_y, hi_y = _min(_min(lo_y, ylo), hy), _max(_max(hi_y, yhi), hy)
    diameter = norm(hi_x - lo_x, hi_y - lo_y)
    corner = norm(_max(abs(nx - lo_x), abs(nx - hi_x)), _max(abs(ny - lo_y), abs(ny - hi_y)))
    return diameter, corner
