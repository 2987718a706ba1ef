"""The scalar twin of an agent's step (rangeswarm.model.scalar, agents.state.ScalarAgentState)
is bitwise the numpy laws and policies: every row form of the policy registry against its
array form, one row at a time over random inputs, and whole agents step by step on every
schedule kind."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from emu_helpers import assert_traces_equal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rangeswarm.agents.state import AgentState, ScalarAgentState, make_state
from rangeswarm.channel import emulate
from rangeswarm.engine.sim import simulate
from rangeswarm.engine.world import World
from rangeswarm.model import scalar
from rangeswarm.model.laws import consensus_control
from rangeswarm.model.policies import BUILTIN, PlanInput, PolicyError, PolicySpec
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.messages import decode_delivery, decode_report

ROWS = sorted(name for name, spec in BUILTIN.items() if spec.row is not None)
TWINS = sorted(name for name, spec in BUILTIN.items() if spec.lockstep_as is not None)
ARRAY_ONLY: frozenset[str] = frozenset()  # built-ins meant to run on numpy rows only
SCALES = [1e-3, 1.0, 1e3, 1e150, 1e308]  # 1e308: differences and sums overflow to inf


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def test_norm_is_numpy_hypot_bitwise_where_math_hypot_is_not() -> None:
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(2, 200_000)) * rng.choice([1e-3, 1.0, 1e3], size=(2, 200_000))
    ref = np.hypot(x, y)
    ours = np.array([scalar.norm(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    assert ours.tobytes() == ref.tobytes()
    assert any(math.hypot(a, b) != r for a, b, r in zip(x.tolist(), y.tolist(), ref.tolist(),
                                                        strict=True)), \
        "math.hypot was expected to differ somewhere (the trap this module avoids)"
    with np.errstate(over="ignore"):
        for a, b in [(1.5e308, 1.5e308), (-1.5e308, 1e308), (math.inf, 1.0), (math.nan, math.inf),
                     (math.nan, 1.0), (0.0, -0.0), (5e-324, 5e-324)]:
            assert bits(scalar.norm(a, b)) == bits(float(np.hypot(a, b))), (a, b)


def test_norm_of_a_nan_ignores_a_stale_errno() -> None:
    """CPython's abs(complex(x, nan)) raises OverflowError when errno still holds ERANGE
    from an earlier overflow; the norm must still be np.hypot's NaN (found by hypothesis
    on a sum that overflowed to -inf + inf)."""
    for a, b in [(1.0, math.nan), (math.nan, -2.0), (math.nan, math.nan), (math.nan, math.inf)]:
        with pytest.raises(OverflowError):
            math.exp(1000)  # leaves errno = ERANGE
        assert bits(scalar.norm(a, b)) == bits(float(np.hypot(a, b))), (a, b)


@st.composite
def rows(draw: st.DrawFn) -> tuple[np.ndarray, ...] | tuple:  # type: ignore[type-arg]
    """One planner row: the sparse RowPlan and the full-width PlanInput the state builds."""
    n = draw(st.integers(2, 64))
    i = draw(st.integers(0, n - 1))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from(SCALES))
    k = draw(st.integers(0, 40))
    big = np.finfo(np.float64).max
    rounded = draw(st.booleans())
    centre = rng.normal(size=2)
    unit = centre + rng.normal(size=(n, 2))
    if rounded:
        unit = np.round(unit, 1)  # many equal values
    with np.errstate(over="ignore"):  # finite positions (as the wire checks), huge ones
        own = np.clip((centre + rng.normal(size=2)) * scale, -big, big)
        pos = np.clip(unit * scale, -big, big)
    coincident = rng.random(n) < draw(st.sampled_from([0.0, 0.3]))
    pos[coincident] = own  # coincident agents: exact zero differences
    if draw(st.booleans()):  # signed zeros: (-0.0) - (+0.0) is -0.0, 0.0 + (-0.0) is 0.0
        own[0] = -0.0
        pos[rng.random(n) < 0.5, 0] = 0.0
    others = np.array([j for j in range(n) if j != i])
    held = np.zeros(n, dtype=np.bool_)
    held[others] = rng.random(n - 1) < draw(st.sampled_from([0.0, 0.5, 1.0]))
    step = np.full(n, -1, dtype=np.int64)
    step[held] = k - rng.integers(0, min(k, 20) + 1, size=int(held.sum()))
    reached = np.zeros(n, dtype=np.bool_)
    reached[others] = rng.random(n - 1) < draw(st.sampled_from([0.0, 0.5, 1.0]))
    with np.errstate(over="ignore", invalid="ignore"):
        true = np.hypot(*(pos - own).T)
    dist = np.where(np.isfinite(true), true, scale) * rng.uniform(0.5, 1.0, n)
    dist[rng.random(n) < 0.1] = 0.0
    gamma = float(draw(st.sampled_from([1e-3, 0.1, 1.0, 10.0])) * rng.uniform(0.5, 2.0))
    T = float(draw(st.sampled_from([0.5 / n, 1.0 / (n - 1), 0.9])))  # certified or not
    u = rng.normal(size=2) * gamma * draw(st.sampled_from([0.0, 0.5, 2.0]))
    delta = draw(st.integers(1, 60))
    garbage = rng.normal(size=(n, 2)) * 1e9  # what a non-held entry may hold
    held_pos = np.where(held[:, None], pos, garbage)
    p, o, c = pos.tolist(), own.tolist(), u.tolist()  # plain floats, as the state has
    sparse = scalar.RowPlan(
        n, k, np.flatnonzero(reached).tolist(), dist[reached].tolist(), (c[0], c[1]),
        delta, 1.7, T, gamma, (o[0], o[1]),
        {j: (p[j][0], p[j][1], k + 1, int(step[j])) for j in np.flatnonzero(held).tolist()})
    dense = PlanInput(
        reached=reached[None], distance=np.where(reached, dist, 0.0)[None], control=u[None],
        delta=np.array([delta]), range=np.array([1.0]), initial_range=np.array([1.7]),
        T=np.array([T]), gamma=np.array([gamma]), position=own[None],
        heard=(held & (step == k))[None], heard_position=held_pos[None], held=held[None],
        held_position=held_pos[None], held_age=np.maximum(k - step, 0)[None])
    return sparse, dense


def test_every_builtin_has_a_row_form_or_is_declared_array_only() -> None:
    """A new built-in gets a row form (checked by the test below with no more code) or is
    listed in ARRAY_ONLY; make_state steps on plain floats exactly when there is one."""
    assert ROWS, "no row form in the registry"
    for name, spec in BUILTIN.items():
        assert spec.name == name
        assert (spec.row is None) == (name in ARRAY_ONLY), \
            f"{name}: give it a row form (rangeswarm/model/scalar.py) or list it in ARRAY_ONLY"
        state = make_state(random_scenario(3, seed=0, policy=name), 0)
        assert isinstance(state, ScalarAgentState) == (spec.row is not None), name


@pytest.mark.parametrize("name", ROWS)
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=rows())
def test_row_form_is_the_array_form_bitwise(name: str, row: tuple) -> None:  # type: ignore[type-arg]
    assert_row_is_array(BUILTIN[name], *row)


def assert_row_is_array(spec: PolicySpec, sparse: scalar.RowPlan, dense: PlanInput) -> None:
    """The row form gives the array form's bits on this row, or both refuse it."""
    with np.errstate(all="ignore"):
        try:
            ref: float | None = float(spec.ranges(dense)[0])
        except PolicyError:
            ref = None
    try:
        ours: float | None = spec.row_range(sparse)
    except PolicyError:
        ours = None
    assert (ref is None) == (ours is None), (ref, ours)
    if ref is not None and ours is not None:
        assert bits(ours) == bits(ref), (ours, ref)


