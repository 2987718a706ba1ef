"""The production real-time drivers (the channel's RtService, the agents' tick_loop) on a
virtual clock: deterministic at any load, and equal to the discrete-event replay of the
same timelines (tests/rtdes.py, which the model's tests drive)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rtdes import Replay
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


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from(["safe_rt", "alg1", "lemma"]))
def test_production_drivers_equal_the_replay_on_generated_timelines(seed: int,
                                                                    policy: str) -> None:
    """Report transits and delivery delays drawn per (agent, own step), within a period:
    the channel's service and the agents' tick loops give the replay's world exactly."""
    s = drifted(40, policy)
    rng = np.random.default_rng(seed)
    base = 1e-6 * (1 + np.arange(s.n))  # distinct: no two events at one instant
    go = rng.uniform(0.0, 0.4 * s.T, (s.n, s.steps + 1)) + base[:, None]
    ret = rng.uniform(0.0, 0.4 * s.T, (s.n, s.steps + 1)) + base[:, None]

    def transit(j: int, k: int) -> float:
        return float(go[j, k])

    def back(j: int, k: int) -> float:
        return float(ret[j, k])

    same_world(run_virtual(s, transit, back), Replay(s, transit=transit, back=back).run())
