"""Announced motion bounds and ``safe_ann`` (docs/policies.md, section 8.7): each step of
the proof on generated inputs (F11 kept announcements bound the motion, F12 the planner's
own move, F13 the channel's check counts exactly the broken ones, the theorem's chain), the
wire field and its hostile values, and whole real-time runs of the production drivers on a
virtual clock (tests/virtual_clock.py): inside the model nothing is lost and nothing is
counted; an agent that breaks its announcements is counted, and every loss it causes is
explained by the count."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rtmodel import late_losses_are_explained, replay, team

from rangeswarm.agents.realtime import RtAgent
from rangeswarm.engine.rtassume import RtAssumptions
from rangeswarm.engine.sim import simulate
from rangeswarm.model import announce
from rangeswarm.model.announce import HORIZON, Commitments, allowed, moves
from rangeswarm.model.policies import BUILTIN, PlanInput, safe_ann, safe_rt
from rangeswarm.model.timing import window_steps, window_steps_seen
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.messages import WireError
from rangeswarm.wire.realtime import RtAck, RtReport, decode_incoming, decode_report

GAMMA, T = 1.0, 0.1

# ------------------------------------------------------------------ the agent's side


def walk(wanted: list[tuple[float, float]], gamma: float = GAMMA
         ) -> tuple[np.ndarray, list[float], list[float]]:
    """An agent that announces and keeps: positions r[0..n], its announcements a[m] and the
    clips c(t), for the unclipped controls ``wanted``."""
    c = Commitments(gamma)
    r = [np.array([0.3, -1.7])]
    made, clips = [], []
    for t, u in enumerate(wanted):
        made.append(c.announce(t))
        clips.append(c.bound_at(t))
        v = c.clip(t, np.array([u]))
        r.append(r[-1] + T * v[0])
    return np.array(r), made, clips


controls = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(controls, st.floats(0.05, 2.0))
def test_f11_kept_announcements_bound_the_motion(wanted: list[tuple[float, float]],
                                                 gamma: float) -> None:
    """F11: for every m and w, ||r[m + w] - r[m]|| <= moves(w, a[m]); and a bound never
    covers a step of an earlier, smaller one (c(t) <= a[m] for t in m .. m + W - 1)."""
    wanted = [(x * gamma, y * gamma) for x, y in wanted]
    r, made, clips = walk(wanted, gamma)
    for m in range(len(made)):
        assert all(clips[t] <= made[m] for t in range(m, min(len(clips), m + HORIZON)))
        for w in range(len(made) - m + 1):
            gap = float(np.hypot(*(r[m + w] - r[m])))
            assert gap <= float(moves(np.array(w), made[m], gamma, T)) * (1 + 1e-12) + 1e-15


@settings(max_examples=200, deadline=None)
@given(controls, st.integers(1, 12))
def test_f12_the_own_move_after_k(wanted: list[tuple[float, float]], delta: int) -> None:
    """F12: from r[k+1] to r[k + delta] the agent moves at most moves(delta - 1, a[k],
    after=1): a[k] covers only W - 1 of those steps (found by this test: W was counted)."""
    r, made, _ = walk(wanted + [(2.0, 2.0)] * delta)
    for k in range(len(wanted)):
        gap = float(np.hypot(*(r[k + delta] - r[k + 1])))
        bound = float(moves(np.array(delta - 1), made[k], GAMMA, T, after=1))
        assert gap <= bound * (1 + 1e-12) + 1e-15


def test_announcements_shrink_and_grow_only_w_steps_later() -> None:
    _, made, clips = walk([(0.01, 0.0)] * 20 + [(5.0, 0.0)] * 20)
    assert made[0] == GAMMA and made[19] == pytest.approx(0.02)
    assert clips[20 + HORIZON - 2] == pytest.approx(0.02)  # still the small ones
    assert clips[20 + HORIZON] == GAMMA  # the need of step 20, announced at 21, kept at 21+W-1


# ------------------------------------------------------------------ the channel's check


@settings(max_examples=200, deadline=None)
@given(controls, st.data())
def test_f13_the_channel_counts_exactly_the_broken_announcements(
        wanted: list[tuple[float, float]], data: st.DataObject) -> None:
    """F13: reports of an agent that keeps its announcements, some of them skipped, are
    never counted; one step moved beyond its clip by more than the tolerance is, at the
    next report that arrives."""
    r, made, clips = walk(wanted)
    n = len(wanted)
    arrive = sorted(set(data.draw(st.lists(st.integers(1, n), max_size=n))) | {n})
    breaks = data.draw(st.none() | st.integers(0, n - 1))
    if breaks is not None:  # step ``breaks`` went 1e-6 farther than its clip allowed
        r = r.copy()
        r[breaks + 1:] += np.array([1e-6 + T * clips[breaks], 0.0]) - (r[breaks + 1] - r[breaks])
    s = team(0, 2, "sync", "safe_ann", n, 1.0, 0.0)
    s = dataclasses.replace(s, gamma=GAMMA, T=T)
    a = RtAssumptions(s, 1.0)
    a.moved(0, 0, 0, r[0], r[0], made[0])
    last = 0
    for k in arrive:
        a.moved(0, last, k, r[last], r[k], made[k] if k < n else None)
        last = k
    counted = a.counts["broken_announcements"]
    if breaks is None:
        assert counted == 0
    else:
        # counted iff the announcements of the report that covers the break arrived: the
        # first report after it is the one flagged
        if arrive == list(range(1, n + 1)):
            assert counted == 1  # every report in: the one break, once
        if counted:
            assert counted == 1
            flagged = int(np.flatnonzero(a.violated[:, 0])[0])
            assert flagged == min(k for k in arrive if k > breaks)


def test_allowed_uses_gamma_where_nothing_arrived() -> None:
    bounds = np.full(20, np.nan)
    bounds[3] = 0.2
    assert allowed(bounds, 0, 3, GAMMA, T) == pytest.approx(3 * GAMMA * T)
    assert allowed(bounds, 3, 5, GAMMA, T) == pytest.approx(2 * 0.2 * T)
    assert allowed(bounds, 3 + HORIZON, 4 + HORIZON, GAMMA, T) == pytest.approx(GAMMA * T)


# ------------------------------------------------------------------ F8'': the ack's step


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2),
       st.floats(0.0, 3.0), st.integers(1, 6), st.floats(0.0, 1.0),
       st.floats(0.0, 1.0, exclude_max=True), st.floats(0.0, 1.0, exclude_max=True))
def test_f8_seen_with_the_acks_step(seed: int, d_i: float, d_j: float, l_periods: float,
                                    delta: int, skew: float, p_i: float, p_j: float) -> None:
    """F8'': the ack names m1, the step of j its distance was measured at; with it as the
    step seen, window_steps_seen still bounds m2 - m1 (reports within [due, due + L],
    due at (m + P) T (1 + D), i's step taken as k + P_i)."""
    rng = np.random.default_rng(seed)
    L = l_periods * T
    m = np.arange(200)
    arrival_j = (m + p_j) * T * (1 + d_j) + rng.uniform(0.0, 1.0, m.size) * L
    k = int(rng.integers(0, 100))
    a1 = (k + p_i) * T * (1 + d_i) + skew * L
    a2 = (k + delta + p_i) * T * (1 + d_i) + float(rng.uniform(0.0, 1.0)) * L
    m1 = int(m[arrival_j <= a1].max(initial=0))
    m2 = int(m[arrival_j <= a2].max(initial=0))
    assert m2 - m1 <= int(window_steps_seen(k + p_i, delta, d_i, d_j, L, T, m1, p_j))
    assert int(window_steps_seen(k + p_i, delta, d_i, d_j, L, T, m1, p_j)) <= \
        int(window_steps(delta, d_i, d_j, L, T))


# ------------------------------------------------------------------ the law


def ann_plan(dist: float, u: tuple[float, float], delta: int, a_i: float, b_j: float,
             latency: float, ack_age: int = 0) -> PlanInput:
    n = 2
    r = np.array([[False, True]])
    return PlanInput(
        reached=r, distance=np.where(r, dist, 0.0), control=np.array([u]),
        delta=np.array([delta]), range=np.array([dist + 1.0]), initial_range=np.array([3.5]),
        T=np.array([T]), gamma=np.array([GAMMA]), position=np.array([[0.5, -0.25]]),
        heard=np.zeros((1, n), bool), heard_position=np.zeros((1, n, 2)),
        held=np.zeros((1, n), bool), held_position=np.zeros((1, n, 2)),
        held_age=np.zeros((1, n), np.int64), ack_age=np.array([ack_age]),
        ack_position=np.array([[0.5, -0.25]]), latency=np.array([latency]),
        drift=np.zeros(1), team_drift=np.zeros((1, n)), step=np.array([10]),
        seen_step=np.full((1, n), -1), announced=np.array([a_i]),
        team_bound=np.array([[GAMMA, b_j]]))


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.0, 1.0), st.floats(0, 6.3), st.integers(1, 12),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 0.3), st.data())
def test_theorem_chain_safe_ann_bounds_every_kept_motion(
        dist: float, speed: float, angle: float, delta: int, a_i: float, b_j: float,
        latency: float, data: st.DataObject) -> None:
    """The theorem's chain on generated motions: i's first step T u_i[k], then delta - 1
    steps within its announcement a_i; j, at dist from r_i[k] at the judgement, moves up
    to F8's window w of steps within its announcement b_j (gamma beyond W); the distance at
    the next judgement is within safe_ann's range, which is at most safe_rt's."""
    u = (speed * a_i * np.cos(angle), speed * a_i * np.sin(angle))
    p = ann_plan(dist, u, delta, a_i, b_j, latency)
    d = float(BUILTIN["safe_ann"].ranges(p)[0])
    assert d <= float(safe_rt(p)[0])
    w = int(window_steps(delta, 0.0, 0.0, latency, T))
    ri = p.position[0] + T * np.array(u)
    for s in range(delta - 1):
        ri = ri + T * (a_i if s < HORIZON - 1 else GAMMA) * unit(data)
    rj = p.position[0] + dist * unit(data)
    for s in range(w):
        rj = rj + T * (b_j if s < HORIZON else GAMMA) * unit(data)
    assert float(np.hypot(*(ri - rj))) <= d


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.0, 1.0), st.integers(1, 12), st.integers(1, 6),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 0.3), st.booleans(),
       st.data())
