"""Range policies (DESIGN §2.5): how an agent plans the range of its next transmission.

A policy is a pure function ``policy(plan: PlanInput) -> ranges`` vectorized over rows:
each row is one agent that has just transmitted and knows only its own acks, its own
control and its own schedule. It returns one non-negative finite range per row. The
simulator calls it with every transmitting agent of every scenario at once, an agent
process with its single row; both get the same numbers.

Built-in names: ``fixed``, ``lemma``, ``alg1`` (the paper's) and ``safe`` (ours, provably
lossless under every send schedule; proof in docs/policies.md). A scenario may also name its
own policy as a dotted path ``package.module:function``.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rangeswarm.laws import BoolArray, FloatArray, IntArray, norm2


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
    """Lemma 4.3/4.4 of the paper: max acked distance + delta (||u_i|| + gamma) T."""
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


SAFE_SLACK = 1e-10  # relative rounding allowance of ``safe`` (docs/policies.md, section 4.1)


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


BUILTIN: dict[str, Policy] = {"fixed": fixed, "lemma": lemma, "alg1": alg1, "safe": safe}


class PolicyError(ValueError):
    """A policy name that cannot be resolved, or a policy that returned bad ranges."""


def resolve(name: str) -> Policy:
    """A built-in policy by name, or a user function given as ``package.module:function``."""
    if name in BUILTIN:
        return BUILTIN[name]
    module_name, attr = check_name(name)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PolicyError(f"range policy {name!r}: cannot import {module_name!r}: {exc}") from exc
    func = getattr(module, attr, None)
    if not callable(func):
        raise PolicyError(f"range policy {name!r}: {module_name} has no function {attr!r}")
    if inspect.isclass(func) or inspect.isbuiltin(func) or not _takes_one(func):
        raise PolicyError(f"range policy {name!r}: not a function of one PlanInput "
                          "(policy(plan) -> ranges)")
    return func  # type: ignore[no-any-return]


def check_name(name: str) -> tuple[str, str]:
    """The (module, function) of a dotted policy path ``package.module:function``, checked
    for its form only: nothing is imported (a scenario that is only shown or reviewed never
    runs its policy's code). Built-in names give ("", name)."""
    if name in BUILTIN:
        return "", name
    module_name, colon, attr = name.partition(":")
    parts = module_name.split(".")
    if not colon or not attr.isidentifier() or not all(p.isidentifier() for p in parts):
        known = ", ".join(sorted(BUILTIN))
        raise PolicyError(
            f"unknown range policy {name!r} (built-in: {known}; or package.module:function)"
        )
    return module_name, attr


def _takes_one(func: Callable[..., object]) -> bool:
    try:
        inspect.signature(func).bind(None)
    except (TypeError, ValueError):
        return False
    return True


def plan_ranges(policy: Policy, plan: PlanInput, name: str = "policy") -> FloatArray:
    """Call a policy and check its answer: one finite, non-negative range per row."""
    try:
        out = np.asarray(policy(plan), dtype=np.float64)
    except Exception as exc:  # a user's policy: its failure is told in one line
        raise PolicyError(f"range policy {name!r} failed: {type(exc).__name__}: {exc}") \
            from exc
    rows = plan.reached.shape[0]
    if out.shape != (rows,):
        raise PolicyError(f"range policy {name!r} returned shape {out.shape}, expected ({rows},)")
    if not (np.isfinite(out).all() and (out >= 0.0).all()):
        raise PolicyError(f"range policy {name!r} returned a negative or non-finite range")
    return out
