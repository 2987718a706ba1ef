"""Send policies (docs/semantics.md §5, docs/policies.md section 9): the gap is always in
[1, max_gap] and the row form equals the array form; ``safe`` loses no edge under any send
policy, an erratic one included; the lockstep agents (numpy and scalar) equal the
simulator; the scenario keys fail with one line."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from emu_helpers import assert_traces_equal, run_in_process
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from test_safety import unexplained_losses
from virtual_clock import run_virtual

from rangeswarm.agents.state import ScalarAgentState
from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.engine.steplog import finish
from rangeswarm.model.sendpolicies import (
    BUILTIN,
    RowSend,
    SendInput,
    SendPolicyError,
    SendSpec,
    resolve,
)
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.engines import require_lockstep
from rangeswarm.spec.scenario import (
    Crash,
    Faults,
    Scenario,
    ScenarioError,
    load,
    loads_bytes,
    to_toml,
)
from rangeswarm.study.generate import random_scenario
from rangeswarm.study.sweep import parse_param

ROOT = Path(__file__).parent


def erratic(x: SendInput) -> np.ndarray:
    """A deliberately erratic send policy: a gap anywhere in [1, max_gap] from the low bits
    of every field the agent knows (so that the engines agree only if they fill all alike)."""
    held = np.where(x.held[..., None], x.held_position, 0.0).sum(axis=(1, 2))
    age = np.where(x.held, x.held_age, 0).sum(axis=1)
    acked = np.where(x.reached, x.distance, 0.0).sum(axis=1)
    mix = x.position[:, 0] + x.control[:, 1] + x.range + held + acked
    bits = np.abs(mix * 1e6).astype(np.int64) + 7 * x.step + 3 * age + x.ack_age
    out: np.ndarray = 1 + np.abs(bits) % x.max_gap
    return out


coord = st.floats(-50, 50, allow_nan=False)
small = st.floats(0, 20, allow_nan=False)


@st.composite
def send_rows(draw: st.DrawFn) -> tuple[SendInput, list[RowSend]]:
    """M rows of SendInput and the same rows as RowSend."""
    n = draw(st.integers(2, 6))
    m = draw(st.integers(1, 4))
    k = draw(st.integers(0, 300))
    T = draw(st.floats(0.001, 1.0 / n - 1e-6))
    gamma = draw(st.floats(0.01, 5.0))
    alpha = draw(st.floats(2.0, 4.0))
    max_gap = draw(st.integers(1, 40))
    rows, arrays = [], []
    for _ in range(m):
        pos = (draw(coord), draw(coord))
        u = (draw(st.floats(-gamma, gamma)), draw(st.floats(-gamma, gamma)))
        held_ids = draw(st.lists(st.integers(0, n - 1), unique=True))
        held = {j: (draw(coord), draw(coord), k + 1 + draw(st.integers(0, 5)),
                    k - draw(st.integers(1, 9))) for j in sorted(held_ids)}
        acked = sorted(draw(st.lists(st.integers(0, n - 1), unique=True)))
        dist = [draw(small) for _ in acked]
        ack_k = draw(st.sampled_from([-1, k - 1, k - draw(st.integers(1, 12))]))
        if ack_k < 0:
            acked, dist = [], []
        rows.append(RowSend(n, k, pos, u, draw(small), held, acked, dist, ack_k, T, gamma,
                            alpha, max_gap))
        hmask = np.zeros(n, dtype=np.bool_)
        hpos = np.zeros((n, 2))
        hage = np.zeros(n, dtype=np.int64)
        for j, (x, y, _, at) in held.items():
            hmask[j], hpos[j], hage[j] = True, (x, y), k - at
        reached = np.zeros(n, dtype=np.bool_)
        distance = np.zeros(n)
        reached[acked] = True
        distance[acked] = dist
        arrays.append((pos, u, rows[-1].range, hmask, hpos, hage, reached, distance,
                       k - ack_k if ack_k >= 0 else -1))
    col = list(zip(*arrays, strict=True))
    x = SendInput(
        step=np.full(m, k, dtype=np.int64), position=np.array(col[0]),
        control=np.array(col[1]), range=np.array(col[2]), held=np.array(col[3]),
        held_position=np.array(col[4]), held_age=np.array(col[5]), reached=np.array(col[6]),
        distance=np.array(col[7]), ack_age=np.array(col[8], dtype=np.int64),
        T=np.full(m, T), gamma=np.full(m, gamma), alpha=np.full(m, alpha),
        max_gap=np.full(m, max_gap, dtype=np.int64))
    return x, rows


@settings(max_examples=300, deadline=None)
@given(send_rows())
def test_gap_in_range_and_row_form_equal(case: tuple[SendInput, list[RowSend]]) -> None:
    x, rows = case
    for spec in BUILTIN.values():
        gaps = spec.gaps(x)
        assert gaps.dtype == np.int64
        assert ((gaps >= 1) & (gaps <= x.max_gap)).all()
        assert spec.row is not None
        assert [spec.row_gap(r) for r in rows] == gaps.tolist(), spec.name


def test_every_step_equals_the_agents_own_every_step_tables() -> None:
    s = random_scenario(6, seed=4, schedule="sync", policy="safe", steps=60)
    assert_traces_equal(simulate(replace(s, send_policy="every_step")), simulate(s))


def test_selftriggered_decides_fewer_transmissions_from_the_agents_state() -> None:
    s = replace(random_scenario(8, seed=5, schedule="sync", policy="safe", steps=120),
                send_policy="selftriggered")
    trace = simulate(s)
    assert 0 < trace.sent.sum() < trace.sent.size  # not every step
    gaps = np.concatenate([np.diff(np.flatnonzero(trace.sent[:, i])) for i in range(s.n)])
    assert gaps.min() >= 1 and gaps.max() <= s.max_gap and gaps.max() > 1


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 7), seed=st.integers(0, 2**31), max_gap=st.integers(1, 15),
       send=st.sampled_from(["selftriggered", "test_sendpolicies:erratic"]),
       first=st.sampled_from(["sync", "periodic:1-4", "random:1-5", "at:1-3"]),
       loss=st.sampled_from([0.0, 0.2]))
def test_safe_loses_no_acked_edge_under_any_send_policy(
        n: int, seed: int, max_gap: int, send: str, first: str, loss: float) -> None:
    s = random_scenario(n, seed=seed, schedule=first, policy="safe", steps=80)
    s = replace(s, send_policy=send, max_gap=max_gap, faults=Faults(loss=loss))
    trace = simulate(s)
    if loss == 0.0:
        assert trace.lost.sum() == 0
    # every acked receiver is in range at the sender's next transmission (docs/policies.md
    # 4.2: a loss may cost an edge only to a receiver whose delivery was dropped)
    acked = np.zeros((n, n), dtype=np.bool_)
    for k in range(s.steps):
        for i in np.flatnonzero(trace.sent[k]):
            assert not (acked[i] & ~_in_range(trace, k, i)).any(), (k, i)
            acked[i] = trace.delivered[k, i]


def _in_range(trace, k: int, i: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Who lies within i's step-k range (the geometric delivery test)."""
    pos = trace.positions[k]
    return np.hypot(*(pos - pos[i]).T) <= trace.ranges[k, i]


