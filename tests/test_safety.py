"""Each policy's safety claim, checked on generated scenarios and schedules.

What docs/policies.md proves safe must never lose an edge: ``safe`` under any schedule;
``lemma`` and ``alg1`` in the synchronous case. Their intermittent losses are documented
by the reproducers in tests/reproducers/ (test_reproducers.py).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.model.faults import alive_table
from rangeswarm.model.policies import PlanInput, lemma, safe
from rangeswarm.model.schedules import At, Every, Random, Schedule
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import AgentSpec, Allow, Crash, Faults, Scenario, load
from rangeswarm.study.audit import Edge, lost_edges, previous_send
from rangeswarm.study.generate import random_scenario

STEPS = 60
KINDS = ["sync", "periodic:1-6", "random:1-6", "at:1-4", "bursty:2-8"]


def schedules(steps: int) -> st.SearchStrategy[Schedule]:
    """Any schedule: arbitrary step sets, periods with offsets, random intervals."""
    return st.one_of(
        st.sets(st.integers(0, steps + 5), max_size=steps).map(lambda s: At(tuple(sorted(s)))),
        st.builds(Every, st.integers(1, 7), st.integers(0, 6)),
        st.builds(lambda a, w, o: Random(a, a + w, o), st.integers(1, 4), st.integers(0, 5),
                  st.integers(0, 3)),
    )


@st.composite
def arbitrary_scenarios(draw: st.DrawFn, policy: str, sync: bool = False) -> Scenario:
    """Teams in a small box with generous ranges (many edges to keep), any schedules, any
    gamma, T < 1/N; the spanning-tree requirement is waived (safety does not need it)."""
    n = draw(st.integers(2, 7))
    coord = st.floats(0.0, 3.0, allow_nan=False)
    agents = tuple(
        AgentSpec(
            position=(draw(coord), draw(coord)),
            range=draw(st.floats(0.05, 4.0)),
            send=Every(1, 0) if sync else draw(schedules(STEPS)),
        )
        for _ in range(n)
    )
    return Scenario(
        name="arbitrary", steps=STEPS, T=draw(st.floats(0.05, 0.99)) / n,
        gamma=draw(st.floats(0.1, 5.0)), seed=draw(st.integers(0, 2**31)), policy=policy,
        agents=agents, allow=Allow(no_spanning_tree=True),
    )


@settings(max_examples=150, deadline=None)
@given(arbitrary_scenarios("safe"))
def test_safe_never_loses_an_edge_under_any_schedule(s: Scenario) -> None:
    assert lost_edges(simulate(s)) == []


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from(KINDS), st.integers(2, 10))
def test_safe_never_loses_an_edge_on_random_scenarios(seed: int, kind: str, n: int) -> None:
    batch = [random_scenario(n, seed=seed + m, schedule=kind, policy="safe", steps=120)
             for m in range(8)]
    assert all(t.lost.sum() == 0 for t in simulate_batch(batch))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["lemma", "alg1", "safe"]).flatmap(
    lambda p: arbitrary_scenarios(p, sync=True)))
def test_paper_policies_never_lose_an_edge_when_synchronous(s: Scenario) -> None:
    assert lost_edges(simulate(s)) == []


def row(reached: list[bool], distance: list[float], heard: list[bool],
        heard_position: list[tuple[float, float]], position: tuple[float, float] = (0.0, 0.0),
        u: tuple[float, float] = (0.0, 0.0), delta: int = 1, gamma: float = 1.0,
        T: float = 0.1, held: list[bool] | None = None,
        held_age: list[int] | None = None) -> PlanInput:
    """One planning row; by default the agent holds exactly what it heard (age 0)."""
    n = len(reached)
    positions = np.array([heard_position], dtype=np.float64).reshape(1, n, 2)
    return PlanInput(
        reached=np.array([reached]), distance=np.array([distance]), control=np.array([u]),
        delta=np.array([delta]), range=np.array([1.0]), initial_range=np.array([1.0]),
        T=np.array([T]), gamma=np.array([gamma]), position=np.array([position]),
        heard=np.array([heard]), heard_position=positions,
        held=np.array([heard if held is None else held]), held_position=positions,
        held_age=np.array([[0] * n if held_age is None else held_age], dtype=np.int64),
    )


def test_safe_unheard_receiver_gets_triangle_bound_with_two_delta_minus_one() -> None:
    p = row([False, True, False], [0.0, 2.0, 0.0], [False, False, False], [(0, 0)] * 3,
            u=(0.3, 0.4), delta=3)
    # 2 + T ||u|| + (2 delta - 1) gamma T = 2 + 0.05 + 0.5
    assert abs(safe(p)[0] - 2.55) < 1e-9


def test_safe_heard_receiver_uses_own_next_position() -> None:
    p = row([False, True, False], [0.0, 2.0, 0.0], [False, True, False],
            [(0, 0), (2.0, 0.0), (0, 0)], u=(1.0, 0.0), delta=1)
    # r_i[k+1] = (0.1, 0): 1.9 to agent 1, plus gamma T for its move.
    assert abs(safe(p)[0] - 2.0) < 1e-9


def test_safe_certified_hull_caps_the_range() -> None:
    # Heard everyone: the hull of r[k] holds all future positions. Bounding-box diagonal
    # D = hypot(0.2, 0.1); speeds bounded by (N-1) D < gamma.
    pts = [(0.0, 0.0), (0.2, 0.0), (0.1, 0.1)]
    reached, dist = [False, True, True], [0.0, 0.2, float(np.hypot(0.1, 0.1))]
    heard = [False, True, True]
    assert abs(safe(row(reached, dist, heard, pts, delta=5))[0] - np.hypot(0.2, 0.1)) < 1e-9
    # delta = 1: the farthest known point from r_i[k+1] = r_i[k] binds (0.2 < D).
    assert abs(safe(row(reached, dist, heard, pts, delta=1))[0] - 0.2) < 1e-9


def test_safe_certificate_from_stale_held_messages() -> None:
    # docs/policies.md F7: holding a valid message of every other agent certifies the box B
    # of r_i[k], the held positions, and each r_l[k] (within a_l gamma T of its held
    # position, and at the acked distance from r_i[k]). Agent 1 sent 2 steps ago, agent 2
    # one step ago; both acked. B: x in [0, 0.25], y in [-0.2, 0.2].
    pts = [(0.0, 0.0), (0.2, 0.0), (0.1, 0.1)]
    reached, dist = [False, True, True], [0.0, 0.25, 0.15]
    p = row(reached, dist, [False] * 3, pts, held=[False, True, True], held_age=[0, 2, 1])
    # triangle: max b = 0.25, g = min(1, 2 D) with D = hypot(0.25, 0.4); the hull term:
    # farthest corner of B from r_i[k+1] = (0, 0) is hypot(0.25, 0.2), below D.
    g = min(1.0, 2 * float(np.hypot(0.25, 0.4)))
    assert 0.25 + g * 0.1 > float(np.hypot(0.25, 0.2))
    assert abs(safe(p)[0] - np.hypot(0.25, 0.2)) < 1e-9
    # Without a message of agent 2 nothing is certified: the triangle bound with g = gamma.
    q = row(reached, dist, [False] * 3, pts, held=[False, True, False], held_age=[0, 2, 0])
    assert abs(safe(q)[0] - (0.25 + 0.1)) < 1e-9


def test_safe_collapses_in_a_converged_team_despite_old_messages() -> None:
    # Everyone within 1e-3 of the agent and acked, every message 5 steps old: the ack's
    # distances cut the disks of radius 5 gamma T = 0.5, so the range is of the team's size,
    # not of gamma T (where lemma stays).
    pts = [(0.0, 0.0), (1e-3, 0.0), (0.0, 1e-3), (-1e-3, 0.0)]
    dist = [0.0, 1e-3, 1e-3, 1e-3]
    p = row([False, True, True, True], dist, [False] * 4, pts, delta=3,
            held=[False, True, True, True], held_age=[0, 5, 5, 5])
    assert safe(p)[0] < 5e-3
    assert lemma(p)[0] > 0.3


def test_safe_with_empty_ack_is_only_the_rounding_slack() -> None:
    p = row([False, False], [0.0, 0.0], [False, False], [(0, 0)] * 2, delta=4)
    assert 0.0 < safe(p)[0] < 1e-9


def test_safe_margin_is_attained_by_the_lemma_counterexample() -> None:
    # docs/policies.md section 5: the distance at step 2 equals safe's planned range
    # 1 + 3 gamma T (up to rounding), so no smaller answer to that PlanInput is safe.
    s = load(Path(__file__).parent / "reproducers" / "lemma-held-pull.toml")
    t = simulate(s.with_policy("safe"))
    gap = float(np.hypot(*(t.positions[2, 0] - t.positions[2, 1])))
    assert t.delivered[2, 0, 1]
    assert abs(t.ranges[2, 0] - 1.3) < 1e-9 and abs(gap - 1.3) < 1e-12


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 8), st.integers(0, 10**6), st.sampled_from(KINDS), st.floats(0.0, 0.5),
       st.integers(0, 50), st.one_of(st.none(), st.integers(1, 20)))
def test_safe_under_faults_loses_only_what_no_policy_can_keep(
    n: int, seed: int, kind: str, loss: float, crash: int, down: int | None
) -> None:
    # docs/policies.md 4.2: with faults, safe's losses are edges to receivers whose previous
    # delivery was dropped (never acked), to receivers that are down, or of a sender that
    # restarted with its initial range.
    restart = None if down is None else crash + down
    faults = Faults(loss=loss, crashes=(Crash(n - 1, crash, restart),))
    s = replace(random_scenario(n, seed=seed, schedule=kind, policy="safe", steps=80),
                faults=faults)
    assert unexplained_losses(simulate(s)) == []


def unexplained_losses(t: Trace) -> list[Edge]:
    """The lost edges of ``t`` outside the classes no policy can keep under faults
    (docs/policies.md 4.2): to a receiver whose previous delivery was dropped (never
    acked), to a receiver that is down, or of a sender that was down since its previous
    transmission (it restarted with its initial range)."""
    prev = previous_send(t.sent)
    out = []
    for e in lost_edges(t):
        acked = t.delivered[prev[e.step, e.sender], e.sender, e.receiver]
        restarted = not t.up[prev[e.step, e.sender]:e.step, e.sender].all()
        if acked and t.up[e.step, e.receiver] and not restarted:
            out.append(e)
    return out


def pull_apart(p0: tuple[float, float], x: float, theta: float, gamma: float, T: float,
               delta: int) -> Scenario:
    """docs/policies.md section 5's worst case at any scale and place: agent 0 at p0 with
    u = 0 transmits at 0 and delta to agent 1, x away along theta; from step 1 on agent 0 is
    pulled away by agent 2's message (held for ever), and agent 1 from step 0 on by agent 3's.
    Both move apart at full speed: the distance at delta is safe's exact bound."""
    e = np.array([np.cos(theta), np.sin(theta)])
    o = np.asarray(p0)
    at = [o, o + x * e, o - 0.5 * x * e, o + 3.0 * x * e]
    ranges = [x * (1 + 1e-9), 0.1 * x, 0.5 * x, 2.002 * x]
    sends = [At((0, delta)), At((10**6,)), At((1,)), At((0,))]
    agents = tuple(AgentSpec((float(p[0]), float(p[1])), r, s)
                   for p, r, s in zip(at, ranges, sends, strict=True))
    return Scenario(name="pull-apart", steps=delta + 1, T=T, gamma=gamma, seed=0,
                    policy="safe", agents=agents, allow=Allow(no_spanning_tree=True))


