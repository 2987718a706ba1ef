"""The reference simulator against docs/semantics.md §2: an independent loop oracle, held messages,
lost edges, determinism and batching."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from project_files import project_module

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.model.schedules import At, Every
from rangeswarm.runs.trace import ARRAYS, Trace
from rangeswarm.spec.scenario import PAPER, AgentSpec, Allow, Scenario
from rangeswarm.study.generate import random_scenario

loop_simulate = project_module("bench/loop_sim.py").loop_simulate

KINDS = ["sync", "periodic:1-4", "random:1-5", "at:1-3", "bursty:2-6"]


def assert_traces_equal(a: Trace, b: Trace, atol: float = 1e-9) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 7), st.integers(0, 10**6), st.sampled_from(KINDS),
       st.sampled_from(["fixed", "lemma", "alg1"]))
def test_vectorized_equals_loop_oracle(n: int, seed: int, kind: str, policy: str) -> None:
    s = random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=40)
    assert_traces_equal(simulate(s), loop_simulate(s))


def test_paper_equals_loop_oracle() -> None:
    for policy in ("fixed", "lemma", "alg1"):
        s = PAPER.with_policy(policy)
        assert_traces_equal(simulate(s), loop_simulate(s))


def test_same_seed_gives_identical_traces_twice() -> None:
    s = random_scenario(9, seed=11, schedule="random:1-6", policy="lemma", steps=120)
    a, b = simulate(s), simulate(s)
    for name in ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    other = random_scenario(9, seed=11, schedule="random:1-6", policy="lemma", steps=120)
    assert np.array_equal(simulate(other).sent, a.sent)


def test_batch_equals_single_runs() -> None:
    scenarios = [random_scenario(6, seed=s, schedule="random:1-4", policy="alg1", steps=60)
                 for s in range(5)]
    for batched, s in zip(simulate_batch(scenarios), scenarios, strict=True):
        assert_traces_equal(batched, simulate(s), atol=0.0)


def two_agents(send0: At | Every, send1: At | Every, steps: int) -> Scenario:
    return Scenario(name="pair", steps=steps, T=0.1, gamma=10.0, policy="fixed",
                    agents=(AgentSpec((0.0, 0.0), 5.0, send0), AgentSpec((1.0, 0.0), 5.0, send1)))


def test_held_message_valid_until_next_scheduled_transmission() -> None:
    # Agent 1 transmits only at steps 0 and 3: agent 0 holds its step-0 position during
    # steps 0..2 and its step-3 position from then on; agent 1 never hears agent 0.
    t = simulate(two_agents(At((10,)), At((0, 3)), steps=5))
    u0 = t.controls[:, 0]
    np.testing.assert_allclose(u0[0], [1.0, 0.0])  # -(r0 - r1[0]) = (1, 0)
    np.testing.assert_allclose(u0[1], -(t.positions[1, 0] - t.positions[0, 1]))
    np.testing.assert_allclose(u0[2], -(t.positions[2, 0] - t.positions[0, 1]))
    np.testing.assert_allclose(u0[3], -(t.positions[3, 0] - t.positions[3, 1]))
    np.testing.assert_allclose(t.controls[:, 1], 0.0)


def test_last_message_is_held_forever() -> None:
    t = simulate(two_agents(At((10,)), At((0,)), steps=6))
    assert np.all(np.hypot(*t.controls[:, 0].T) > 0)


def test_lost_edge_counted_at_next_transmission() -> None:
    # agents 0 and 2 each reach only agent 1: no spanning tree, allowed on purpose
    pull = Scenario(name="pull", steps=3, T=0.2, gamma=10.0, policy="fixed",
                    allow=Allow(no_spanning_tree=True), agents=(
        AgentSpec((0.0, 0.0), 1.0, Every(1)),
        AgentSpec((1.0, 0.0), 0.5, At((5,))),
        AgentSpec((4.0, 0.0), 3.0, Every(1)),
    ))
    t = simulate(pull)
    # Agent 0 reaches agent 1 at step 0; agent 1 is pulled towards agent 2 and escapes.
    assert t.delivered[0, 0, 1] and not t.delivered[1, 0, 1]
    assert t.lost[1, 0] == 1 and t.summary()["lost_edges"] >= 1


def test_custom_policy_by_dotted_path() -> None:
    s = PAPER.with_policy("rangeswarm.model.policies:lemma")
    assert_traces_equal(simulate(s), simulate(PAPER.with_policy("lemma")), atol=0.0)


def test_batch_rejects_mixed_shapes() -> None:
    with pytest.raises(ValueError, match="equal agents"):
        simulate_batch([PAPER, random_scenario(5, seed=1)])