def test_theorem_chain_without_the_ack(dist: float, speed: float, delta: int, age: int,
                                       a_i: float, b_j: float, latency: float,
                                       tracked: bool, data: st.DataObject) -> None:
    """The missing-ack lines on generated motions. A (``tracked`` False, no ack ever):
    j within d_k of r_i[k] moves F8's window at gamma. B (the latest ack, ``age`` steps
    old, reached everyone; d_k huge so that A does not bind): j at the acked distance from
    r_i[k_a] moves the window of delta + age steps within its announcement then."""
    p = ann_plan(dist, (0.0, 0.0), delta, a_i, b_j, latency, age if tracked else -1)
    i_k = p.position[0]
    k_a = i_k + T * age * a_i * unit(data)  # where i was at the old ack (it moved since)
    u = speed * a_i * unit(data)
    p = dataclasses.replace(p, control=u[None, :], ack_position=k_a[None, :],
                            range=np.array([1e6 if tracked else dist]),
                            reached=p.reached if tracked else np.zeros((1, 2), bool))
    d = float(BUILTIN["safe_ann"].ranges(p)[0])
    ri = i_k + T * u
    for s in range(delta - 1):
        ri = ri + T * (a_i if s < HORIZON - 1 else GAMMA) * unit(data)
    if tracked:
        rj = k_a + dist * unit(data)
        steps, bound = int(window_steps(delta + age, 0.0, 0.0, latency, T)), b_j
    else:
        rj = i_k + dist * unit(data)
        steps, bound = int(window_steps(delta, 0.0, 0.0, latency, T)), GAMMA
    for s in range(steps):
        rj = rj + T * (bound if s < HORIZON else GAMMA) * unit(data)
    assert float(np.hypot(*(ri - rj))) <= d


