"""The production real-time drivers (the channel's RtService, the agents' tick_loop) on a
virtual clock (tests/virtual_clock.py): a run completes and converges, and a timeline
gives one world, whatever the machine's load (the real-time model's tests,
tests/test_rtmodel.py, drive this tier with generated timelines)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from virtual_clock import run_virtual

from rangeswarm.spec.scenario import load


def drifted(steps: int, policy: str = "safe_rt"):  # type: ignore[no-untyped-def]
    s = dataclasses.replace(load("paper"), steps=steps).with_policy(policy)
    drifts = (0.0, 0.011, -0.013, 0.017)
    return dataclasses.replace(s, agents=tuple(dataclasses.replace(a, drift=d)
                                               for a, d in zip(s.agents, drifts, strict=True)))


def same_world(a, b) -> None:  # type: ignore[no-untyped-def]
    for name in ("positions", "controls", "sent", "ranges", "energy", "lost", "last_k"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.delivered, b.delivered)


def test_the_virtual_run_completes_and_reaches_consensus() -> None:
    w = run_virtual(drifted(200))
    assert w.final and w.completed == 200
    spread = np.ptp(w.positions[200], axis=0).max()
    assert spread < 1e-3, spread


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from(["safe_rt", "alg1"]), st.booleans())
def test_a_timeline_gives_one_world(seed: int, policy: str, crash: bool) -> None:
    """Tick lags, report transits and delivery delays drawn per (agent, own step), and a
    crash: two runs of one timeline give the same world, array for array."""
    s = drifted(40, policy)
    rng = np.random.default_rng(seed)
    late = rng.uniform(0.0, 0.3 * s.T, (s.n, s.steps + 1)) * (rng.random((s.n, s.steps + 1))
                                                              < 0.3)
    go = rng.uniform(0.0, 0.4 * s.T, (s.n, s.steps + 1))
    ret = rng.uniform(0.0, 0.4 * s.T, (s.n, s.steps + 1))
    runs = [run_virtual(s, lambda j, k: float(go[j, k]), lambda j, k: float(ret[j, k]),
                        lag=lambda j, k: float(late[j, k]), crash={1: 20} if crash else {})
            for _ in range(2)]
    same_world(*runs)
    assert runs[0].final and (runs[0].gone[1] if crash else not runs[0].gone.any())
