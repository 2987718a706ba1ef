"""Scenarios built or changed in Python are validated like TOML ones, with the same words."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rangeswarm.model.schedules import At, Every, Random
from rangeswarm.spec.scenario import (
    PAPER,
    AgentSpec,
    Allow,
    Crash,
    Energy,
    Faults,
    Scenario,
    ScenarioError,
    load,
    parse,
    to_toml,
)


def paper_dict() -> dict[str, Any]:
    return tomllib.loads(to_toml(PAPER))


def _agent(i: int, **changes: Any) -> Scenario:
    agents = list(PAPER.agents)
    agents[i] = replace(agents[i], **changes)
    return replace(PAPER, agents=tuple(agents))


# (the TOML edit, the same change made in Python): both must fail with one message
SAME = [
    (lambda d: d.update(T=5.0), lambda: replace(load("paper"), T=5.0)),
    (lambda d: d.update(T=0.25), lambda: replace(PAPER, T=0.25)),
    (lambda d: d.update(gamma=-1.0), lambda: replace(PAPER, gamma=-1.0)),
    (lambda d: d.update(steps=0), lambda: replace(PAPER, steps=0)),
    (lambda d: d.update(steps=2.5), lambda: replace(PAPER, steps=2.5)),
    (lambda d: d.update(seed=-3), lambda: replace(PAPER, seed=-3)),
    (lambda d: d.update(tolerance=0.0), lambda: replace(PAPER, tolerance=0.0)),
    (lambda d: d["policy"].update(range="nope"), lambda: PAPER.with_policy("nope")),
    (lambda d: d["energy"].update(alpha=5.0),
     lambda: replace(PAPER, energy=Energy(alpha=5.0))),
    (lambda d: d["agents"][2].update(range=-1.0), lambda: _agent(2, range=-1.0)),
    (lambda d: d["agents"][1].update(drift=0.7), lambda: _agent(1, drift=0.7)),
    (lambda d: d["agents"][2].update(phase=1.0), lambda: _agent(2, phase=1.0)),
    (lambda d: d["agents"][0].update(phase=-0.1), lambda: _agent(0, phase=-0.1)),
    (lambda d: d["agents"][3].update(position=[50.0, 50.0]),
     lambda: _agent(3, position=(50.0, 50.0))),
    (lambda d: d.update(faults={"loss": 1.0}), lambda: replace(PAPER, faults=Faults(loss=1.0))),
    (lambda d: d.update(faults={"crash": [{"agent": 9, "step": 3}]}),
     lambda: replace(PAPER, faults=Faults(crashes=(Crash(9, 3),)))),
    (lambda d: d.update(faults={"crash": [{"agent": 0, "step": 3, "restart": 999}]}),
     lambda: replace(PAPER, faults=Faults(crashes=(Crash(0, 3, 999),)))),
    (lambda d: d.update(faults={"channel_restart": [{"step": 400}]}),
     lambda: replace(PAPER, faults=Faults(channel_restarts=(400,)))),
]


@pytest.mark.parametrize(("edit", "build"), SAME)
def test_python_and_toml_fail_alike(edit: Callable[[dict[str, Any]], None],
                                    build: Callable[[], Scenario]) -> None:
    data = paper_dict()
    edit(data)
    with pytest.raises(ScenarioError) as from_toml:
        parse(data)
    with pytest.raises(ScenarioError) as from_python:
        build()
    # the same words; a value built alone (AgentSpec, Faults) does not know where it
    # will sit, so the TOML key may have a prefix (agents[2]., faults.)
    assert str(from_toml.value).endswith(str(from_python.value))


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: AgentSpec((1.0, 2.0), 0.0), r"^range: must be > 0"),
        (lambda: AgentSpec((1.0,), 1.0), r"^position: must be \[x, y\]"),  # type: ignore[arg-type]
        (lambda: AgentSpec((1.0, float("nan")), 1.0), r"^position\[1\]: must be finite"),
        (lambda: AgentSpec((1.0, 2.0), 1.0, send="every"), r"^send: must be a schedule"),  # type: ignore[arg-type]
        (lambda: Every(0), r"^every: must be >= 1"),
        (lambda: Random(3, 2), r"^random: need a <= b"),
        (lambda: At((2, 2)), r"strictly increasing"),
        (lambda: Energy(epsilon="1"), r"^epsilon: must be a number"),  # type: ignore[arg-type]
        (lambda: Allow(any_alpha=1), r"^any_alpha: must be true or false"),  # type: ignore[arg-type]
        (lambda: Faults(crashes=(Crash(0, 5), Crash(0, 7))), r"^crash: crashes of agent 0"),
        (lambda: Crash(0, 5, 5), r"^restart: must be >= 6"),
        (lambda: replace(PAPER, agents=()), r"^agents: must be a non-empty"),
        (lambda: replace(PAPER, agents=(1, 2)), r"^agents\[0\]: must be an AgentSpec"),
        (lambda: replace(PAPER, T=True), r"^T: must be a number"),
        (lambda: replace(PAPER, energy=None), r"^energy: must be a Energy"),
        (lambda: replace(PAPER, policy="mod ule:f"), r"^policy\.range: .*package\.module"),
    ],
)
def test_python_built_values_name_the_field(build: Callable[[], object], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        build()


def test_numpy_values_and_lists_become_canonical() -> None:
    s = replace(PAPER, steps=np.int64(12), T=np.float32(0.125),
                agents=[AgentSpec(np.array([2.0, 2.0]), np.float64(3.5)),  # type: ignore[arg-type]
                        *PAPER.agents[1:]])
    assert type(s.steps) is int and s.steps == 12
    assert type(s.T) is float and s.T == 0.125
    assert isinstance(s.agents, tuple) and s.agents[0].position == (2.0, 2.0)
    assert hash(s) == hash(replace(s))  # hashable: nothing mutable inside
    assert parse(tomllib.loads(to_toml(s))) == s


def test_allow_overrides_work_in_python_too() -> None:
    s = replace(PAPER, energy=Energy(alpha=5.0), allow=Allow(any_alpha=True))
    assert s.energy.alpha == 5.0
    far = (*PAPER.agents[:3], replace(PAPER.agents[3], position=(50.0, 50.0)))
    assert replace(PAPER, agents=far, allow=Allow(no_spanning_tree=True)).n == 4


def test_a_dotted_policy_is_not_imported_by_the_scenario() -> None:
    # checked for its form only; importing is the engines' job (policies.resolve)
    s = PAPER.with_policy("no_such_module_anywhere:policy")
    assert parse(tomllib.loads(to_toml(s))) == s


def test_parse_imports_the_policy_only_when_asked() -> None:
    data = tomllib.loads(to_toml(PAPER.with_policy("no_such_module_anywhere:policy")))
    assert parse(data).policy == "no_such_module_anywhere:policy"
    with pytest.raises(ScenarioError, match=r"^policy\.range: range policy .* cannot import"):
        parse(data, import_policy=True)
    assert parse(tomllib.loads(to_toml(PAPER)), import_policy=True) == PAPER


def test_phases_round_trip_through_toml() -> None:
    phased = replace(PAPER, agents=tuple(replace(a, phase=i / 4) for i, a in
                                         enumerate(PAPER.agents)))
    assert parse(tomllib.loads(to_toml(phased))) == phased
    assert "phase" not in to_toml(PAPER)  # the default (0) is not written