def agents_equal_the_simulator(s: Scenario, send: str, ref: Trace, tmp_path: Path) -> None:
    """In-process lockstep agents, numpy and (for a built-in send policy) scalar, give the
    simulator's trace ``ref``."""
    makers = [None, ScalarAgentState] if resolve(send) in BUILTIN.values() else [None]
    for i, make in enumerate(makers):
        out = tmp_path / f"run{i}"
        if make is None:
            run_in_process(s, out)
        else:
            run_in_process(s, out, make=make)
        assert_traces_equal(finish(out, {"engine": "in-process"}), ref)


@pytest.mark.parametrize("send", ["selftriggered", "test_sendpolicies:erratic"])
def test_lockstep_agents_equal_the_simulator(send: str, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT))
    s = replace(random_scenario(6, seed=21, schedule="random:1-3", policy="safe", steps=90),
                send_policy=send, max_gap=7)
    ref = simulate(s)
    agents_equal_the_simulator(s, send, ref, tmp_path)


# agent 4 transmits at 1 and announces 6 (selftriggered, its receivers far): restarted at
# 4, it waits for 6; agent 1 crashes before its first transmission, agent 3 past the step it
# announced, agent 2 for good
SEND_CRASH = replace(
    random_scenario(5, seed=3, schedule="random:1-3", policy="safe", steps=60),
    send_policy="selftriggered", max_gap=6,
    faults=Faults(crashes=(Crash(1, 0, 4), Crash(4, 2, 4), Crash(3, 20, 35), Crash(2, 40))))


def first_sends_after_restarts(s: Scenario, sent: np.ndarray) -> list[tuple[int, int, int]]:
    """(agent, restart step, its first transmission from then on: -1 if none)."""
    out = []
    for c in s.faults.crashes:
        if c.restart is not None and c.restart < s.steps:
            after = np.flatnonzero(sent[c.restart:, c.agent])
            out.append((c.agent, c.restart, c.restart + int(after[0]) if after.size else -1))
    return out


