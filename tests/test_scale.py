"""Scale-out: the channel's sparse per-step work equals the dense laws bitwise, and agents
packed several per process still reproduce the simulator."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from emu_helpers import assert_traces_equal

from rangeswarm.channel import emulate
from rangeswarm.channel.emulator import free_port
from rangeswarm.engine.sim import simulate
from rangeswarm.engine.world import World
from rangeswarm.model.laws import (
    consensus_control,
    delivery,
    has_spanning_tree,
    pairwise_distances,
    spread,
)
from rangeswarm.runs.trace import load_run, spreads
from rangeswarm.spec.scenario import Faults, Scenario, to_toml
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.messages import encode_deliveries


@pytest.mark.parametrize("seed", range(4))
def test_world_steps_equal_the_dense_laws(seed: int) -> None:
    """heard, lost and the encoded deliveries of the sparse World equal the N x N laws."""
    n = 150
    s = random_scenario(n, seed=seed, schedule="random:1-3", steps=10)
    world = World(s)
    rng = np.random.default_rng(seed)
    last = np.zeros((n, n), dtype=np.bool_)
    for k in range(8):
        sent = rng.random(n) < 0.7
        ranges = s.initial_ranges() * rng.uniform(0.3, 2.0, n)
        ranges[rng.random(n) < 0.05] = 0.0  # some transmissions reach nobody
        nxt = np.full(n, k + 1, dtype=np.int64)
        dist = pairwise_distances(world.positions)
        heard = delivery(dist, np.where(sent, ranges, 0.0), sent)
        air = world.transmit(sent, ranges, nxt)
        np.testing.assert_array_equal(air.heard, heard)
        assert air.pairs.distance.tobytes() == dist[heard].tobytes()
        lost = np.sum(last & ~heard, axis=-1) * sent
        np.testing.assert_array_equal(air.lost, lost)
        np.copyto(last, heard, where=sent[:, None])
        assert air.wire() == encode_deliveries(k, heard, air.positions, nxt, sent, dist)
        assert air.wire()[7] == air.delivery_for(7).to_wire()
        world.advance(rng.normal(scale=0.5, size=(n, 2)))
    assert np.any(lost > 0), "the test should exercise lost edges"


SCENARIO = random_scenario(7, seed=31, schedule="random:1-3", steps=40)


@pytest.mark.integration
@pytest.mark.timeout(120)
@pytest.mark.parametrize("per_process", [1, 3, 7])
def test_packed_agents_reproduce_the_simulator(per_process: int, tmp_path: Path) -> None:
    trace = emulate(SCENARIO, tmp_path / "run", agents_per_process=per_process)
    assert_traces_equal(trace, simulate(SCENARIO))
    logs = sorted(p.name for p in (tmp_path / "run" / "logs").iterdir())
    assert len(logs) == -(-SCENARIO.n // per_process)  # ceil(N / M) agent processes


UNEVEN = random_scenario(11, seed=5, schedule="random:1-4", policy="safe", steps=30)
LOSSY = replace(random_scenario(7, seed=4, schedule="random:1-3", policy="lemma", steps=40),
                faults=Faults(loss=0.3))


@pytest.mark.integration
@pytest.mark.timeout(120)
@pytest.mark.parametrize(("scenario", "per_process", "bundle", "taken"), [
    (UNEVEN, 4, True, {"bundle": 3 * 31}),  # blocks 0-3, 4-7, 8-10
    (UNEVEN, 4, False, {"report": 11 * 31}),  # packed, one message per agent
    (LOSSY, 3, True, {"bundle": 2 * 41, "report": 41}),  # 0-2, 3-5 bundled; 6 alone
], ids=["uneven", "uneven-no-bundle", "lossy-mixed"])
def test_bundled_wire_reproduces_the_simulator(scenario: Scenario, per_process: int,
                                               bundle: bool, taken: dict[str, int],
                                               tmp_path: Path) -> None:
    """Bundles with an uneven last block, random schedules and seeded loss: the trace is
    the simulator's, and summary.json shows which wire carried the reports."""
    trace = emulate(scenario, tmp_path / "run", agents_per_process=per_process,
                    bundle=bundle)
    assert_traces_equal(trace, simulate(scenario))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["taken"] == taken
    assert summary["malformed_reports"] == 0
    if scenario.faults.loss:
        assert trace.dropped.sum() > 0


def spanning_tree_by_matrix_powers(adjacency: np.ndarray) -> bool:
    """The previous definition of laws.has_spanning_tree (transitive closure by squaring)."""
    n = adjacency.shape[0]
    reach = adjacency | np.eye(n, dtype=np.bool_)
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))))):
        reach = reach | ((reach.astype(np.int64) @ reach.astype(np.int64)) > 0)
    return bool(np.any(np.all(reach, axis=1)))


@pytest.mark.parametrize("seed", range(40))
def test_spanning_tree_search_equals_the_closure(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    adjacency = rng.random((n, n)) < rng.uniform(0.0, 0.25)
    assert has_spanning_tree(adjacency) is spanning_tree_by_matrix_powers(adjacency)


@pytest.mark.parametrize("seed", range(20))
def test_consensus_on_held_messages_only_is_bitwise_the_full_width_law(seed: int) -> None:
    """What AgentState computes (held messages only) equals the law over all N columns,
    including coincident agents (exact zeros) and saturation."""
    rng = np.random.default_rng(seed)
    n = 60
    held = np.round(rng.normal(size=(1, n, 2)), 1)  # many coincident values
    valid = rng.random((1, n)) < rng.uniform(0.0, 0.5)
    own = held[:, int(rng.integers(n))].copy()
    gamma = np.array([rng.choice([0.1, 1.0, 100.0])])
    ids = np.flatnonzero(valid[0])
    full = consensus_control(own, held, valid, gamma)
    compact = consensus_control(own, held[:, ids], np.ones((1, ids.size), dtype=np.bool_),
                                gamma)
    assert full.tobytes() == compact.tobytes()


def test_spreads_in_chunks_equal_the_batched_law() -> None:
    positions = np.random.default_rng(0).normal(size=(23, 9, 2))
    assert spreads(positions, budget=3 * 81).tobytes() == spread(positions).tobytes()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_packed_external_agents_serve_the_channel(tmp_path: Path) -> None:
    """docs/deploy.md with packing: ``python -m rangeswarm.channel`` and two
    ``python -m rangeswarm.agents`` with several ids each (ids 0 2 4 and 1 3 5 6: any
    split of 0..N-1 works)."""
    path = tmp_path / "scenario.toml"
    path.write_text(to_toml(SCENARIO))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ch = subprocess.Popen([sys.executable, "-m", "rangeswarm.channel", "--scenario", str(path),
                           "--listen", endpoint, "--out", str(tmp_path / "run"), "--quiet"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    agents = [subprocess.Popen([sys.executable, "-m", "rangeswarm.agents", "--connect", endpoint,
                                "--scenario", str(path), "--id", *ids],
                               stderr=subprocess.DEVNULL)
              for ids in (["0", "2", "4"], ["1", "3", "5", "6"])]
    try:
        _, err = ch.communicate(timeout=90)
        assert ch.returncode == 0, err.decode()
        assert [a.wait(30) for a in agents] == [0, 0]
    finally:
        for proc in [ch, *agents]:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert_traces_equal(load_run(tmp_path / "run"), simulate(SCENARIO))
    # blocks 0-0 2-2 4-4 and 1-1 3-3 5-6: six bundles a round, rounds 0..K
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["taken"] == {"bundle": 6 * (SCENARIO.steps + 1)}
