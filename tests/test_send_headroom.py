"""examples/send_headroom.py: its model and its pricing of other instants are what
docs/policies.md (sections 9.2 and 9.4) says of them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import rangeswarm as rs
from rangeswarm.study.stress import StressConfig, trial_scenarios

SCRIPT = Path(__file__).resolve().parent.parent / "examples" / "send_headroom.py"


@pytest.fixture(scope="module")
def headroom() -> ModuleType:
    spec = importlib.util.spec_from_file_location("send_headroom", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def every_step(x: float) -> int:
    return 1


def test_the_rule_is_the_built_in_selftriggered(headroom: ModuleType) -> None:
    row = rs.SEND_POLICIES["selftriggered"].row
    assert row is not None
    T, gamma = 0.0625, 1.0
    for x in np.linspace(0.0, 60.0, 481):
        ask = rs.RowSend(2, 5, (0.0, 0.0), (0.0, 0.0), 1.0, {}, [1], [x * gamma * T], 4, T,
                         gamma, 2.0, headroom.MAX_GAP)
        assert headroom.rule()(x) == row(ask), x


@pytest.mark.parametrize("v", [1.0, 1.5, 2.0])
@pytest.mark.parametrize("b0", [8.0, 16.0, 30.0])
def test_model_cheapest_sequence_is_cheapest(headroom: ModuleType, b0: float, v: float
                                             ) -> None:
    cost, first = headroom.model_best(b0, v)
    for rule in (every_step, headroom.rule(0.5), headroom.rule(1.0)):
        assert cost <= headroom.model_cost(b0, v, rule) + 1e-9
    assert 1 <= first <= headroom.MAX_GAP


def test_model_falling_distances_ask_for_shorter_gaps(headroom: ModuleType) -> None:
    """Section 9.2: at the rate of agents approaching at saturation the cheapest first gap
    is about half the fixed-b optimum (b - 1) / 2, and the faster b falls the shorter."""
    for b0 in (12.0, 16.0, 20.0):
        static = (b0 - 1.0) / 2.0
        for v in (1.5, 2.0):
            assert 0.4 * static <= headroom.model_best(b0, v)[1] <= 0.7 * static
        assert headroom.model_best(b0, 1.0)[1] > headroom.model_best(b0, 2.0)[1]


def test_model_refuses_distances_that_never_fall(headroom: ModuleType) -> None:
    for call in (lambda: headroom.model_best(8.0, 0.0),
                 lambda: headroom.model_cost(8.0, -1.0, every_step)):
        with pytest.raises(ValueError, match="v must be > 0"):
            call()


@pytest.fixture(scope="module")
def traces() -> dict[str, list[rs.Trace]]:
    out = {}
    for send in ("every_step", "selftriggered"):
        cfg = StressConfig(agents=8, steps=300, seed=1, trials=3, schedule="sync",
                           policies=("safe",), send=send)
        out[send] = rs.simulate_batch(trial_scenarios(cfg))
    return out


def test_pricing_reproduces_every_step_sends(headroom: ModuleType,
                                             traces: dict[str, list[rs.Trace]]) -> None:
    for trace in traces["every_step"]:
        spent = float(trace.energy.sum())
        assert headroom.replay(trace, every_step) == pytest.approx(spent, rel=0.03)


def test_hindsight_is_the_cheapest_replay(headroom: ModuleType,
                                          traces: dict[str, list[rs.Trace]]) -> None:
    for trace in traces["every_step"] + traces["selftriggered"]:
        best = headroom.replay(trace, None)
        rules = (every_step, headroom.rule(0.5), headroom.rule(1.0))
        costs = [headroom.replay(trace, rule) for rule in rules]
        assert best <= min(costs) + 1e-9
        first = np.sum(trace.scenario.initial_ranges() ** 2)  # every agent's step 0
        assert best >= first


def test_script_prints_both_tables(headroom: ModuleType, capsys: pytest.CaptureFixture[str]
                                   ) -> None:
    headroom.model_table()
    headroom.trials_table(2)
    out = capsys.readouterr().out
    assert out.count("v = ") == 3
    assert "on every_step's trajectories: as run 1.00" in out
    assert "on selftriggered's trajectories" in out and "hindsight" in out