def test_a_restarted_agent_keeps_the_step_it_announced() -> None:
    # docs/semantics.md 6: the first transmission after a restart is the later of the
    # restart step and the next_k of the agent's last transmission (4 -> 6 here)
    t = simulate(SEND_CRASH)
    assert first_sends_after_restarts(SEND_CRASH, t.sent) == [(1, 4, 4), (4, 4, 6), (3, 35, 35)]
    assert np.flatnonzero(t.sent[:8, 4]).tolist() == [0, 1, 6, 7]
    assert unexplained_losses(t) == []


@pytest.mark.parametrize("send", ["selftriggered", "test_sendpolicies:erratic"])
def test_lockstep_agents_equal_the_simulator_with_crashes(send: str, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """A crash drops the agent's state, a restart resumes a fresh one with what the channel
    tells it (emu_helpers.run_in_process, through the channel's FaultDriver)."""
    monkeypatch.syspath_prepend(str(ROOT))
    s = replace(SEND_CRASH, send_policy=send, max_gap=7,
                faults=Faults(loss=0.1, crashes=(*SEND_CRASH.faults.crashes, Crash(0, 50, 53))))
    ref = simulate(s)
    assert any(first > restart for _, restart, first in first_sends_after_restarts(s, ref.sent))
    agents_equal_the_simulator(s, send, ref, tmp_path)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(2, 7), seed=st.integers(0, 2**31), max_gap=st.integers(1, 12),
       send=st.sampled_from(["selftriggered", "test_sendpolicies:erratic"]),
       first=st.sampled_from(["sync", "periodic:1-4", "random:1-5", "at:1-3"]),
       loss=st.sampled_from([0.0, 0.2]), agent=st.integers(0, 6), crash=st.integers(0, 70),
       down=st.integers(0, 10))
@example(n=5, seed=33, max_gap=8, send="test_sendpolicies:erratic", first="random:1-5",
         loss=0.0, agent=0, crash=11, down=2)  # announced 14, restart 13: it waits
def test_safe_with_a_send_policy_and_crashes_loses_only_what_no_policy_can_keep(
        n: int, seed: int, max_gap: int, send: str, first: str, loss: float, agent: int,
        crash: int, down: int) -> None:
    # docs/policies.md 9.1 and 4.2: every lost edge is to a dropped (unacked) or down
    # receiver, or of the restarted sender; and the restarted agent transmits first at the
    # later of its restart and the step it announced, which is the crash-free run's first
    # transmission from the crash on (the runs are equal before it)
    i, steps = agent % n, 80
    restart = None if down == 0 else min(crash + down, steps)  # 0: down for good
    base = replace(random_scenario(n, seed=seed, schedule=first, policy="safe", steps=steps),
                   send_policy=send, max_gap=max_gap, faults=Faults(loss=loss))
    s = replace(base, faults=Faults(loss=loss, crashes=(Crash(i, crash, restart),)))
    t = simulate(s)
    assert unexplained_losses(t) == []
    assert not t.sent[crash:restart, i].any()
    if restart is not None and restart < steps:
        free = np.flatnonzero(simulate(base).sent[crash:, i]) + crash
        want = max(restart, int(free[0])) if free.size else steps
        got = np.flatnonzero(t.sent[restart:, i]) + restart
        assert (int(got[0]) if got.size else steps) == min(want, steps)


def test_a_batch_equals_its_scenarios_alone() -> None:
    scenarios = [replace(random_scenario(5, seed=t, schedule="sync", policy="safe", steps=50),
                         send_policy="selftriggered", max_gap=3 + t) for t in range(3)]
    for trace, s in zip(simulate_batch(scenarios), scenarios, strict=True):
        assert_traces_equal(trace, simulate(s))


def test_scenario_keys_round_trip_and_bad_values_fail_in_one_line() -> None:
    s = replace(random_scenario(3, seed=1, policy="safe", steps=10),
                send_policy="selftriggered", max_gap=4)
    back = loads_bytes(to_toml(s).encode(), "x.toml")
    assert (back.send_policy, back.max_gap) == ("selftriggered", 4)
    with pytest.raises(ScenarioError, match=r"^policy.send: unknown send policy 'often'"):
        replace(s, send_policy="often")
    with pytest.raises(ScenarioError, match=r"^policy.max_gap: must be >= 1"):
        replace(s, max_gap=0)
    crashing = replace(s, faults=Faults(crashes=(Crash(agent=0, step=2, restart=5),)))
    assert simulate(crashing).up[2:5, 0].sum() == 0  # taken now (issue 24): no refusal
    require_lockstep(crashing, "the lockstep clock")
    text = to_toml(s).replace("max_gap = 4", "max_gap = 4\nevery = 2")
    with pytest.raises(ScenarioError, match="every"):
        loads_bytes(text.encode(), "x.toml")