def unit(data: st.DataObject) -> np.ndarray:
    a = data.draw(st.floats(0, 6.3))
    return np.array([np.cos(a), np.sin(a)])


def test_safe_ann_falls_to_the_rounding_slack_when_still() -> None:
    p = ann_plan(0.0, (0.0, 0.0), 3, 0.0, 0.0, 0.1)
    assert safe_ann(p)[0] == pytest.approx(1e-10 * (1 + 0.5), rel=1e-6)
    # with gamma everywhere, it is safe_rt's bound
    q = ann_plan(0.3, (0.1, 0.0), 3, GAMMA, GAMMA, 0.1)
    assert safe_ann(q)[0] == pytest.approx(safe_rt(q)[0], rel=1e-12)


def test_simulator_safe_ann_equals_safe() -> None:
    s = team(3, 6, "random:1-5", "safe", 100, 1.0, 0.0)
    a, b = simulate(s), simulate(s.with_policy("safe_ann"))
    assert np.array_equal(a.ranges, b.ranges, equal_nan=True)


# ------------------------------------------------------------------ the wire


def test_the_bound_on_the_wire() -> None:
    rep = RtReport(1, 3, 0.5, np.array([1.0, 2.0]), bound=0.25)
    assert decode_report(rep.to_wire(), 4, 10).bound == 0.25
    assert decode_report(dataclasses.replace(rep, bound=None).to_wire(), 4, 10).bound is None
    ack = RtAck(3, np.array([0, 2]), np.array([0.5, 0.7]), np.array([0.1, 1.0]),
                np.array([2, 4]))
    got = decode_incoming(ack.to_wire(), 4, 10)
    assert isinstance(got, RtAck) and got.bound is not None and got.steps is not None
    assert got.bound.tolist() == [0.1, 1.0] and got.steps.tolist() == [2, 4]
    a = msgpack.unpackb(ack.to_wire())
    for bad, kind in (([2, -1], "invalid"), ([2, 11], "invalid"), ([2, 1.5], "wrong_type"),
                      ([2], "wrong_type"), (3, "wrong_type")):
        with pytest.raises(WireError) as exc:
            decode_incoming(msgpack.packb(a | {"m": bad}), 4, 10)
        assert exc.value.kind == kind, bad


