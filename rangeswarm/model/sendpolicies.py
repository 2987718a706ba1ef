"""Send policies (docs/semantics.md §5, docs/policies.md section 9): when an agent transmits.

A send policy is a pure function ``send(x: SendInput) -> gaps`` vectorized over rows: each
row is one agent that is about to transmit at step k and knows only its own state then
(before the step-k deliveries). It returns one integer gap in [1, max_gap] per row; the
agent's next transmission is at ``k + gap``, which the step-k message carries as its
``next_k`` (so the range policy's ``delta`` is the real gap, as the proof of ``safe``
needs). The simulator calls it with every transmitting agent of every scenario at once,
an agent process with its single row (the numpy form), or the row form on plain floats;
all give the same numbers.

``BUILTIN`` is the registry (``SendSpec``: array form, row form). The scenario key
``[policy] send`` names one, or ``package.module:function`` (array form only); absent or
``"schedule"``, the agents transmit by their own ``send`` tables (``rangeswarm.model
.schedules``). With a send policy, the agent's own table gives its first transmission only.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.model.policies import import_dotted, split_dotted
from rangeswarm.model.scalar import Vec

SCHEDULE = "schedule"  # the name of "no send policy: the agents' own send tables"
MAX_GAP = 10  # default of the scenario's [policy] max_gap

# selftriggered's parameter (docs/policies.md, section 9): 1 is the optimum of the energy
# model; 0.5 (measured on stress seed 2, not the reported seed 1) also pays for staleness
SCALE = 0.5


@dataclass(frozen=True)
class SendInput:
    """What an agent knows when it is about to transmit at step k; M rows, N agents.

    step: (M,) int, k. position: (M, 2) its position r_i[k]. control: (M, 2) its last
    control u_i[k-1] (0 at its first step or after a restart). range: (M,) the range it
    transmits with at k. held, held_position, held_age: (M, N) the messages it holds valid
    at k (received before k), their positions and ages in steps. reached, distance:
    (M, N) the latest ack it received (empty if none), ack_age: (M,) int steps since that
    ack's transmission (-1: none yet). T, gamma, alpha: (M,) float (alpha: the energy
    exponent). max_gap: (M,) int, the
    scenario's bound on a gap.
    """

    step: IntArray
    position: FloatArray
    control: FloatArray
    range: FloatArray
    held: BoolArray
    held_position: FloatArray
    held_age: IntArray
    reached: BoolArray
    distance: FloatArray
    ack_age: IntArray
    T: FloatArray
    gamma: FloatArray
    alpha: FloatArray
    max_gap: IntArray


@dataclass(frozen=True, slots=True)
class RowSend:
    """``SendInput`` of one row, sparse, plain numbers: held is sender id -> (x, y, valid
    while step < this, sent at step) of the messages valid at k, in increasing id;
    reached, distance: the latest ack (ids increasing); ack_k: its step (-1: none)."""

    n: int
    k: int
    position: Vec
    control: Vec
    range: float
    held: dict[int, tuple[float, float, int, int]]
    reached: tuple[int, ...] | list[int]
    distance: tuple[float, ...] | list[float]
    ack_k: int
    T: float
    gamma: float
    alpha: float
    max_gap: int


SendPolicy = Callable[[SendInput], IntArray]
RowSendPolicy = Callable[[RowSend], int]


def every_step(x: SendInput) -> IntArray:
    """Gap 1: every agent transmits every step (``sync``, decided by the agent)."""
    return np.ones(x.step.shape, dtype=np.int64)


def _every_step_row(x: RowSend) -> int:
    return 1


def selftriggered(x: SendInput) -> IntArray:
    """The self-triggered gap (docs/policies.md, section 9): SCALE times the gap minimising the
    energy per step ``(b + (2 gap - 1) gamma T)^alpha / gap`` of the ranges ``safe`` plans,
    where b, the distance the next range must cover, is estimated by the farthest receiver
    of the latest ack: ``clip(floor(SCALE (b / (gamma T) - 1) / (2 (alpha - 1))), 1,
    max_gap)``; 1 before any ack."""
    far = np.max(np.where(x.reached, x.distance, 0.0), axis=-1, initial=0.0)
    step = x.gamma * x.T
    best = SCALE * (far / step - 1.0) / (2.0 * (x.alpha - 1.0))
    best = np.where(x.ack_age >= 0, best, 1.0)
    top = x.max_gap.astype(np.float64)
    out: IntArray = np.floor(np.clip(best, 1.0, top)).astype(np.int64)
    return out


def _selftriggered_row(x: RowSend) -> int:
    """``selftriggered`` of one row, bitwise."""
    far = 0.0
    for d in x.distance:
        far = d if d > far or d != d else far
    best = SCALE * (far / (x.gamma * x.T) - 1.0) / (2.0 * (x.alpha - 1.0))
    if x.ack_k < 0:
        best = 1.0
    return math.floor(min(max(best, 1.0), float(x.max_gap)))


class SendPolicyError(ValueError):
    """A send-policy name that cannot be resolved, or one that returned bad gaps."""


@dataclass(frozen=True)
class SendSpec:
    """A send policy as the registry holds it: ``array`` (the definition, over rows) and
    ``row`` (its form on one row of plain numbers, bitwise ``array``; None: array only)."""

    name: str
    array: SendPolicy
    row: RowSendPolicy | None

    def gaps(self, x: SendInput) -> IntArray:
        """The policy's gaps, checked: one integer in [1, max_gap] per row."""
        try:
            raw = np.asarray(self.array(x))
        except Exception as exc:  # a user's policy: its failure is told in one line
            raise self._error(f"failed: {type(exc).__name__}: {exc}") from exc
        rows = x.step.shape[0]
        if raw.shape != (rows,):
            raise self._error(f"returned shape {raw.shape}, expected ({rows},)")
        whole = raw.dtype.kind == "f" and bool(np.all(np.isfinite(raw) & (raw == np.floor(raw))))
        if raw.dtype.kind not in "iu" and not whole:
            raise self._error("returned a non-integer gap")
        out = raw.astype(np.int64)
        if not np.all((out >= 1) & (out <= x.max_gap)):
            raise self._error(_BAD_GAP)
        return out

    def row_gap(self, x: RowSend) -> int:
        """``gaps`` of one row by the row form (which must be set), checked."""
        assert self.row is not None, f"{self.name} has no row form"
        out = self.row(x)
        if not 1 <= out <= x.max_gap:
            raise self._error(_BAD_GAP)
        return out

    def _error(self, what: str) -> SendPolicyError:
        return SendPolicyError(f"send policy {self.name!r} {what}")


