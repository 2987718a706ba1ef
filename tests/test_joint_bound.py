"""The joint clairvoyant bound (docs/stress.md, "/joint"): for every lossless trace whose
instants a send policy with that max_gap could have chosen, E >= E_clair >= E_joint; the
dynamic programme equals brute force over every instant sequence; the bound is attained."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_sendpolicies import erratic  # noqa: F401 (loaded here: named below by its path)

from rangeswarm.engine.sim import simulate
from rangeswarm.model.faults import alive_table
from rangeswarm.model.schedules import At, Every, send_steps
from rangeswarm.model.sendpolicies import SendInput
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import AgentSpec, Allow, Crash, Faults, Scenario
from rangeswarm.study.audit import clairvoyant_energy
from rangeswarm.study.generate import random_scenario
from rangeswarm.study.joint import (
    first_sends,
    joint_energies,
    joint_energy,
    joint_energy_many,
    step_costs,
)

SENDS = ["schedule", "every_step", "selftriggered", "test_sendpolicies:erratic"]
TABLES = ["sync", "periodic:1-4", "random:1-5", "at:1-3", "bursty:2-6"]
RTOL = 1e-12  # the two sums add the same terms in different orders


def longest(x: SendInput) -> np.ndarray:
    """A send policy that always waits as long as it may."""
    return np.asarray(x.max_gap, dtype=np.int64)


def table_within_gaps(trace: Trace, gap: int) -> bool:
    """Whether every agent's scheduled table instants (down steps included) start at its
    first transmission, keep gaps <= gap and end within gap of the run's end."""
    s, k = trace.scenario, trace.steps
    first = first_sends(trace)
    for i, a in enumerate(s.agents):
        steps = send_steps(a.send, s.seed, i, k)
        steps = steps[steps < k]
        if first[i] < 0:
            continue
        if steps[0] != first[i] or np.any(np.diff(steps) > gap) or steps[-1] < k - gap:
            return False
    return True


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 7), seed=st.integers(0, 2**31), send=st.sampled_from(SENDS),
       table=st.sampled_from(TABLES), max_gap=st.integers(1, 12),
       policy=st.sampled_from(["safe", "lemma"]), crash=st.sampled_from([None, 5, 30]),
       loss=st.sampled_from([0.0, 0.0, 0.2]))
def test_energy_above_clairvoyant_above_joint(n: int, seed: int, send: str, table: str,
                                              max_gap: int, policy: str, crash: int | None,
                                              loss: float) -> None:
    s = random_scenario(n, seed=seed, schedule=table, policy=policy, steps=60)
    crashes = () if crash is None else (Crash(n - 1, crash, crash + 9 if seed % 2 else None),)
    s = replace(s, send_policy=send, max_gap=max_gap, faults=Faults(loss=loss, crashes=crashes))
    t = simulate(s)
    joint = joint_energy(t)
    assert 0.0 <= joint < np.inf
    covered = send != "schedule" or table_within_gaps(t, max_gap)
    if t.lost.sum() == 0 and covered:
        clair = clairvoyant_energy(t)
        assert t.energy.sum() >= clair * (1 - RTOL)
        assert clair >= joint * (1 - RTOL), (clair, joint)


def brute_force(trace: Trace, gap: int) -> list[float]:
    """Per agent, the cheapest of every instant sequence, each costed from the positions."""
    s, k = trace.scenario, trace.steps
    eps, alpha = s.energy.epsilon, s.energy.alpha
    pos, first = trace.positions, first_sends(trace)
    alive = alive_table(s.n, k, s.faults.crash_triples())
    out = []
    for i in range(s.n):
        if first[i] < 0:
            out.append(0.0)
            continue

        def d(t: int, j: int, i: int = i) -> float:
            return float(np.hypot(*(pos[t, i] - pos[t, j])))

        others = [j for j in range(s.n) if j != i]
        reach = [j for j in others if alive[first[i], j] and d(first[i], j) <= s.agents[i].range]

        def c(t: int, reach: list[int] = reach) -> float:
            return max((d(t, j) for j in reach), default=0.0)

        def cost(prev: int, t: int, i: int = i, others: list[int] = others) -> float:
            if not alive[t, i]:
                return 0.0
            near = [j for j in others if alive[prev, j] and d(prev, j) <= c(prev)]
            far = max((d(t, j) for j in near), default=0.0) if alive[prev, i] else 0.0
            return float(eps * max(c(t), far) ** alpha)

        best = np.inf
        stack = [(int(first[i]), eps * s.agents[i].range ** alpha)]
        while stack:
            t, acc = stack.pop()
            if t >= k - gap:
                best = min(best, acc)
            stack.extend((t + g, acc + cost(t, t + g)) for g in range(1, gap + 1) if t + g < k)
        out.append(float(best))
    return out


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 5), seed=st.integers(0, 2**31), steps=st.integers(1, 9),
       gap=st.integers(1, 4), table=st.sampled_from(TABLES),
       crash=st.sampled_from([None, 0, 2, 4]))
