"""Unit tests of the range policies and their interface."""

from __future__ import annotations

import numpy as np
import pytest

from rangeswarm.model.policies import (
    PlanInput,
    PolicyError,
    alg1,
    fixed,
    lemma,
    plan_ranges,
    resolve,
)


def plan(reached: list[bool], distance: list[float], u: tuple[float, float] = (0.3, 0.4),
         delta: int = 1) -> PlanInput:
    n = len(reached)
    return PlanInput(
        reached=np.array([reached]), distance=np.array([distance]),
        control=np.array([u]), delta=np.array([delta]), range=np.array([9.0]),
        initial_range=np.array([3.5]), T=np.array([0.1]), gamma=np.array([1.0]),
        position=np.zeros((1, 2)), heard=np.zeros((1, n), dtype=bool),
        heard_position=np.zeros((1, n, 2)), held=np.zeros((1, n), dtype=bool),
        held_position=np.zeros((1, n, 2)), held_age=np.zeros((1, n), dtype=np.int64),
    )


def test_fixed_returns_initial_range() -> None:
    assert fixed(plan([False, True, True], [0.0, 1.0, 2.0]))[0] == 3.5


def test_lemma_adds_motion_margin_times_delta() -> None:
    p = plan([False, True, False], [0.0, 1.0, 0.0], delta=3)
    assert lemma(p)[0] == pytest.approx(1.0 + 3 * (0.5 + 1.0) * 0.1)


def test_lemma_with_no_receiver_is_margin_only() -> None:
    assert lemma(plan([False, False], [0.0, 0.0]))[0] == pytest.approx(0.15)


def test_alg1_doubles_when_all_reached_else_lemma() -> None:
    everyone = plan([False, True, True], [0.0, 1.0, 2.0])
    assert alg1(everyone)[0] == 4.0
    some = plan([False, True, False], [0.0, 1.0, 0.0])
    assert alg1(some)[0] == pytest.approx(lemma(some)[0])


def test_resolve_builtin_and_dotted_path() -> None:
    assert resolve("lemma") is lemma
    assert resolve("rangeswarm.model.policies:alg1") is alg1


@pytest.mark.parametrize("name", ["nonsense", "no.such.module:f", "rangeswarm.model.policies:nope"])
def test_resolve_errors_name_the_policy(name: str) -> None:
    with pytest.raises(PolicyError, match="range policy"):
        resolve(name)


def test_plan_ranges_rejects_bad_output() -> None:
    p = plan([False, True], [0.0, 1.0])
    with pytest.raises(PolicyError, match="negative or non-finite"):
        plan_ranges(lambda _: np.array([-1.0]), p, "neg")
    with pytest.raises(PolicyError, match="shape"):
        plan_ranges(lambda _: np.array([1.0, 2.0]), p, "wide")
