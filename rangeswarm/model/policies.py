"""Range policies (docs/semantics.md §3): how an agent plans the range of its next transmission.

A policy is a pure function ``policy(plan: PlanInput) -> ranges`` vectorized over rows:
each row is one agent that has just transmitted and knows only its own acks, its own
control and its own schedule. It returns one non-negative finite range per row. The
simulator calls it with every transmitting agent of every scenario at once, an agent
process with its single row; both get the same numbers.

Built-in names: ``fixed``, ``lemma``, ``alg1`` (the paper's), ``safe`` (ours, provably
lossless under every send schedule; proof in docs/policies.md) and ``safe_rt`` (``safe``
under the real-time clock's model: latency bound, drifts, missing acks; section 8 there).
``BUILTIN`` is their one registry: per name a ``PolicySpec`` holding the array form (here),
the row form (``rangeswarm.model.scalar``) and what the engines may do with it; every list
of built-in names is read from it. A scenario may also name its own policy as a dotted
path ``package.module:function`` (a function, or a ``PolicySpec`` declaring its abilities).
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from rangeswarm.model import rtscalar, scalar
from rangeswarm.model.announce import moves
from rangeswarm.model.laws import SAFE_SLACK, BoolArray, FloatArray, IntArray, norm2
from rangeswarm.model.timing import window_steps, window_steps_seen


@dataclass(frozen=True)
class PlanInput:
    """What a transmitting agent knows when it plans; M rows, N agents in the team.

    reached: (M, N) bool, the receivers listed in this transmission's ack.
    distance: (M, N) float, the acked distance to each receiver at this step (0 elsewhere).
    control: (M, 2) float, the agent's control u_i[k] of this step.
    delta: (M,) int, steps until its next scheduled transmission (kappa_{s+1} - kappa_s).
    range: (M,) float, the range it transmitted with at this step.
    initial_range: (M,) float, its initial range d_i[0].
    T, gamma: (M,) float, the scenario's sampling period and control bound.
    position: (M, 2) float, the agent's own position r_i[k].
    heard: (M, N) bool, whose step-k transmissions the agent itself received at k.
    heard_position: (M, N, 2) float, the positions r_j[k] in those messages; entries where
        ``heard`` is False are unspecified (possibly a read-only view): mask with ``heard``.
    held: (M, N) bool, the messages the agent holds that are still valid at this step (after
        this step's deliveries, so ``heard`` implies ``held``).
    held_position: (M, N, 2) float, the position in each held message; unspecified where
        ``held`` is False (possibly a read-only view).
    held_age: (M, N) int, steps since each held message was sent (0 where heard).

    Real-time clock only (None means the lockstep values, which the simulator and the
    lockstep agents leave in place):
    ack_age: (M,) int, own steps since the transmission whose ack ``reached`` and
        ``distance`` hold: 0 when this transmission's ack came back before the agent acted
        (None: 0 everywhere), k - k_a when it did not and the latest ack received is the one
        of the transmission at k_a, -1 when none was ever received (then they are empty).
    ack_position: (M, 2) float, the agent's position r_i[k_a] at that transmission.
    latency: (M,) float, the report latency bound L, model seconds (None: 0).
    drift: (M,) float, the agent's own declared clock drift D_i (None: 0).
    team_drift: (M, N) float, every agent's declared drift D_j (None: 0).
    step: (M,) int, the agent's own step k (None: the window is bounded without it).
    phase: (M,) float, the agent's own declared phase P_i in [0, 1) (None: 0).
    team_phase: (M, N) float, every agent's declared phase P_j (None: 0).
    seen_step: (M, N) int, per agent j the highest own step of j among the messages received
        before this transmission was sent (-1: none; None: not used).
    announced: (M,) float, the speed bound the agent announced at its own step k (section
        8.7; None: gamma, no announcement).
    team_bound: (M, N) float, per receiver of the ack the bound it announced in the report
        the ack's distance was measured at (gamma elsewhere; None: gamma everywhere).
    """

    reached: BoolArray
    distance: FloatArray
    control: FloatArray
    delta: IntArray
    range: FloatArray
    initial_range: FloatArray
    T: FloatArray
    gamma: FloatArray
    position: FloatArray
    heard: BoolArray
    heard_position: FloatArray
    held: BoolArray
    held_position: FloatArray
    held_age: IntArray
    ack_age: IntArray | None = None
    ack_position: FloatArray | None = None
    latency: FloatArray | None = None
    drift: FloatArray | None = None
    team_drift: FloatArray | None = None
    step: IntArray | None = None
    phase: FloatArray | None = None
    team_phase: FloatArray | None = None
    seen_step: IntArray | None = None
    announced: FloatArray | None = None
    team_bound: FloatArray | None = None

    @property
    def acked(self) -> BoolArray:
        """Whether each row's transmission was acknowledged in time (always in lockstep)."""
        out: BoolArray = np.ones(self.reached.shape[0], dtype=np.bool_) \
            if self.ack_age is None else self.ack_age == 0
        return out

    @property
    def farthest(self) -> FloatArray:
        """Largest acked distance per row (0 when nobody was reached)."""
        out: FloatArray = np.maximum.reduce(np.where(self.reached, self.distance, 0.0),
                                            axis=-1)
        return out

    @property
    def reached_all(self) -> BoolArray:
        """Whether each row's transmission reached all N-1 other agents."""
        count = np.add.reduce(self.reached, axis=-1, dtype=np.intp)
        out: BoolArray = count == self.reached.shape[-1] - 1
        return out


Policy = Callable[[PlanInput], FloatArray]


def fixed(plan: PlanInput) -> FloatArray:
    """The paper's baseline: always the initial range d_i[0]."""
    return plan.initial_range.copy()


def lemma(plan: PlanInput) -> FloatArray:
    """Lemmas 4.3 and 4.5 of the paper: max acked distance + delta (||u_i|| + gamma) T."""
    return _lemma(plan, plan.farthest)


def _lemma(plan: PlanInput, farthest: FloatArray) -> FloatArray:
    return farthest + plan.delta * (norm2(plan.control) + plan.gamma) * plan.T


def alg1(plan: PlanInput) -> FloatArray:
    """Algorithm 1: twice the max acked distance when everyone was reached, else ``lemma``.

    Line 4 of the printed algorithm reads ``+ ||u_i[k]|| + T gamma``; we use the Lemma's
    dimensionally consistent ``(||u_i[k]|| + gamma) T`` (times delta when intermittent).
    """
    farthest = plan.farthest
    return np.where(plan.reached_all, 2.0 * farthest, _lemma(plan, farthest))


def safe(plan: PlanInput) -> FloatArray:
    """Ours: the smallest range that a worst-case argument proves keeps every acked receiver,
    under any send schedule and stale held messages (docs/policies.md, sections 2-4).

    Per receiver j of this transmission at k, for the next one at k' = k + delta:
    ``b_j + (2 delta - 1) g T`` where ``b_j = ||r_i[k+1] - r_j[k]||`` exactly if j's step-k
    message was heard, else the smaller of ``dist_j + T ||u_i[k]||`` and, if a message of j
    sent a steps ago is held, ``||r_i[k+1] - h_j|| + a gamma T``; g = gamma bounds every
    agent's speed. Certificate: if the agent holds a valid message of all N-1 others, every
    value anyone holds is one of them, so a box B (``_certified_box``) contains every
    position and held value from k on. The range is then also capped by D, B's diagonal,
    and by ``max_{x in B} ||r_i[k+1] - x|| + (delta - 1) g T``, and speeds are bounded by
    g = min(gamma, (N-1) D). An empty ack gives 0. A slack SAFE_SLACK relative to the
    coordinates of the agent and of its receivers (at most ``|r_i| + bound``) covers
    floating-point rounding. Cost O(N) per row.
    """
    n = plan.reached.shape[-1]
    T, gamma, delta = plan.T, plan.gamma, plan.delta
    own_next = plan.position + T[:, None] * plan.control  # r_i[k+1], as the simulator moves it
    nx, ny = own_next[:, 0:1], own_next[:, 1:2]
    ox, oy = plan.position[:, 0:1], plan.position[:, 1:2]
    held = plan.held
    # Components (M, N): the held positions, the agent's own where nothing is held.
    hx = np.where(held, plan.held_position[..., 0], ox)
    hy = np.where(held, plan.held_position[..., 1], oy)
    radius = np.where(held, plan.held_age, 0) * (gamma * T)[:, None]  # r_j[k] within it
    to_held = np.hypot(nx - hx, ny - hy) + radius
    to_heard = np.hypot(nx - np.where(plan.heard, plan.heard_position[..., 0], ox),
                        ny - np.where(plan.heard, plan.heard_position[..., 1], oy))
    by_ack = plan.distance + (T * norm2(plan.control))[:, None]
    b = np.where(plan.heard, to_heard, np.where(held, np.minimum(by_ack, to_held), by_ack))
    certified = (np.count_nonzero(held, axis=-1) == n - 1) & (T * (n - 1) <= 1.0)
    diameter, corner = _certified_box(plan, hx, hy, radius, nx, ny)
    g = np.where(certified, np.minimum(gamma, (n - 1) * diameter), gamma)
    worst = np.max(np.where(plan.reached, b, 0.0), axis=-1) + (2 * delta - 1) * g * T
    triangle = np.where(np.any(plan.reached, axis=-1), worst, 0.0)
    far = np.minimum(np.max(to_held, axis=-1), corner) + (delta - 1) * g * T
    hull = np.where(certified, np.minimum(diameter, far), np.inf)
    bound = np.minimum(triangle, hull)
    # Rounding scales with the coordinates of i and of its receivers (|r_j| <= |r_i| + bound).
    scale = 1.0 + np.max(np.abs(plan.position), axis=-1) + bound
    out: FloatArray = bound + SAFE_SLACK * scale
    return out


def _certified_box(plan: PlanInput, hx: FloatArray, hy: FloatArray, radius: FloatArray,
                   nx: FloatArray, ny: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per row, the diagonal of the box B and the distance from r_i[k+1] = (nx, ny) to B's
    farthest corner. B spans r_i[k] (the entries not held: (hx, hy) is the own position
    there, radius 0), the held positions h_l, and for each l the box of the disk of
    ``radius`` around h_l (where r_l[k] is), cut by the box of the ack's disk of radius
    dist_l around r_i[k] when l was reached. Meaningful for certified rows only."""
    ox, oy, d = plan.position[:, 0:1], plan.position[:, 1:2], plan.distance
    reached = plan.reached
    xlo = np.where(reached, np.maximum(hx - radius, ox - d), hx - radius)
    xhi = np.where(reached, np.minimum(hx + radius, ox + d), hx + radius)
    ylo = np.where(reached, np.maximum(hy - radius, oy - d), hy - radius)
    yhi = np.where(reached, np.minimum(hy + radius, oy + d), hy + radius)
    lo_x = np.minimum(np.min(xlo, axis=-1), np.min(hx, axis=-1))[:, None]
    hi_x = np.maximum(np.max(xhi, axis=-1), np.max(hx, axis=-1))[:, None]
    lo_y = np.minimum(np.min(ylo, axis=-1), np.min(hy, axis=-1))[:, None]
    hi_y = np.maximum(np.max(yhi, axis=-1), np.max(hy, axis=-1))[:, None]
    diameter: FloatArray = np.hypot(hi_x - lo_x, hi_y - lo_y)[:, 0]
    corner: FloatArray = np.hypot(np.maximum(np.abs(nx - lo_x), np.abs(nx - hi_x)),
                                  np.maximum(np.abs(ny - lo_y), np.abs(ny - hi_y)))[:, 0]
    return diameter, corner


def safe_rt(plan: PlanInput) -> FloatArray:
    """``safe`` with the real-time margin of docs/policies.md, section 8 (F8-F10).

    Without the real-time fields (``latency`` None: the simulator and the lockstep clock)
    this is ``safe`` itself, bit for bit. Otherwise (the real-time agents, even with L = 0),
    with ``w_j(s) = window_steps(s, D_i, D_j, L, T)`` (the most own steps of j between two
    judgements of i's transmissions s own steps apart) and ``m = T ||u_i[k]|| + (delta - 1)
    gamma T`` (i's own move to k'): per acked receiver j, ``dist_j + m + w_j(delta) gamma T``
    (max over the ack; 0 for an empty ack). Without the ack, every receiver of this
    transmission was within its range d_k: ``A_j = d_k + m + w_j(delta) gamma T``; if the
    latest ack received (a own steps earlier, from r_i[k_a]) reached all N-1 others, each j
    is also within ``B_j = dist_j + ||r_i[k+1] - r_i[k_a]|| + (delta - 1 + w_j(delta + a))
    gamma T`` and the bound is ``max_j min(A_j, B_j)``, else ``max_j A_j``. Same rounding
    allowance as ``safe``. Cost O(N) per row.
    """
    if plan.latency is None:
        return safe(plan)
    return _realtime(plan, False)


def safe_ann(plan: PlanInput) -> FloatArray:
    """``safe_rt`` with announced motion bounds (docs/policies.md, section 8.7, F11-F13).

    Without the real-time fields this is ``safe`` itself, bit for bit. Otherwise each
    ``w gamma T`` of ``safe_rt`` (a receiver's move over its window w) becomes
    ``moves(w, b_j)``, b_j the bound the receiver announced in the report the ack's distance
    was measured at (``team_bound``; gamma where unknown: the missing-ack line A_j), and the
    agent's own ``(delta - 1) gamma T`` becomes ``moves(delta - 1, a_i[k])`` with the bound
    it announced itself at k (``announced``): it keeps it, its control clipped
    (rangeswarm.model.announce). Once the team has converged the bounds, the distances and
    the controls go to 0 and so does the range, to the rounding allowance.
    """
    if plan.latency is None:
        return safe(plan)
    return _realtime(plan, True)


def _realtime(plan: PlanInput, announced: bool) -> FloatArray:
    """The real-time bound of ``safe_rt`` (``announced`` False: every agent may move gamma
    T per own step) or of ``safe_ann`` (the announced bounds where known)."""
    assert plan.latency is not None
    m, n = plan.reached.shape
    latency = plan.latency
    own = np.zeros(m) if plan.drift is None else plan.drift
    team = np.zeros((m, n)) if plan.team_drift is None else plan.team_drift
    T, gamma, delta = plan.T, plan.gamma, plan.delta
    age = np.zeros_like(delta) if plan.ack_age is None else plan.ack_age
    step = (gamma * T)[:, None]
    if plan.step is None or plan.seen_step is None:
        w = window_steps(delta[:, None], own[:, None], team, latency[:, None], T[:, None])
    else:  # F8': fewer steps of j where a message of j was in before this transmission
        at = plan.step if plan.phase is None else plan.step + plan.phase  # k + P_i
        w = window_steps_seen(at[:, None], delta[:, None], own[:, None], team,
                              latency[:, None], T[:, None], plan.seen_step,
                              0.0 if plan.team_phase is None else plan.team_phase)
    if announced:  # F11, F12: the announced bounds (gamma where unknown)
        bounds = np.broadcast_to(gamma[:, None], (m, n)) if plan.team_bound is None \
            else plan.team_bound
        rest = moves(delta - 1, gamma if plan.announced is None else plan.announced, gamma,
                     T, after=1)[:, None]  # own steps k+1 .. k'-1 (F12)
        move_j = moves(w, bounds, gamma[:, None], T[:, None])
    else:
        rest = ((delta - 1) * gamma * T)[:, None]
        move_j = w * step
    own_move = (T * norm2(plan.control))[:, None] + rest
    reached, dist = plan.reached, plan.distance
    # acked in time: the ack's distances
    per_j = np.where(reached, dist + own_move + move_j, -np.inf)
    by_ack = np.where(reached.any(axis=-1), np.max(per_j, axis=-1), 0.0)
    # no ack: within d_k at k (A), or tracked from the latest ack that reached everyone (B)
    a_j = plan.range[:, None] + own_move + w * step
    ack_pos = plan.position if plan.ack_position is None else plan.ack_position
    own_next = plan.position + T[:, None] * plan.control
    since = norm2(own_next - ack_pos)[:, None]
    w_old = window_steps((delta + age)[:, None], own[:, None], team, latency[:, None],
                         T[:, None])
    if announced:
        b_j = dist + since + rest + moves(w_old, bounds, gamma[:, None], T[:, None])
    else:
        b_j = dist + since + ((delta - 1)[:, None] + w_old) * step
    everyone = (age > 0) & (np.count_nonzero(reached, axis=-1) == n - 1)
    tracked = np.max(np.where(reached, np.minimum(a_j, b_j), -np.inf), axis=-1)
    no_ack = np.where(everyone, tracked, np.max(a_j, axis=-1))
    bound = np.where(age == 0, by_ack, no_ack)
    scale = 1.0 + np.max(np.abs(plan.position), axis=-1) + bound
    out: FloatArray = bound + SAFE_SLACK * scale
    return out


class PolicyError(ValueError):
    """A policy name that cannot be resolved, or a policy that returned bad ranges."""


@dataclass(frozen=True)
class PolicySpec:
    """A range policy, as the registry holds it: its forms and its abilities.

    name: the scenario's name for it (a built-in name, or the dotted path).
    array: the policy, ``array(plan: PlanInput) -> ranges`` over rows: the definition, which
        the simulator and the numpy agents (``agents.state.AgentState``) call.
    row: its row form (``scalar.RowPlan`` -> range, plain floats, lockstep rows), bitwise
        ``array`` (tests/test_scalar.py checks every one in the registry), which the
        lockstep agents step on; None: array only (a custom policy always is). Required,
        so that a new built-in says which it is.
    plans_without_ack: ``array`` plans itself the rows whose ack did not come back in time
        (real-time clock); without it those rows keep the range they transmitted with.
    lockstep_as: the built-in this one equals bit for bit without the real-time fields
        (the simulator and the lockstep clock; tests/test_scalar.py checks it), None if
        none: stress runs and sweeps compare it only when named (``COMPARED``).
    announces: under the real-time clock the agents announce and keep a bound on their own
        speed (rangeswarm.model.announce), which ``array`` reads (``announced``,
        ``team_bound``); built-ins only.
    realtime_row: ``row`` also plans the real-time agents' rows (it reads ``RowPlan.rt``,
        rangeswarm.model.rtscalar), bitwise ``array`` on them (tests/test_rtscalar.py).
    """

    name: str
    array: Policy
    row: scalar.ScalarPolicy | None
    plans_without_ack: bool = False
    lockstep_as: str | None = None
    announces: bool = False
    realtime_row: bool = False

    def ranges(self, plan: PlanInput) -> FloatArray:
        """The policy's ranges, checked: one finite, non-negative range per row. Rows whose
        ack did not come back in time (``plan.ack_age`` not 0, real-time clock) keep their
        range (``plan.range``) unless the policy ``plans_without_ack``."""
        try:
            out = np.asarray(self.array(plan), dtype=np.float64)
        except Exception as exc:  # a user's policy: its failure is told in one line
            raise self._error(f"failed: {type(exc).__name__}: {exc}") from exc
        rows = plan.reached.shape[0]
        if out.shape != (rows,):
            raise self._error(f"returned shape {out.shape}, expected ({rows},)")
        if plan.ack_age is not None and not self.plans_without_ack:
            out = np.where(plan.acked, out, plan.range)
        if not (np.isfinite(out).all() and (out >= 0.0).all()):
            raise self._error(_BAD_RANGE)
        return out

    def row_range(self, plan: scalar.RowPlan) -> float:
        """``ranges`` of one row by the row form (which must be set), checked."""
        assert self.row is not None, f"{self.name} has no row form"
        out = self.row(plan)
        if not 0.0 <= out < np.inf:
            raise self._error(_BAD_RANGE)
        return out

    def _error(self, what: str) -> PolicyError:
        return PolicyError(f"range policy {self.name!r} {what}")


_BAD_RANGE = "returned a negative or non-finite range"

BUILTIN: Mapping[str, PolicySpec] = MappingProxyType({spec.name: spec for spec in (
    PolicySpec("fixed", fixed, scalar.fixed),
    PolicySpec("lemma", lemma, scalar.lemma),
    PolicySpec("alg1", alg1, scalar.alg1),
    PolicySpec("safe", safe, scalar.safe),
    PolicySpec("safe_rt", safe_rt, rtscalar.safe_rt, plans_without_ack=True,
               lockstep_as="safe", realtime_row=True),
    PolicySpec("safe_ann", safe_ann, rtscalar.safe_ann, plans_without_ack=True,
               lockstep_as="safe", announces=True, realtime_row=True),
)})
# what stress runs and sweeps compare by default: every built-in that is no other in lockstep
COMPARED: tuple[str, ...] = tuple(n for n, spec in BUILTIN.items() if spec.lockstep_as is None)


POLICY_ROOT_ENV = "RANGESWARM_POLICY_ROOT"


def policy_root() -> Path:
    """Where dotted-path policies are looked for besides ``sys.path``: the directory in
    RANGESWARM_POLICY_ROOT (the launcher sets it for its children, which may start
    isolated, without the current directory on their path), else the current directory."""
    return Path(os.environ.get(POLICY_ROOT_ENV) or os.getcwd()).absolute()


def check_name(name: str) -> tuple[str, str]:
    """The (module, function) of a dotted policy path ``package.module:function``, checked
    for its form only: nothing is imported (a scenario that is only loaded, shown or
    reviewed never runs its policy's code). Built-in names give ("", name)."""
    if name in BUILTIN:
        return "", name
    return split_dotted(name, "range policy", ", ".join(sorted(BUILTIN)), PolicyError)


def split_dotted(name: str, kind: str, known: str, error: type[Exception]
                 ) -> tuple[str, str]:
    """The (module, function) of a dotted path ``package.module:function`` of a ``kind``
    (range or send policy), checked for its form only; ``error`` names what is wrong."""
    module_name, colon, attr = name.partition(":")
    if not colon:
        raise error(f"unknown {kind} {name!r} (built-in: {known}; or package.module:function)")
    if not (all(part.isidentifier() for part in module_name.split(".")) and attr.isidentifier()):
        raise error(f"{kind} {name!r}: expected package.module:function")
    return module_name, attr


def import_dotted(name: str, module_name: str, attr: str, kind: str, error: type[Exception],
                  root: Path | None = None) -> Any:
    """The attribute ``attr`` of ``module_name`` (None if it has none), imported from
    ``sys.path`` and, after it, from ``root`` (default ``policy_root()``); a module that
    cannot be imported is an ``error`` naming where it was looked for."""
    where = str(root or policy_root())
    if where not in sys.path:
        sys.path.append(where)
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # not found, or the module itself failed: say which
        raise error(f"{kind} {name!r}: cannot import {module_name!r} (looked in "
                    f"{where} and sys.path): {exc}") from exc
    return getattr(module, attr, None)


def resolve(name: str, root: Path | None = None) -> PolicySpec:
    """A built-in policy's registry entry by name, or a user's policy given as
    ``package.module:function``: a function (array only, no ability), or a ``PolicySpec``
    declaring its abilities (``plans_without_ack``; no row form, no ``lockstep_as``).

    The module is imported from ``sys.path`` and, after it, from ``root`` (default
    ``policy_root()``, the current directory): ``mypolicies:wide`` finds
    ./mypolicies.py without PYTHONPATH, and installed modules are never shadowed by a
    file of the same name in the current directory.
    """
    module_name, attr = check_name(name)
    if not module_name:
        return BUILTIN[name]
    found = import_dotted(name, module_name, attr, "range policy", PolicyError, root)
    spec = found if isinstance(found, PolicySpec) else PolicySpec(name, found, None)
    if spec.row is not None or spec.lockstep_as is not None:
        raise PolicyError(f"range policy {name!r}: a custom PolicySpec declares "
                          "plans_without_ack only (row=None, no lockstep_as)")
    func = spec.array
    if not callable(func):
        raise PolicyError(f"range policy {name!r}: {module_name} has no function {attr!r}")
    if inspect.isclass(func) or inspect.isbuiltin(func) or not _takes_one(func):
        raise PolicyError(f"range policy {name!r}: not a function of one PlanInput "
                          "(policy(plan) -> ranges)")
    return replace(spec, name=name)


def _takes_one(func: Callable[..., object]) -> bool:
    try:
        inspect.signature(func).bind(None)
    except (TypeError, ValueError):
        return False
    return True
