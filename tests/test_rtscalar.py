"""Real-time agents on plain floats (agents.realtime.RtAgent, ``fast``) are bitwise their
numpy rows: whole runs of the production drivers on the virtual clock (tests/virtual_clock.py)
with generated drifts, tick lags, report transits and delivery delays give the same world,
byte for byte, either way, for every policy a real-time agent plans by its row form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_scalar import assert_row_is_array, bits, rows
from virtual_clock import run_virtual

from rangeswarm.agents.realtime import RtAgent
from rangeswarm.agents.rtplan import scalar_policy
from rangeswarm.model import announce, rtscalar, timing
from rangeswarm.model.policies import BUILTIN, PlanInput
from rangeswarm.model.scalar import RowPlan, RtRow
from rangeswarm.study.generate import random_scenario

ROWS = sorted(name for name, spec in BUILTIN.items() if scalar_policy(spec))
KINDS = ["sync", "periodic:1-3", "random:1-3", "bursty:1-4"]


def test_policies_on_floats_in_real_time() -> None:
    assert sorted(BUILTIN) == ROWS  # safe_rt and safe_ann by their real-time row forms
    s = random_scenario(3, seed=0, policy="safe_rt")
    assert RtAgent(s, 0).scalar and RtAgent(s, 0).fast
    assert RtAgent(s.with_policy("safe"), 0).scalar
    assert not RtAgent(s.with_policy("safe"), 0, fast=False).scalar


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 7), seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS),
       policy=st.sampled_from(ROWS), gamma=st.sampled_from([0.05, 1.0, 10.0]))
def test_float_agents_give_the_numpy_agents_world(n: int, seed: int, kind: str, policy: str,
                                                  gamma: float) -> None:
    s = random_scenario(n, seed=seed % 10_000, schedule=kind, policy=policy, steps=30,
                        gamma=gamma)
    rng = np.random.default_rng(seed)
    drifts, phases = rng.uniform(-0.03, 0.03, n), rng.uniform(0.0, 1.0, n) * (seed % 2)
    s = dataclasses.replace(s, agents=tuple(
        dataclasses.replace(a, drift=float(d), phase=float(p))
        for a, d, p in zip(s.agents, drifts, phases, strict=True)))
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


@st.composite
def rt_rows(draw: st.DrawFn) -> tuple[RowPlan, PlanInput]:
    """A planner row with the real-time fields a real-time agent adds: latencies, drifts,
    the own step and the steps seen, the ack's age (-1: no ack yet, 0: in time, later)
    and position, the range transmitted with, announced bounds or none."""
    sparse, dense = draw(rows())
    n, T, gamma = sparse.n, sparse.T, sparse.gamma
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    latency = T * draw(st.sampled_from([0.0, 0.3, 2.0]))
    drift = rng.uniform(-0.05, 0.05, n + 1)
    step = draw(st.integers(0, 50))
    phase = draw(st.sampled_from([None, 0.0, 0.25, float(rng.uniform(0.0, 1.0))]))
    team_phase = None if phase is None else rng.uniform(0.0, 1.0, n) * draw(st.booleans())
    seen = np.where(rng.random(n) < 0.3, -1, rng.integers(0, step + 1, n))
    age = draw(st.sampled_from([-1, 0, 0, 1, 4]))
    ack_position = np.array(sparse.position) + rng.normal(size=2) * gamma * T
    d_k = float(rng.uniform(0.0, 3.0)) * (1.0 + max(sparse.distance, default=0.0))
    announced = draw(st.sampled_from([None, 0.0, 0.3, 1.0])) if draw(st.booleans()) else None
    own_bound = None if announced is None else announced * gamma
    bound = None if announced is None else gamma * rng.uniform(0.0, 1.0, n)
    rt = RtRow(d_k, latency, float(drift[n]), drift[:n].tolist(), step, seen.tolist(), age,
               (float(ack_position[0]), float(ack_position[1])), own_bound,
               None if bound is None else bound.tolist(), phase,
               None if team_phase is None else team_phase.tolist())
    extra = {"latency": np.array([latency]), "drift": drift[n:], "team_drift": drift[None, :n],
             "step": np.array([step]), "seen_step": seen[None], "ack_age": np.array([age]),
             "ack_position": ack_position[None], "range": np.array([d_k])}
    if announced is not None:
        extra |= {"announced": np.array([own_bound]), "team_bound": bound[None]}
    if phase is not None:
        extra |= {"phase": np.array([phase]), "team_phase": team_phase[None]}
    return dataclasses.replace(sparse, rt=rt), dataclasses.replace(dense, **extra)


@pytest.mark.parametrize("name", [n for n, spec in BUILTIN.items() if spec.realtime_row])
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=rt_rows())
def test_realtime_row_forms_are_the_array_forms_bitwise(name: str,
                                                        row: tuple[RowPlan, PlanInput]) -> None:
    assert_row_is_array(BUILTIN[name], *row)


@settings(max_examples=300, deadline=None)
@given(delta=st.integers(1, 80), step=st.integers(0, 200), seen=st.integers(-1, 200),
       phase=st.one_of(st.just(0), st.floats(0.0, 1.0, exclude_max=True)),
       phase_j=st.one_of(st.just(0.0), st.floats(0.0, 1.0, exclude_max=True)),
       drifts=st.tuples(*[st.floats(-0.2, 0.2)] * 2), latency=st.floats(0.0, 5.0),
       T=st.floats(1e-3, 1.0), w=st.integers(0, 40), after=st.integers(0, 1),
       bound=st.floats(0.0, 10.0), gamma=st.floats(1e-3, 10.0))
def test_scalar_windows_and_moves_are_numpys(delta: int, step: int, seen: int, phase: float,
                                             phase_j: float,
                                             drifts: tuple[float, float], latency: float,
                                             T: float, w: int, after: int, bound: float,
                                             gamma: float) -> None:
    di, dj = drifts
    assert rtscalar.window_steps(delta, di, dj, latency, T) == int(
        timing.window_steps(np.array(delta), np.array(di), np.array(dj), np.array(latency),
                            np.array(T)))
    at = step + phase  # k + P_i, as the real-time agents pass it
    assert rtscalar.window_steps_seen(at, delta, di, dj, latency, T, seen, phase_j) == int(
        timing.window_steps_seen(np.array(at), np.array(delta), np.array(di),
                                 np.array(dj), np.array(latency), np.array(T),
                                 np.array(seen), np.array(phase_j)))

    assert bits(rtscalar.moves(w, bound, gamma, T, after)) == bits(float(
        announce.moves(np.array(w), np.array(bound), np.array(gamma), np.array(T), after)))
