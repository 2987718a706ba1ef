"""Real-time agents on plain floats (agents.realtime.RtAgent, ``fast``) are bitwise their
numpy rows: whole runs of the production drivers on the virtual clock (tests/virtual_clock.py)
with generated drifts, tick lags, report transits and delivery delays give the same world,
byte for byte, either way, for every policy a real-time agent plans by its row form."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from virtual_clock import run_virtual

from rangeswarm.agents.realtime import RtAgent
from rangeswarm.agents.rtplan import scalar_policy
from rangeswarm.model.policies import BUILTIN
from rangeswarm.study.generate import random_scenario

ROWS = sorted(name for name, spec in BUILTIN.items() if scalar_policy(spec))
KINDS = ["sync", "periodic:1-3", "random:1-3", "bursty:1-4"]


def test_policies_on_floats_in_real_time() -> None:
    assert ROWS == ["alg1", "fixed", "lemma", "safe"]  # safe_rt reads the real-time fields
    s = random_scenario(3, seed=0, policy="safe_rt")
    assert not RtAgent(s, 0).scalar and RtAgent(s, 0).fast  # its control is on floats
    assert RtAgent(s.with_policy("safe"), 0).scalar
    assert not RtAgent(s.with_policy("safe"), 0, fast=False).scalar


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 7), seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS),
       policy=st.sampled_from([*ROWS, "safe_rt"]), gamma=st.sampled_from([0.05, 1.0, 10.0]))
def test_float_agents_give_the_numpy_agents_world(n: int, seed: int, kind: str, policy: str,
                                                  gamma: float) -> None:
    s = random_scenario(n, seed=seed % 10_000, schedule=kind, policy=policy, steps=30,
                        gamma=gamma)
    rng = np.random.default_rng(seed)
    drifts = rng.uniform(-0.03, 0.03, n)
    s = dataclasses.replace(s, agents=tuple(dataclasses.replace(a, drift=float(d))
                                            for a, d in zip(s.agents, drifts, strict=True)))
    shape = (n, s.steps + 1)
    late = rng.uniform(0.0, 0.4 * s.T, shape) * (rng.random(shape) < 0.3)
    go, ret = rng.uniform(0.0, 0.6 * s.T, shape), rng.uniform(0.0, 0.6 * s.T, shape)
    worlds = [run_virtual(s, lambda j, k: float(go[j, k]), lambda j, k: float(ret[j, k]),
                          lag=lambda j, k: float(late[j, k]), fast=fast)
              for fast in (True, False)]
    a, b = worlds
    for name in ("positions", "controls", "sent", "ranges", "energy", "lost", "last_k"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.heard_keys(s.steps - 1).tobytes() == b.heard_keys(s.steps - 1).tobytes()
