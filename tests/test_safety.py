"""Each policy's safety claim, checked on generated scenarios and schedules.

What docs/policies.md proves safe must never lose an edge: ``safe`` under any schedule;
``lemma`` and ``alg1`` in the synchronous case. Their intermittent losses are documented
by the reproducers in tests/reproducers/ (test_reproducers.py).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rangeswarm.audit import lost_edges, previous_send
from rangeswarm.faults import alive_table
from rangeswarm.generate import random_scenario
from rangeswarm.policies import PlanInput, lemma, safe
from rangeswarm.scenario import AgentSpec, Allow, Crash, Faults, Scenario, load
from rangeswarm.schedules import At, Every, Random, Schedule
from rangeswarm.sim import simulate, simulate_batch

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
    t = simulate(s)
    alive = alive_table(n, s.steps, faults.crash_triples())
    prev = previous_send(t.sent)
    for e in lost_edges(t):
        acked = t.delivered[prev[e.step, e.sender], e.sender, e.receiver]
        restarted = not alive[prev[e.step, e.sender]:e.step, e.sender].all()
        assert not acked or not alive[e.step, e.receiver] or restarted, e