@pytest.mark.parametrize("name", TWINS)
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=rows())
def test_lockstep_twin_is_its_builtin_bitwise(name: str, row: tuple) -> None:  # type: ignore[type-arg]
    """``lockstep_as``: without the real-time fields both array forms give the same bits."""
    dense = row[1]
    twin = BUILTIN[name].lockstep_as
    assert twin is not None and BUILTIN[twin].lockstep_as is None
    with np.errstate(all="ignore"):
        ours, ref = BUILTIN[name].array(dense), BUILTIN[twin].array(dense)
    assert np.asarray(ours).tobytes() == np.asarray(ref).tobytes()


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=rows())
def test_scalar_control_is_consensus_control_bitwise(row: tuple) -> None:  # type: ignore[type-arg]
    sparse, dense = row
    with np.errstate(all="ignore"):
        ref = consensus_control(dense.position, dense.held_position, dense.held, dense.gamma)
    held = [(h[0], h[1]) for h in sparse.held.values()]
    ux, uy = scalar.control(sparse.position, held, sparse.gamma)
    assert bits(ux) + bits(uy) == ref.tobytes()


def test_empty_held_set_gives_numpy_negative_zero() -> None:
    ref = consensus_control(np.array([[1.0, 2.0]]), np.zeros((1, 3, 2)),
                            np.zeros((1, 3), dtype=np.bool_), np.array([1.0]))
    assert bits(scalar.control((1.0, 2.0), [], 1.0)[0]) == ref[0, :1].tobytes()


