"""The emulator across network namespaces: the channel (router) in one namespace, the agents
spread over two others, talking over veths and a bridge; the trace equals the reference
simulator's (docs/semantics.md §10: 1e-9 on every float array, exact on the others).

Uses the deployment contract of docs/deploy.md:
``python -m rangeswarm.channel --scenario FILE --listen EP --out DIR`` and
``python -m rangeswarm.agents --connect EP --scenario FILE --id N``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("channel") is None or importlib.util.find_spec("agents") is None:
    pytest.skip("channel package not available", allow_module_level=True)

from netns import Network

from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import load_run
from rangeswarm.spec.scenario import PAPER, Scenario, to_toml
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180), pytest.mark.system("netns")]

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "paper-alg1": replace(PAPER, steps=60),
    "random-intermittent": random_scenario(6, seed=21, schedule="random:1-4", steps=60),
}


def environment() -> dict[str, str]:
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), path) if p)}


@pytest.mark.parametrize("name", sorted(CASES))
def test_emulator_across_namespaces_matches_simulator(name: str, tmp_path: Path) -> None:
    scenario: Scenario = CASES[name]
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(scenario))
    out = tmp_path / "run"
    env = environment()
    with Network(hosts=3) as net:
        endpoint = f"tcp/{net.address(0)}:7447"
        channel = net.popen(0, [sys.executable, "-m", "rangeswarm.channel", "--scenario", str(path),
                                "--listen", endpoint, "--out", str(out)], cwd=ROOT, env=env)
        agents = [
            net.popen(1 + i % 2, [sys.executable, "-m", "rangeswarm.agents", "--connect", endpoint,
                                  "--scenario", str(path), "--id", str(i)], cwd=ROOT, env=env)
            for i in range(scenario.n)
        ]
        assert channel.wait(timeout=150) == 0
        assert all(a.wait(timeout=30) == 0 for a in agents)
    emulated, reference = load_run(out), simulate(scenario)
    for field in ("positions", "controls", "ranges", "energy"):
        np.testing.assert_allclose(getattr(emulated, field), getattr(reference, field),
                                   rtol=0, atol=1e-9, equal_nan=True, err_msg=field)
    for field in ("sent", "delivered", "lost"):
        np.testing.assert_array_equal(getattr(emulated, field), getattr(reference, field),
                                      err_msg=field)
