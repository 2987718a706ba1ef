"""Scale-out: the channel's sparse per-step work equals the dense laws bitwise, and agents
packed several per process still reproduce the simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from emu_helpers import assert_traces_equal

from channel import emulate
from channel.world import World
from rangeswarm.generate import random_scenario
from rangeswarm.laws import delivery, pairwise_distances
from rangeswarm.sim import simulate
from rangeswarm.wire import encode_deliveries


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
