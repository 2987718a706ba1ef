"""Scenario loading and validation: every error names its key."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from rangeswarm.spec.scenario import PAPER, ScenarioError, load, parse, to_toml
from rangeswarm.study.generate import random_scenario


def paper_dict() -> dict[str, Any]:
    return tomllib.loads(to_toml(PAPER))


def test_builtin_paper_matches_section_v() -> None:
    s = load("paper")
    assert [a.position for a in s.agents] == [(2.0, 2.0), (1.4, 3.2), (3.7, 5.2), (4.5, 4.3)]
    assert [a.range for a in s.agents] == [3.5, 2.5, 1.5, 1.4]
    assert s.T == 0.1 and s.energy.epsilon == 1.0 and s.energy.alpha == 2.0
    assert s.names() == ["1", "2", "3", "4"]


def test_toml_round_trip(tmp_path: Path) -> None:
    for s in (PAPER, random_scenario(7, seed=3, schedule="random:2-5"),
              random_scenario(5, seed=4, schedule="at:1-4"),
              random_scenario(5, seed=5, schedule="periodic:1-3")):
        path = tmp_path / "s.toml"
        path.write_text(to_toml(s))
        assert load(path) == s


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(colour="red"), r"^colour: unknown key"),
        (lambda d: d["energy"].update(beta=1), r"^energy\.beta: unknown key"),
        (lambda d: d["agents"][1].update(speed=1), r"^agents\[1\]\.speed: unknown key"),
        (lambda d: d.update(steps="many"), r"^steps: must be an integer"),
        (lambda d: d.update(steps=0), r"^steps: must be >= 1"),
        (lambda d: d.update(T=0.25), r"^T: the paper requires T < 1/N"),
        (lambda d: d.update(T=-1.0), r"^T: must be > 0"),
        (lambda d: d.update(gamma=True), r"^gamma: must be a number"),
        (lambda d: d["agents"][2].update(range=0.0), r"^agents\[2\]\.range: must be > 0"),
        (lambda d: d["agents"][0].update(position=[1.0]), r"^agents\[0\]\.position: must be"),
        (lambda d: d["agents"][0].pop("range"), r"^agents\[0\]\.range: missing"),
        (lambda d: d["energy"].update(alpha=5.0), r"^energy\.alpha: must lie in \[2, 4\]"),
        (lambda d: d["agents"][3].update(position=[50.0, 50.0]), r"^agents: the initial graph"),
        (lambda d: d["policy"].update(range="nope"), r"^policy\.range: unknown range policy"),
        (lambda d: d["agents"][0].update(send={"every": 0}), r"^agents\[0\]\.send\.every: must"),
        (lambda d: d["agents"][0].update(send={"at": [3, 2]}), r"strictly increasing"),
        (lambda d: d["agents"][0].update(send={"random": [4, 2]}), r"need a <= b"),
        (lambda d: d["agents"][0].update(send={"every": 1, "at": [1]}), r"exactly one of"),
        (lambda d: d.update(agents=[]), r"^agents: must be a non-empty"),
        (lambda d: d.pop("T"), r"^T: missing"),
    ],
)
def test_invalid_scenarios_name_the_key(edit: Any, message: str) -> None:
    data = paper_dict()
    edit(data)
    with pytest.raises(ScenarioError, match=message):
        parse(data)


def test_overrides_allow_alpha_and_disconnected_graph() -> None:
    data = paper_dict()
    data["energy"]["alpha"] = 5.0
    data["agents"][3]["position"] = [50.0, 50.0]
    data["allow"] = {"any_alpha": True, "no_spanning_tree": True}
    s = parse(data)
    assert s.energy.alpha == 5.0 and s.allow.no_spanning_tree


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = = 3")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(bad)


@pytest.mark.parametrize("kind", ["sync", "periodic:1-4", "random:2-6", "at:1-3", "bursty:2-8"])
@pytest.mark.parametrize("seed", range(4))
def test_generated_scenarios_are_valid(kind: str, seed: int) -> None:
    s = random_scenario(12, seed=seed, schedule=kind, steps=50)
    assert parse(tomllib.loads(to_toml(s))) == s  # parse() validates the spanning tree