@pytest.mark.parametrize(("value", "kind"), [(-0.1, "invalid"), (float("nan"), "non_finite"),
                                             (float("inf"), "non_finite"), ("1", "wrong_type"),
                                             (True, "wrong_type"), ([1.0], "wrong_type")])
def test_hostile_bounds_are_refused(value: object, kind: str) -> None:
    m = msgpack.unpackb(RtReport(1, 3, 0.5, np.array([1.0, 2.0])).to_wire())
    with pytest.raises(WireError) as exc:
        decode_report(msgpack.packb(m | {"b": value}), 4, 10)
    assert exc.value.kind == kind
    a = msgpack.unpackb(RtAck(3, np.array([0, 2]), np.array([0.5, 0.7])).to_wire())
    with pytest.raises(WireError) as exc:
        decode_incoming(msgpack.packb(a | {"b": [0.5, value]}), 4, 10)
    assert exc.value.kind == kind
    with pytest.raises(WireError) as exc:
        decode_incoming(msgpack.packb(a | {"b": [0.5]}), 4, 10)
    assert exc.value.kind == "wrong_type"


# ------------------------------------------------------------------ whole runs, replayed


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**16), st.integers(2, 6), st.sampled_from(
    ["sync", "random:1-3", "periodic:1-4", "bursty:2-5"]), st.floats(0.05, 3.0),
    st.sampled_from([0.0, 0.02, 0.05]), st.floats(0.0, 2.0), st.booleans())
def test_replay_within_the_model_loses_nothing(seed: int, n: int, kind: str, lat: float,
                                               drift: float, back: float,
                                               phased: bool) -> None:
    """Generated timelines inside the model, the agents at phases of their own or not:
    nothing counted (no broken announcement either), no edge lost."""
    s = team(seed, n, kind, "safe_ann", 60, lat, drift, phased)
    world = replay(s, seed, back)
    model = world.assume.summary()["realtime_model"]
    assert model["assumptions_held"], model["violations"]
    assert model["window_exceeded"] == 0
    assert int(world.lost.sum()) == 0, model["lost"]


