"""The real-time model (docs/policies.md, section 8): the window bound F8 on generated
timelines, ``safe_rt`` (equal to ``safe`` in lockstep, its missing-ack rule), the
``[realtime]`` key, and whole real-time runs of the production drivers on a virtual clock
(tests/virtual_clock.py): with the assumptions respected nothing is lost; with them broken
every lost edge is explained by a counted violation. No process, no wall clock: the timing
is generated."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from virtual_clock import run_virtual

from rangeswarm.engine.rtworld import RtWorld
from rangeswarm.engine.sim import simulate
from rangeswarm.model.policies import BUILTIN, PlanInput, safe, safe_rt
from rangeswarm.model.timing import window_steps, window_steps_seen
from rangeswarm.spec.scenario import Realtime, Scenario, ScenarioError, parse, to_toml
from rangeswarm.study.generate import random_scenario

# ------------------------------------------------------------------ F8: the window bound


phases = st.one_of(st.just(0.0), st.floats(0.0, 1.0, exclude_max=True))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2),
       st.floats(0.0, 3.0), st.integers(1, 6), st.floats(0.0, 1.0), phases, phases)
def test_window_bounds_the_receivers_advance(seed: int, d_i: float, d_j: float,
                                             l_periods: float, delta: int, skew: float,
                                             p_i: float, p_j: float) -> None:
    """Reports of j arrive within [due, due + L] in any order; i's two reports (own steps k
    and k + delta) too; the channel's latest step of j (the largest arrived) advances by at
    most window_steps between them, whatever the phases P_i, P_j (due at (m + P) T (1 + D));
    F8' holds with i's step taken as k + P_i and j's phase subtracted, and without P_j
    (a looser bound)."""
    rng = np.random.default_rng(seed)
    T, L = 0.1, l_periods * 0.1
    m = np.arange(200)
    arrival_j = (m + p_j) * T * (1 + d_j) + rng.uniform(0.0, 1.0, m.size) * L
    k = int(rng.integers(0, 100))
    due_k = (k + p_i) * T * (1 + d_i)
    a1 = due_k + skew * L
    a2 = (k + delta + p_i) * T * (1 + d_i) + float(rng.uniform(0.0, 1.0)) * L
    m1 = int(m[arrival_j <= a1].max(initial=0))
    m2 = int(m[arrival_j <= a2].max(initial=0))
    assert m2 - m1 <= int(window_steps(delta, d_i, d_j, L, T))
    # F8': i sent its report k at some time in [due_i(k), a1] after receiving j's messages
    # delivered some time after the channel handled them
    sent = due_k + float(rng.uniform(0.0, 1.0)) * (a1 - due_k)
    delivered = arrival_j + rng.exponential(0.5 * T, m.size)
    seen = int(m[delivered < sent].max(initial=-1))
    assert m2 - m1 <= int(window_steps_seen(k + p_i, delta, d_i, d_j, L, T, seen, p_j))
    assert int(window_steps_seen(k + p_i, delta, d_i, d_j, L, T, seen, p_j)) <= \
        int(window_steps_seen(k + p_i, delta, d_i, d_j, L, T, seen))


def test_window_values() -> None:
    assert int(window_steps(1, 0.0, 0.0, 0.0, 0.1)) == 2  # floor(c) + 1 (ties: section 8)
    assert int(window_steps(3, 0.0, 0.0, 0.1, 0.1)) == 6  # 3 + 2 L / T = 5, + 1
    assert int(window_steps(2, 0.02, -0.02, 0.0, 0.1)) == 3  # 2 * 1.02 / 0.98 = 2.08


# ------------------------------------------------------------------ safe_rt as a law


def plan(n: int = 3, *, reached: list[int] | None = None, dist: float = 1.0,
         age: int | None = None, latency: float | None = None,
         team: list[float] | None = None, delta: int = 1) -> PlanInput:
    r = np.zeros((1, n), dtype=bool)
    r[0, reached if reached is not None else list(range(1, n))] = True
    return PlanInput(
        reached=r, distance=np.where(r, dist, 0.0), control=np.array([[0.3, 0.4]]),
        delta=np.array([delta]), range=np.array([2.0]), initial_range=np.array([3.5]),
        T=np.array([0.1]), gamma=np.array([1.0]), position=np.zeros((1, 2)),
        heard=r.copy(), heard_position=np.ones((1, n, 2)), held=r.copy(),
        held_position=np.ones((1, n, 2)), held_age=np.zeros((1, n), dtype=np.int64),
        ack_age=None if age is None else np.array([age]),
        ack_position=None if age is None else np.array([[0.1, 0.0]]),
        latency=None if latency is None else np.array([latency]),
        drift=None if team is None else np.array([team[0]]),
        team_drift=None if team is None else np.array([team]))


def test_safe_rt_is_safe_in_lockstep_bit_for_bit() -> None:
    p = plan()
    assert safe_rt(p)[0] == safe(p)[0]
    # a real-time row with L = 0 is not lockstep: the window still counts one step more
    got = safe_rt(plan(latency=0.0, team=[0.0, 0.0, 0.0], age=0))[0]
    assert got == pytest.approx(1.0 + 0.05 + 0.2, rel=1e-9)


def test_safe_rt_margin_with_latency() -> None:
    # dist 1 + T||u|| 0.05 + (delta - 1) 0 + w gamma T, w = floor(1 + 2) + 1 = 4
    got = safe_rt(plan(latency=0.1, age=0))[0]
    assert got == pytest.approx(1.0 + 0.05 + 0.4, rel=1e-9)


def test_missing_ack_grows_from_the_range_or_tracks_the_old_ack() -> None:
    # never acked: d_k 2 + 0.05 + w 4 * 0.1
    assert safe_rt(plan(age=-1, latency=0.1, reached=[]))[0] == pytest.approx(2.45, rel=1e-9)
    # the last ack (2 steps older) reached everyone at 1.0: 1.0 + |r(k+1) - r(k_a)| +
    # w(1 + 2) 0.1, w = floor(3 + 2) + 1 = 6; |(0.03, 0.04) - (0.1, 0)| = 0.0806...
    since = float(np.hypot(0.03 - 0.1, 0.04))
    got = safe_rt(plan(age=2, latency=0.1))[0]
    assert got == pytest.approx(1.0 + since + 0.6, rel=1e-9)
    # an old ack that missed someone proves nothing about it: back to d_k + margin
    assert safe_rt(plan(age=2, latency=0.1, reached=[1]))[0] == pytest.approx(2.45, rel=1e-9)


def test_ranges_keeps_the_range_of_other_policies_without_an_ack() -> None:
    p = plan(age=-1, latency=0.1, reached=[])
    assert BUILTIN["safe"].ranges(p)[0] == 2.0  # the range as it was
    assert BUILTIN["safe_rt"].ranges(p)[0] > 2.0


@pytest.mark.parametrize("kind", ["sync", "random:1-5", "bursty:2-8"])
def test_simulator_safe_rt_equals_safe(kind: str) -> None:
    """L = 0, drift 0: the margin is zero and the traces are equal, bit for bit."""
    s = random_scenario(6, seed=3, schedule=kind, policy="safe", steps=120)
    a, b = simulate(s), simulate(s.with_policy("safe_rt"))
    assert np.array_equal(a.ranges, b.ranges, equal_nan=True)
    assert np.array_equal(a.positions, b.positions) and b.lost.sum() == 0


# ------------------------------------------------------------------ the [realtime] key


def test_realtime_latency_key() -> None:
    base = {"steps": 3, "T": 0.1, "agents": [{"position": [0, 0], "range": 1.0},
                                             {"position": [0.5, 0], "range": 1.0}]}
    assert parse(base).latency_bound == 0.1  # default: one period T
    s = parse(base | {"realtime": {"latency": 0.25}})
    assert s.latency_bound == 0.25 and parse_toml(to_toml(s)) == s
    with pytest.raises(ScenarioError, match=r"realtime\.latency: must be >= 0"):
        parse(base | {"realtime": {"latency": -1.0}})
    with pytest.raises(ScenarioError, match=r"realtime\.jitter: unknown key"):
        parse(base | {"realtime": {"jitter": 1.0}})
    with pytest.raises(ScenarioError, match=r"realtime\.latency: must be a number"):
        parse(base | {"realtime": {"latency": "1"}})


def parse_toml(text: str) -> Scenario:
    import tomllib
    return parse(tomllib.loads(text))


# ------------------------------------------------------------------ whole runs, replayed


def team(seed: int, n: int, kind: str, policy: str, steps: int, latency: float,
         drift: float, phased: bool = False) -> Scenario:
    """A random team, its clocks drifting by +-``drift`` and, if ``phased``, each ticking at
    a phase of its own (drawn from ``seed``)."""
    s = random_scenario(n, seed=seed, schedule=kind, policy=policy, steps=steps)
    phase = np.random.default_rng(seed).uniform(0.0, 1.0, n) if phased else np.zeros(n)
    agents = tuple(dataclasses.replace(a, drift=drift * (-1) ** i, phase=float(phase[i]))
                   for i, a in enumerate(s.agents))
    return dataclasses.replace(s, agents=agents, realtime=Realtime(latency * s.T))


def replay(s: Scenario, seed: int, back: float, late: float = 0.0, factor: float = 3.0,
           drift: list[float] | None = None, crash: dict[int, int] | None = None,
           **agent: Any) -> RtWorld:
    """Replay ``s`` with a tick lag (at most T/2) and a report transit of lag + transit in
    [0, L] (a share ``late`` of the reports: up to ``factor`` L instead), deliveries and
    acks up to ``back`` T after publication (beyond half a period an ack misses the act)."""
    rng = np.random.default_rng(seed)
    L, T = s.latency_bound, s.T
    rest: dict[tuple[int, int], float] = {}

    def lag(j: int, k: int) -> float:
        total = L * (factor if rng.uniform() < late else 1.0) * rng.uniform()
        part = min(total, 0.5 * T) * rng.uniform()
        rest[j, k] = total - part
        return float(part)

    return run_virtual(s, transit=lambda j, k: rest.get((j, k), 0.0),
                       back=lambda j, k: float(back * T * rng.uniform()), drift=drift,
                       lag=lag, crash=crash, **agent)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.integers(2, 6), st.sampled_from(
    ["sync", "random:1-3", "periodic:1-4", "bursty:2-5"]), st.floats(0.05, 3.0),
    st.sampled_from([0.0, 0.02, 0.05]), st.floats(0.0, 2.0), st.booleans())
def test_replay_within_the_model_loses_nothing(seed: int, n: int, kind: str, lat: float,
                                               drift: float, back: float,
                                               phased: bool) -> None:
    s = team(seed, n, kind, "safe_rt", 60, lat, drift, phased)
    world = replay(s, seed, back)
    model = world.assume.summary()["realtime_model"]
    assert model["assumptions_held"], model["violations"]
    assert model["window_exceeded"] == 0
    assert int(world.lost.sum()) == 0, model["lost"]


def test_agents_tick_at_their_phase_and_the_channel_expects_them_then() -> None:
    """With phases, every report is stamped at its agent's due time ``(k + P_i) T (1 +
    D_i)`` (no lag: exactly), and the channel, expecting it then, counts none early or
    late."""
    s = team(3, 4, "random:1-3", "safe_rt", 40, 0.2, 0.03, phased=True)
    assert len({a.phase for a in s.agents}) == 4 and all(a.phase > 0 for a in s.agents)
    world = run_virtual(s, crash={2: 10})
    k = np.arange(s.steps + 1)[:, None]
    drift = np.array([a.drift for a in s.agents])
    phase = np.array([a.phase for a in s.agents])
    due = (k + phase) * (s.T * (1.0 + drift))
    up = ~np.isnan(world.send_time)
    np.testing.assert_allclose(world.send_time[up], due[up], rtol=0, atol=1e-12)
    model = world.assume.summary()["realtime_model"]
    assert model["violations"]["early_reports"] == model["violations"]["late_reports"] == 0
    assert model["assumptions_held"]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**16), st.integers(2, 6), st.sampled_from(
    ["sync", "random:1-3", "bursty:2-5"]), st.floats(0.05, 1.0), st.floats(0.05, 0.5),
    st.sampled_from(["safe_rt", "safe", "alg1"]), st.booleans())
def test_replay_beyond_the_model_explains_every_loss(seed: int, n: int, kind: str, lat: float,
                                                     late: float, policy: str,
                                                     phased: bool) -> None:
    s = team(seed, n, kind, policy, 60, lat, 0.02, phased)
    world = replay(s, seed, 0.3, late, 6.0)
    model = world.assume.summary()["realtime_model"]
    lost = int(world.lost.sum())
    assert sum(model["lost_edges"].values()) == lost
    assert model["lost_without_violation"] == 0
    if policy == "safe_rt":
        assert model["lost_edges"]["law"] == 0, model["lost"]
    if lost:
        assert not model["assumptions_held"] or model["lost_edges"]["law"] == lost


def late_losses_are_explained(policy: str, seeds: int, n: int) -> None:
    """Half of the reports up to 40 L late: ``policy`` loses edges on some of the
    ``seeds`` teams of ``n``, and each loss is explained by a counted violation, none a
    law loss."""
    losses = 0
    for seed in range(seeds):
        s = team(seed, n, "sync", policy, 60, 0.1, 0.02)
        world = replay(s, seed, 0.3, 0.5, 40.0)
        model = world.assume.summary()["realtime_model"]
        assert model["violations"]["late_reports"] > 0
        assert model["lost_edges"]["law"] == 0 and model["lost_without_violation"] == 0
        assert model["lost_edges"]["assumption"] == int(world.lost.sum())
        losses += int(world.lost.sum())
    assert losses > 0  # the checks above are not vacuous


def test_replay_with_late_reports_loses_and_explains() -> None:
    """Deterministic: half of the reports up to 40 L late lose edges under safe_rt, and
    each loss is explained by a counted violation."""
    late_losses_are_explained("safe_rt", 10, 8)


def test_replay_with_a_clock_beyond_its_declared_drift() -> None:
    """Clocks run 10 % off their declared drift: counted (early or late), losses explained."""
    s = team(1, 4, "sync", "safe_rt", 80, 0.5, 0.0)
    true = [0.1, -0.1, 0.0, 0.0]
    world = replay(s, 1, 0.3, drift=true)
    model = world.assume.summary()["realtime_model"]
    v = model["violations"]
    assert v["early_reports"] > 0 and v["late_reports"] > 0 and v["clock_behind"] > 0
    assert model["lost_edges"]["law"] == 0 and model["lost_without_violation"] == 0


def test_replay_lockstep_laws_lose_edges_with_every_assumption_held() -> None:
    """Acks that often miss the half period, every assumption held: alg1, lemma and safe
    (whose proofs are about lockstep) lose edges, classified as law losses; safe_rt none."""
    law = {}
    for policy in ("alg1", "lemma", "safe", "safe_rt"):
        law[policy] = 0
        for seed in (2, 4):  # of 0..7, those where the lockstep laws lose (found by search)
            s = team(seed, 6, "random:1-3", policy, 80, 0.5, 0.02)
            world = replay(s, seed, 1.5)
            model = world.assume.summary()["realtime_model"]
            assert model["assumptions_held"]
            assert model["lost_edges"]["law"] == int(world.lost.sum())
            law[policy] += model["lost_edges"]["law"]
    assert law["safe_rt"] == 0
    assert law["alg1"] > 0 and law["lemma"] > 0 and law["safe"] > 0, law


def test_crash_fault_losses_are_faults() -> None:
    """A receiver crashed for good: its lost edges are classified as faults, none as law."""
    s = team(2, 4, "sync", "safe_rt", 60, 0.5, 0.0)
    world = replay(s, 2, 0.3, crash={1: 20})
    model = world.assume.summary()["realtime_model"]
    assert model["lost_edges"]["fault"] > 0
    assert model["lost_edges"]["law"] == 0 and model["lost_edges"]["assumption"] == 0


def test_a_late_ack_replans_as_if_it_had_come_in_time() -> None:
    """An agent that acted without its ack plans again when it arrives before the next
    transmission: the same range as with the ack in time (nothing held: the same here)."""
    from rangeswarm.agents.realtime import RtAgent
    from rangeswarm.wire.realtime import RtAck

    s = dataclasses.replace(team(0, 3, "sync", "safe_rt", 10, 1.0, 0.0))
    ack = RtAck(0, np.array([1, 2]), np.array([0.7, 1.1]))
    on_time, late = RtAgent(s, 0), RtAgent(s, 0)
    for a in (on_time, late):
        a.transmit(0.0)
    on_time.on_message(ack)
    on_time.act()
    late.act()
    assert late.pending is not None and late.plan != on_time.plan  # the missing-ack rule
    late.on_message(ack)
    assert late.replans == 1 and late.pending is None
    assert late.plan == on_time.plan
    late.transmit(0.1)
    late.on_message(RtAck(0, np.array([1]), np.array([0.1])))  # too late: ignored
    assert late.plan == on_time.plan and late.ignored == 1


def test_an_ack_too_late_to_plan_still_becomes_the_latest_ack() -> None:
    """After the next transmission an ack cannot change that plan, but it is the freshest
    information for the missing-ack rule (B_j, tracked from it)."""
    from rangeswarm.agents.realtime import RtAgent
    from rangeswarm.wire.realtime import RtAck

    s = team(0, 3, "sync", "safe_rt", 10, 1.0, 0.0)
    a, never = RtAgent(s, 0), RtAgent(s, 0)
    for x in (a, never):
        x.transmit(0.0)
        x.act()  # no ack: planned by the missing-ack rule
        x.transmit(0.1)  # the next transmission: too late to replan
    planned = a.plan
    a.on_message(RtAck(0, np.array([1, 2]), np.array([0.7, 1.1])))
    assert a.plan == planned and a.replans == 0 and a.ignored == 0
    assert a.last_ack is not None and a.last_ack[0] == 0
    for x in (a, never):
        x.act()  # own step 1, its ack missing too
    assert int(a.plan_extra["ack_age"][0]) == 1  # tracked from the step-0 ack (B_j)
    assert a.plan < never.plan  # the other grew from its range (A_j) twice


def test_window_seen_is_never_negative() -> None:
    """A message of j from a step beyond what j's declared clock allows (a clock ahead of
    its drift, an early report) gives no negative window (a negative range)."""
    assert int(window_steps_seen(10, 1, 0.0, 0.0, 0.1, 0.1, 40)) == 0
    assert int(window_steps_seen(10, 1, 0.0, 0.0, 0.1, 0.1, 9)) == 3  # floor(11 + 1) - 9
    assert int(window_steps_seen(10, 1, 0.0, 0.0, 0.1, 0.1, -1)) == 4  # unknown: F8's w
