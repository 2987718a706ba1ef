"""simulate_batch against simulate: each batched trace equals its scenario run alone."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.runs.compare import compare_traces
from rangeswarm.runs.trace import ARRAYS
from rangeswarm.study.generate import random_scenario

KINDS = ["sync", "periodic:1-4", "random:1-5", "at:1-3", "bursty:2-6"]
POLICIES = ["fixed", "lemma", "alg1", "safe"]


@settings(max_examples=20, deadline=None)
@given(
    n=st.integers(2, 12),
    policy=st.sampled_from(POLICIES),
    members=st.lists(
        st.tuples(st.integers(0, 10**6), st.sampled_from(KINDS), st.floats(0.3, 3.0),
                  st.floats(0.2, 0.99)),  # T = frac / N < 1 / N
        min_size=1, max_size=6,
    ),
)
def test_each_batched_trace_equals_its_single_run(
    n: int, policy: str, members: list[tuple[int, str, float, float]]
) -> None:
    # Members differ in seed, schedule kind, gamma and T: only N, K and policy are shared.
    scenarios = [
        random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=40, gamma=gamma,
                        T=frac / n)
        for seed, kind, gamma, frac in members
    ]
    for batched, s in zip(simulate_batch(scenarios), scenarios, strict=True):
        alone = simulate(s)
        assert compare_traces(batched, alone, atol=0.0) == []
        for name in ARRAYS:  # bitwise, not merely within tolerance
            assert np.array_equal(getattr(batched, name), getattr(alone, name), equal_nan=True)


def test_batch_order_does_not_matter() -> None:
    scenarios = [random_scenario(5, seed=s, schedule="random:1-4", policy="safe", steps=50)
                 for s in range(6)]
    forward = simulate_batch(scenarios)
    backward = simulate_batch(scenarios[::-1])[::-1]
    for a, b in zip(forward, backward, strict=True):
        assert compare_traces(a, b, atol=0.0) == []