class Breaker(Commitments):
    """From own step ``start`` on, announces a twentieth of gamma and moves at gamma in +x
    whatever it announced."""

    start = 15

    def announce(self, m: int) -> float:
        a = super().announce(m)
        if m >= self.start:
            a = self.made[m] = min(a, 0.05 * self.gamma)
        return a

    def clip(self, t: int, u: np.ndarray) -> np.ndarray:
        honest = super().clip(t, u)
        return np.array([[self.gamma, 0.0]]) if t >= self.start else honest


def breaking(s: Scenario, j: int, fast: bool) -> RtAgent:
    a = RtAgent(s, j, fast)
    if j == 0:
        a.commit = Breaker(s.gamma)
    return a


def test_broken_announcements_are_counted_and_explain_every_loss() -> None:
    """Agent 0 breaks its announcements from step 15 on, every other assumption held: the
    channel counts the breaks, every lost edge is an assumption loss with a counted
    violation, none a law loss."""
    losses = 0
    for seed in range(6):
        s = team(seed, 5, ("sync", "random:1-3")[seed % 2], "safe_ann", 60, 1.0, 0.02)
        world = replay(s, seed, 0.3, agent=breaking)
        model = world.assume.summary()["realtime_model"]
        v = model["violations"]
        assert v["broken_announcements"] > 0
        assert sum(v.values()) == v["broken_announcements"]  # nothing else broke
        assert model["lost_edges"]["law"] == 0, model["lost"]
        assert model["lost_without_violation"] == 0
        assert model["lost_edges"]["assumption"] == int(world.lost.sum())
        losses += int(world.lost.sum())
    assert losses > 0  # the breaks did cost edges: the checks above are not vacuous


def test_the_breaker_loses_edges_under_safe_ann_only_by_its_breaks() -> None:
    """The same run without the breaker loses nothing (the losses above are the breaks')."""
    s = team(0, 5, "sync", "safe_ann", 60, 1.0, 0.02)
    assert int(replay(s, 0, 0.3).lost.sum()) == 0
    assert announce.TOLERANCE < 1e-10  # below the policy's rounding allowance


def test_the_ack_carries_the_receivers_bounds_and_steps() -> None:
    """The channel's ack: per receiver the bound and the own step of the report its
    distance was measured at (gamma and 0 before any report); none while nobody
    announces."""
    from rangeswarm.engine.rtworld import RtWorld

    s = team(0, 3, "sync", "safe_ann", 10, 1.0, 0.0)
    world = RtWorld(s, 1.0)
    here = np.array(s.agents[0].position)
    out = world.on_report(RtReport(0, 0, 0.0, here, range=100.0, next_k=1), 0.0, 0.0)
    ack = out[-1].message
    assert isinstance(ack, RtAck) and ack.bound is None and ack.steps is None
    world.on_report(RtReport(1, 0, 0.0, np.array(s.agents[1].position), bound=0.25), 0.0, 0.0)
    out = world.on_report(RtReport(0, 1, 0.1, here, range=100.0, next_k=2, bound=0.5),
                          0.1, 0.0)
    ack = out[-1].message
    assert isinstance(ack, RtAck) and ack.bound is not None and ack.steps is not None
    assert ack.receivers.tolist() == [1, 2]
    assert ack.bound.tolist() == [0.25, s.gamma] and ack.steps.tolist() == [0, 0]


def test_a_fresh_process_is_not_bound_by_the_killed_ones_announcements() -> None:
    s = team(0, 2, "sync", "safe_ann", 10, 1.0, 0.0)
    r0, r1 = np.zeros(2), np.array([0.5 * s.gamma * s.T, 0.0])
    for forget, counted in ((False, 1), (True, 0)):
        a = RtAssumptions(s, 1.0)
        a.moved(0, 0, 0, r0, r0, 0.0)  # announced: still for W steps
        if forget:
            a.forget(0)
        a.moved(0, 0, 1, r0, r1, None)
        assert a.counts["broken_announcements"] == counted


def test_late_reports_under_safe_ann_are_explained() -> None:
    """Beyond the timing model (half of the reports up to 40 L late) safe_ann loses edges,
    and each loss is explained by a counted violation, none a law loss."""
    late_losses_are_explained("safe_ann", 5, 6)