@settings(max_examples=150, deadline=None)
@given(st.floats(-6, 9), st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
       st.sampled_from([0.0, np.pi / 2, 2.0]), st.floats(-6, -1),
       st.sampled_from([0.05, 0.1, 0.2, 0.249]), st.integers(2, 8))
def test_safe_keeps_the_worst_case_edge_at_every_scale(
    log_x: float, p0: tuple[float, float], theta: float, log_g: float, T: float, delta: int
) -> None:
    # docs/policies.md 4.1: the distance reaches the bound up to rounding, so the rounding
    # allowance decides; it must scale with the receiver's coordinates, not only the
    # planner's (tests/reproducers/safe-far-rounding.toml: 2e6 away from the origin).
    x = 10.0**log_x
    gamma = x * 10.0**log_g
    t = simulate(pull_apart((p0[0] * x, p0[1] * x), x, theta, gamma, T, delta))
    assert t.delivered[0, 0, 1]
    gap = float(np.hypot(*(t.positions[delta, 0] - t.positions[delta, 1])))
    assert gap >= (x + (2 * delta - 1) * gamma * T) * (1 - 1e-12)  # the bound is attained
    assert lost_edges(t) == []


def silent_team(n: int, seed: int, steps: int, faults: Faults) -> Scenario:
    """Everyone reaches everyone, transmits every step for a while, then falls silent after
    one last transmission (held for ever, from step 60 at the latest for n <= 7); agent 0
    keeps transmitting every 3 steps, its certificate built on ever older messages."""
    base = random_scenario(n, seed=seed, schedule="sync", policy="safe", steps=steps)
    sends = [Every(3, 0)] + [At((*range(20 + 5 * m), 30 + 5 * m)) for m in range(1, n)]
    agents = tuple(replace(a, send=s, range=50.0)
                   for a, s in zip(base.agents, sends, strict=True))
    return replace(base, agents=agents, faults=faults)


@pytest.mark.parametrize("crash", [None, 5, 40, 70])
@pytest.mark.parametrize("n", [3, 5, 7])
def test_safe_certificate_on_messages_held_for_ever(n: int, crash: int | None) -> None:
    # F6/F7 with messages that never expire: agent 0 holds a stale message of every other
    # agent from step 61 on; its ranges fall below gamma T (uncertified, safe cannot plan
    # less than (2 delta - 1) gamma T = 5 gamma T, lemma less than 3 gamma T). A crash and
    # restart of agent 1 (its memory lost) costs no edge of a sender that kept its memory.
    faults = Faults(crashes=() if crash is None else (Crash(1, crash, crash + 10),))
    for seed in range(4):
        t = simulate(silent_team(n, seed, 120, faults))
        alive = alive_table(n, t.steps, faults.crash_triples())
        prev = previous_send(t.sent)
        for e in lost_edges(t):
            restarted = not alive[prev[e.step, e.sender]:e.step, e.sender].all()
            assert not alive[e.step, e.receiver] or restarted, e
        if crash is None:
            assert lost_edges(t) == []
            assert np.nanmax(t.ranges[100:, 0]) < t.scenario.gamma * t.scenario.T
