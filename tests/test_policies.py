"""Unit tests of the range policies, their interface and their registry."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from rangeswarm.model.policies import (
    BUILTIN,
    COMPARED,
    PlanInput,
    PolicyError,
    PolicySpec,
    alg1,
    fixed,
    lemma,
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
    assert resolve("lemma") is BUILTIN["lemma"] and resolve("lemma").array is lemma
    custom = resolve("rangeswarm.model.policies:alg1")
    assert custom == PolicySpec("rangeswarm.model.policies:alg1", alg1, None)
    assert not custom.plans_without_ack


def test_a_custom_policy_declares_its_abilities_with_a_spec(tmp_path: Path) -> None:
    """A module names a PolicySpec instead of a function: its plans_without_ack is kept (no
    function attribute is read), a row form or lockstep_as is refused."""
    (tmp_path / "declared_policies.py").write_text(
        "from rangeswarm.model.policies import PolicySpec, lemma\n"
        "def wide(plan):\n    return lemma(plan) * 2\n"
        "wide.plans_without_ack = True  # an attribute: not read\n"
        "WIDE = PolicySpec('wide', wide, None, plans_without_ack=True)\n"
        "ROWED = PolicySpec('rowed', wide, lambda row: 1.0)\n")
    try:
        spec = resolve("declared_policies:WIDE", tmp_path)
        assert spec.name == "declared_policies:WIDE" and spec.plans_without_ack
        assert spec.row is None and spec.array.__name__ == "wide"
        assert not resolve("declared_policies:wide", tmp_path).plans_without_ack
        with pytest.raises(PolicyError, match="plans_without_ack only"):
            resolve("declared_policies:ROWED", tmp_path)
    finally:
        sys.modules.pop("declared_policies", None)


ROOT = Path(__file__).resolve().parent.parent


def test_stress_compares_every_builtin_but_the_lockstep_twins() -> None:
    assert COMPARED == ("fixed", "lemma", "alg1", "safe")  # the paper's three and ours
    assert set(COMPARED) | {n for n, s in BUILTIN.items() if s.lockstep_as} == set(BUILTIN)
    assert f"| names | {','.join(COMPARED)} |" in (ROOT / "docs/stress.md").read_text()


@pytest.mark.parametrize(("doc", "header"), [("docs/policies.md", "range planned at k"),
                                             ("docs/semantics.md", "range planned at k"),
                                             ("README.md", "| next range |")])
def test_the_docs_policy_tables_list_the_registry(doc: str, header: str) -> None:
    """Each page's table of built-ins has one row per registry entry, in its order; the
    scenario table's ``[policy] range`` row names them all."""
    text = (ROOT / doc).read_text()
    table = re.search(rf"^\|[^\n]*{re.escape(header)}.*?\n\|[-| ]+\n((?:\|.*\n)+)", text,
                      flags=re.M)
    assert table is not None, doc
    assert re.findall(r"^\| `(\w+)`", table.group(1), flags=re.M) == list(BUILTIN), doc
    field = re.search(r"^\| `\[policy\] range` \|.*$", text, flags=re.M)
    if field is not None:
        assert re.findall(r"`(\w+)`", field.group(0)) == list(BUILTIN), doc


@pytest.mark.parametrize("name", ["nonsense", "no.such.module:f", "rangeswarm.model.policies:nope"])
def test_resolve_errors_name_the_policy(name: str) -> None:
    with pytest.raises(PolicyError, match="range policy"):
        resolve(name)


def test_ranges_rejects_bad_output() -> None:
    p = plan([False, True], [0.0, 1.0])
    with pytest.raises(PolicyError, match="'neg' returned a negative or non-finite"):
        PolicySpec("neg", lambda _: np.array([-1.0]), None).ranges(p)
    with pytest.raises(PolicyError, match="shape"):
        PolicySpec("wide", lambda _: np.array([1.0, 2.0]), None).ranges(p)