def test_dynamic_programme_equals_brute_force(n: int, seed: int, steps: int, gap: int,
                                              table: str, crash: int | None) -> None:
    s = random_scenario(n, seed=seed, schedule=table, policy="safe", steps=steps)
    crashes = () if crash is None or crash >= steps else (
        Crash(0, crash, min(crash + 2, steps) if seed % 2 else None),)
    t = simulate(replace(s, faults=Faults(crashes=crashes)))
    np.testing.assert_allclose(joint_energies(t, gap), brute_force(t, gap), rtol=1e-12)


def still_line(send: str, steps: int = 23, max_gap: int = 5, middle: tuple[int, ...] = (99,)
               ) -> Trace:
    """Agents at -1, 0, 1: the outer ones reach the middle one at range 1, the middle one
    holds both (its control is exactly 0) and reaches nobody: nobody ever moves."""
    s = Scenario(name="line", steps=steps, T=0.1, gamma=1.0, policy="fixed",
                 allow=Allow(no_spanning_tree=True), send_policy=send, max_gap=max_gap,
                 agents=(AgentSpec((-1.0, 0.0), 1.0, Every(1)),
                         AgentSpec((0.0, 0.0), 0.5, At(middle)),
                         AgentSpec((1.0, 0.0), 1.0, Every(1))))
    return simulate(s)


def test_the_bound_is_attained_by_the_longest_gaps() -> None:
    t = still_line("test_joint_bound:longest")
    assert np.all(t.positions == t.positions[0]) and t.lost.sum() == 0
    count = -(-23 // 5)  # ceil(K / max_gap): instants 0, 5, .., 20
    np.testing.assert_array_equal(t.sent.sum(axis=0), [count, 0, count])
    assert t.energy.sum() == clairvoyant_energy(t) == joint_energy(t) == 2.0 * count
    every = still_line("every_step")
    assert every.energy.sum() == clairvoyant_energy(every) == 2.0 * 23 > joint_energy(every)
    assert joint_energy(every) == joint_energy(t)  # the same trajectory, the same bound


def test_an_agent_that_reaches_nobody_pays_its_first_transmission_only() -> None:
    t = still_line("every_step", middle=(2,))  # the middle one sends from step 2 at 0.5
    assert t.sent[:, 1].sum() == 21 and t.delivered[:, 1].sum() == 0
    np.testing.assert_array_equal(joint_energies(t), [5.0, 0.25, 5.0])
    costs = step_costs(t, 5)
    assert np.all(costs[:, :, 1][np.isfinite(costs[:, :, 1])] == 0.0)


def test_a_crashed_agent_costs_nothing_while_down() -> None:
    t = still_line("schedule")  # every-step tables (crashes need them)
    crashed = simulate(replace(t.scenario, faults=Faults(crashes=(Crash(0, 3, None),))))
    # agent 0 is down from step 3 for good: its first transmission is all it must pay
    assert crashed.sent[:, 0].sum() == 3
    assert joint_energies(crashed)[0] == 1.0
    # down during 3..15: instants there are free, so one paid instant in 18..20 (within 5
    # of the down step 15 and of the end) covers the run
    back = simulate(replace(t.scenario, faults=Faults(crashes=(Crash(0, 3, 16),))))
    far = np.hypot(*(back.positions[18:21, 1] - back.positions[18:21, 0]).T)
    assert far.min() > 1.0  # the middle agent moved, towards agent 2 and away from 0
    assert joint_energies(back)[0] == 1.0 + far.min() ** 2


def test_a_batch_of_traces_gives_each_traces_own_bound() -> None:
    runs = [replace(random_scenario(n, seed=seed, schedule="random:1-5", policy="safe",
                                    steps=steps), max_gap=gap)
            for n, seed, steps, gap in [(3, 1, 30, 4), (3, 2, 30, 4), (3, 3, 30, 6),
                                        (4, 4, 30, 6), (4, 5, 20, 6), (4, 6, 20, 6)]]
    traces = [simulate(s) for s in runs]
    alone = [joint_energy(t) for t in traces]
    assert len(set(alone)) == len(alone)
    for budget in (1, 500, 1 << 22):  # one trace per loop, some, all of a shape
        assert joint_energy_many(traces, budget) == alone
