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


SAFE_SLACK = 1e-10  # relative rounding allowance of ``safe`` (docs/policies.md, section 4)


def safe(plan: PlanInput) -> FloatArray:
    """Ours: the smallest range that a worst-case argument proves keeps every acked receiver,
    under any send schedule and stale held messages (docs/policies.md).

    Per receiver j of this transmission at k, for the next one at k' = k + delta:
    ``b_j + (2 delta - 1) g T`` where ``b_j = ||r_i[k+1] - r_j[k]||`` exactly if j's step-k
    message was heard, else ``dist_j + T ||u_i[k]||``, and g = gamma bounds every agent's
    speed. If the agent heard all N-1 others at k (so everyone transmitted at k and every held
    value is a step-k position), the hull of r[k] contains all future positions: the range is
    also capped by D, the diagonal of r[k]'s bounding box (>= the hull's diameter), and by
    ``max_l ||r_i[k+1] - r_l[k]|| + (delta - 1) g T``, and speeds are bounded by
    g = min(gamma, (N-1) D). An empty ack gives 0. A relative slack SAFE_SLACK covers
    floating-point rounding. Cost O(N) per row.
    """
    n = plan.reached.shape[-1]
    T, gamma, delta = plan.T, plan.gamma, plan.delta
    own_next = plan.position + T[:, None] * plan.control  # r_i[k+1], as the simulator moves it
    nx, ny = own_next[:, 0:1], own_next[:, 1:2]
    # Components (M, N): the positions of r[k] that the agent knows, its own where unheard.
    px = np.where(plan.heard, plan.heard_position[..., 0], plan.position[:, 0:1])
    py = np.where(plan.heard, plan.heard_position[..., 1], plan.position[:, 1:2])
    to_known = np.hypot(nx - px, ny - py)
    b = np.where(plan.heard, to_known, plan.distance + (T * norm2(plan.control))[:, None])
    certified = (np.count_nonzero(plan.heard, axis=-1) == n - 1) & (T * (n - 1) <= 1.0)
    diameter = np.hypot(px.max(axis=-1) - px.min(axis=-1), py.max(axis=-1) - py.min(axis=-1))
    g = np.where(certified, np.minimum(gamma, (n - 1) * diameter), gamma)
    worst = np.max(np.where(plan.reached, b, 0.0), axis=-1) + (2 * delta - 1) * g * T
    triangle = np.where(np.any(plan.reached, axis=-1), worst, 0.0)
    far = np.max(to_known, axis=-1) + (delta - 1) * g * T
    hull = np.where(certified, np.minimum(diameter, far), np.inf)
    scale = 1.0 + np.max(np.abs(plan.position), axis=-1)
    out: FloatArray = np.minimum(triangle, hull) + SAFE_SLACK * scale
    return out


BUILTIN: dict[str, Policy] = {"fixed": fixed, "lemma": lemma, "alg1": alg1, "safe": safe}


class PolicyError(ValueError):
    """A policy name that cannot be resolved, or a policy that returned bad ranges."""


def resolve(name: str) -> Policy:
    """A built-in policy by name, or a user function given as ``package.module:function``."""
    if name in BUILTIN:
        return BUILTIN[name]
    if ":" not in name:
        known = ", ".join(sorted(BUILTIN))
        raise PolicyError(
            f"unknown range policy {name!r} (built-in: {known}; or package.module:function)"
        )
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PolicyError(f"range policy {name!r}: cannot import {module_name!r}: {exc}") from exc
    func = getattr(module, attr, None)
    if not callable(func):
        raise PolicyError(f"range policy {name!r}: {module_name} has no function {attr!r}")
    return func  # type: ignore[no-any-return]


def plan_ranges(policy: Policy, plan: PlanInput, name: str = "policy") -> FloatArray:
    """Call a policy and check its answer: one finite, non-negative range per row."""
    out = np.asarray(policy(plan), dtype=np.float64)
    rows = plan.reached.shape[0]
    if out.shape != (rows,):
        raise PolicyError(f"range policy {name!r} returned shape {out.shape}, expected ({rows},)")
    if not (np.isfinite(out).all() and (out >= 0.0).all()):
        raise PolicyError(f"range policy {name!r} returned a negative or non-finite range")
    return out
