"""Range policies (DESIGN §2.5): how an agent plans the range of its next transmission.

A policy is a pure function ``policy(plan: PlanInput) -> ranges`` vectorized over rows:
each row is one agent that has just transmitted and knows only its own acks, its own
control and its own schedule. It returns one non-negative finite range per row. The
simulator calls it with every transmitting agent of every scenario at once, an agent
process with its single row; both get the same numbers.

Built-in names: ``fixed``, ``lemma``, ``alg1``. A scenario may also name its own policy as a
dotted path ``package.module:function``.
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
        out: FloatArray = np.max(np.where(self.reached, self.distance, 0.0), axis=-1)
        return out

    @property
    def reached_all(self) -> BoolArray:
        """Whether each row's transmission reached all N-1 other agents."""
        out: BoolArray = np.sum(self.reached, axis=-1) == self.reached.shape[-1] - 1
        return out


Policy = Callable[[PlanInput], FloatArray]


def fixed(plan: PlanInput) -> FloatArray:
    """The paper's baseline: always the initial range d_i[0]."""
    return plan.initial_range.copy()


def lemma(plan: PlanInput) -> FloatArray:
    """Lemma 4.3/4.4 of the paper: max acked distance + delta (||u_i|| + gamma) T."""
    return plan.farthest + plan.delta * (norm2(plan.control) + plan.gamma) * plan.T


def alg1(plan: PlanInput) -> FloatArray:
    """Algorithm 1: twice the max acked distance when everyone was reached, else ``lemma``.

    Line 4 of the printed algorithm reads ``+ ||u_i[k]|| + T gamma``; we use the Lemma's
    dimensionally consistent ``(||u_i[k]|| + gamma) T`` (times delta when intermittent).
    """
    return np.where(plan.reached_all, 2.0 * plan.farthest, lemma(plan))


BUILTIN: dict[str, Policy] = {"fixed": fixed, "lemma": lemma, "alg1": alg1}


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
    if not np.all(np.isfinite(out)) or np.any(out < 0.0):
        raise PolicyError(f"range policy {name!r} returned a negative or non-finite range")
    return out