def test_a_bad_gap_is_an_error_naming_the_policy() -> None:
    s = replace(random_scenario(3, seed=2, policy="safe", steps=10), max_gap=3)
    x = SendInput(step=np.zeros(1, dtype=np.int64), position=np.zeros((1, 2)),
                  control=np.zeros((1, 2)), range=np.ones(1), held=np.zeros((1, 3), bool),
                  held_position=np.zeros((1, 3, 2)), held_age=np.zeros((1, 3), np.int64),
                  reached=np.zeros((1, 3), bool), distance=np.zeros((1, 3)),
                  ack_age=np.full(1, -1), T=np.full(1, s.T), gamma=np.ones(1),
                  alpha=np.full(1, 2.0), max_gap=np.full(1, s.max_gap))
    for bad, what in ((lambda x: np.array([4]), "outside"), (lambda x: np.array([0]), "outside"),
                      (lambda x: np.array([1.5]), "non-integer"),
                      (lambda x: np.array([1, 2]), "shape")):
        with pytest.raises(SendPolicyError, match=f"send policy 'bad' .*{what}"):
            SendSpec("bad", bad, None).gaps(x)


def test_sweep_takes_the_send_policy_as_a_parameter() -> None:
    assert parse_param("policy.send=schedule,selftriggered") == \
        ("send", ["schedule", "selftriggered"])
    assert parse_param("policy.max_gap=5,10") == ("max_gap", [5, 10])


def drifting_paper() -> Scenario:
    """The paper's team, 200 steps, safe_rt and selftriggered, on drifting clocks."""
    paper = replace(load("paper"), steps=200).with_policy("safe_rt")
    drifts = (0.0, 0.011, -0.013, 0.017)
    return replace(paper, send_policy="selftriggered", agents=tuple(
        replace(a, drift=d) for a, d in zip(paper.agents, drifts, strict=True)))


def test_realtime_agents_decide_their_sends_too() -> None:
    """The real-time agents (virtual clock, drifting clocks): selftriggered with safe_rt
    completes, converges, keeps every edge and transmits less than every step."""
    s = drifting_paper()
    w = run_virtual(s)
    assert w.final and w.completed == 200
    assert np.ptp(w.positions[200], axis=0).max() < 1e-3
    assert w.lost.sum() == 0
    assert 0 < w.sent.sum() < w.sent.size


def test_stress_trials_compares_send_policies_on_the_same_trials() -> None:
    import rangeswarm as rs

    study = rs.stress_trials(5, 4, schedule="sync", policies="safe", steps=60, seed=3,
                             param={"policy.send": ["schedule", "selftriggered"]})
    rows = study.rows()
    assert {r["send"] for r in rows} == {"schedule", "selftriggered"}
    by = {(r["send"], r["trial"]): r for r in rows}
    for t in range(4):
        assert by[("schedule", t)]["trial_seed"] == by[("selftriggered", t)]["trial_seed"]
        assert by[("schedule", t)]["transmissions"] == 5 * 60
        assert 0 < by[("selftriggered", t)]["transmissions"] <= 5 * 60
        assert by[("selftriggered", t)]["lost_edges"] == 0
    assert rs.stress_trials(5, 2, schedule="sync", policies="safe", steps=30,
                            send="selftriggered", max_gap=3).rows()[0]["max_gap"] == 3


def test_realtime_agents_restart_at_the_step_they_announced() -> None:
    """The real-time clock's crashes under a send policy (virtual clock, the channel's
    RtService, no start-up delay): agent 0, killed at its own step 3 after announcing 9 and
    restarted at 5, transmits first at 9 (the crash-free run's next step: both runs are
    equal until the crash); every lost edge falls in a crash window (a down receiver, or a
    restarted sender's first transmissions); the team converges."""
    s = drifting_paper()
    crashes = (Crash(0, 3, 5), Crash(1, 40, 50), Crash(3, 100))
    w = run_virtual(replace(s, faults=Faults(crashes=crashes)))
    free = run_virtual(s)
    assert w.final and np.ptp(w.positions[200, :3], axis=0).max() < 1e-3
    announced = int(np.flatnonzero(free.sent[3:, 0])[0]) + 3
    assert announced == 9 and np.flatnonzero(w.sent[:12, 0]).tolist()[:3] == [0, 1, 9]
    # agent 1 announced 40, its crash step (the run with agent 0's crash alone says so: it
    # equals this one until 40): it transmits at its restart; agent 3 never again
    first = run_virtual(replace(s, faults=Faults(crashes=crashes[:1])))
    assert first.sent[40, 1] and w.sent[50, 1]
    assert not w.sent[40:50, 1].any() and not w.sent[100:, 3].any()
    windows = [(c.step, (c.restart or s.steps) + s.max_gap) for c in crashes]
    for k in np.flatnonzero(w.lost.sum(axis=1)):
        assert any(a <= k <= b for a, b in windows), k