_BAD_GAP = "returned a gap outside [1, max_gap]"

BUILTIN: Mapping[str, SendSpec] = MappingProxyType({spec.name: spec for spec in (
    SendSpec("every_step", every_step, _every_step_row),
    SendSpec("selftriggered", selftriggered, _selftriggered_row),
)})
NAMES: tuple[str, ...] = (SCHEDULE, *BUILTIN)  # what a scenario's [policy] send may name


def check_name(name: str) -> tuple[str, str]:
    """The (module, function) of a dotted send-policy path, checked for its form only
    (nothing imported); built-in names and ``schedule`` give ("", name)."""
    if name == SCHEDULE or name in BUILTIN:
        return "", name
    return split_dotted(name, "send policy", ", ".join(NAMES), SendPolicyError)


def resolve(name: str, root: Path | None = None) -> SendSpec | None:
    """The registry entry of a built-in send policy, a user's ``package.module:function``
    (array form), or None for ``schedule`` (the agents' own tables). Looked for as range
    policies are (``policies.resolve``): sys.path, then ``root`` (default the current
    directory or RANGESWARM_POLICY_ROOT)."""
    module_name, attr = check_name(name)
    if not module_name:
        return None if name == SCHEDULE else BUILTIN[name]
    func: Any = import_dotted(name, module_name, attr, "send policy", SendPolicyError, root)
    if not callable(func) or inspect.isclass(func) or inspect.isbuiltin(func):
        raise SendPolicyError(f"send policy {name!r}: {module_name} has no function {attr!r}")
    try:
        inspect.signature(func).bind(None)
    except (TypeError, ValueError):
        raise SendPolicyError(f"send policy {name!r}: not a function of one SendInput "
                              "(send(x) -> gaps)") from None
    return SendSpec(name, func, None)
