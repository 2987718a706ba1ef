"""The committed reproducers: each replays its documented first lost edge exactly, through
the simulator and through ``swarm simulate``; ``safe`` keeps every edge on all of them."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import load
from rangeswarm.study.audit import Edge, first_lost_edge

HERE = Path(__file__).parent / "reproducers"
FILES = sorted(HERE.glob("*.toml"))
HEADER = re.compile(r"^# first lost edge: step (\d+), sender (\d+), receiver (\d+)", re.M)


def documented(path: Path) -> Edge:
    match = HEADER.search(path.read_text())
    assert match, f"{path.name}: no 'first lost edge' line"
    return Edge(*(int(g) for g in match.groups()))


def test_reproducers_exist_for_both_paper_policies() -> None:
    policies = {load(p).policy for p in FILES}
    assert {"lemma", "alg1"} <= policies


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_replay_loses_the_documented_first_edge(path: Path) -> None:
    assert first_lost_edge(simulate(load(path))) == documented(path)


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_swarm_simulate_replays_it(path: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    capsys.readouterr()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["lost_edges"] >= 1
    assert first_lost_edge(load_run(tmp_path / "run")) == documented(path)


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_safe_keeps_every_edge_of_the_reproducers(path: Path) -> None:
    assert simulate(load(path).with_policy("safe")).lost.sum() == 0