KINDS = ["sync", "periodic:1-4", "random:1-5", "at:1-6", "bursty:2-6"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 40), seed=st.integers(0, 10_000), kind=st.sampled_from(KINDS),
       policy=st.sampled_from(ROWS), gamma=st.sampled_from([1e-3, 0.05, 1.0, 10.0]))
def test_scalar_agents_report_the_numpy_agents_bytes(n: int, seed: int, kind: str,
                                                     policy: str, gamma: float) -> None:
    """Whole agents, fed the same deliveries by a World: every report (position, control,
    planned range, as encoded) is the same bytes; the numpy agents drive the World."""
    s = random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=30, gamma=gamma)
    world = World(s)
    ref = [AgentState(s, i) for i in range(n)]
    fast = [make_state(s, i) for i in range(n)]
    assert all(isinstance(a, ScalarAgentState) for a in fast)
    reports = [decode_report(a.report().to_wire(), n) for a in ref]
    assert [a.report().to_wire() for a in fast] == [a.report().to_wire() for a in ref]
    for k in range(s.steps):
        air = world.transmit(np.array([r.sends for r in reports]),
                             np.array([r.range or 0.0 for r in reports]),
                             np.array([r.next_k for r in reports]))
        wires = air.wire()
        want = [a.on_delivery(decode_delivery(w, n)).to_wire() for a, w in zip(ref, wires,
                                                                               strict=True)]
        got = [a.on_delivery(decode_delivery(w, n)).to_wire() for a, w in zip(fast, wires,
                                                                              strict=True)]
        assert got == want, f"step {k}"
        reports = [decode_report(w, n) for w in want]
        world.advance(np.array([r.control for r in reports]))


def test_resumed_scalar_agent_reports_the_numpy_bytes() -> None:
    s = random_scenario(5, seed=3, schedule="random:1-3", policy="safe", steps=20)
    ref, fast = AgentState(s, 2), make_state(s, 2)
    for a in (ref, fast):
        a.resume(7, np.array([0.25, -1.5]))
    assert fast.report().to_wire() == ref.report().to_wire()


def test_custom_policy_keeps_the_numpy_path() -> None:
    s = random_scenario(3, seed=0, policy="rangeswarm.model.policies:lemma")
    assert type(make_state(s, 0)) is AgentState
    assert type(make_state(random_scenario(3, seed=0), 0, fast=False)) is AgentState


@pytest.mark.integration
@pytest.mark.timeout(240)
@pytest.mark.parametrize(("policy", "kind"), [("fixed", "bursty:2-5"), ("lemma", "at:1-4"),
                                              ("alg1", "periodic:1-3"), ("safe", "random:1-4")])
def test_packed_scalar_agents_reproduce_the_simulator(policy: str, kind: str,
                                                      tmp_path: Path) -> None:
    """The fast path in packed processes (--agents-per-process 4, bundled wire, an uneven
    last block) and in single ones: the emulator's trace equals the simulator's, bitwise."""
    s = random_scenario(9, seed=7, schedule=kind, policy=policy, steps=40, gamma=0.3)
    assert all(isinstance(make_state(s, i), ScalarAgentState) for i in range(s.n))
    want = simulate(s)
    for per_process in (4, 1):
        trace = emulate(s, tmp_path / f"run{per_process}", agents_per_process=per_process)
        assert_traces_equal(trace, want)
        for name, a in trace.arrays().items():
            assert a.tobytes() == want.arrays()[name].tobytes(), (per_process, name)
