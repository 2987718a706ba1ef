"""What one agent knows and does, without any networking (docs/semantics.md §2, one row).

An agent holds only its own position, its schedule, its held messages and its planned
range. ``on_delivery`` is one lockstep step seen from the agent: store the received
messages, compute u_i[k] with the same law as the simulator (one row), move, plan the next
range from the ack, and return the report that opens round k+1.

Two implementations of the same step share ``AgentCore`` (identity, schedule, policy,
report, checks of a delivery): ``AgentState`` calls the numpy laws themselves with a one-row
PlanInput filled exactly like ``rangeswarm.engine.sim`` fills it (any policy, custom dotted
paths included), and ``ScalarAgentState`` their bitwise twin on plain floats
(``rangeswarm.model.scalar``: a policy with a row form in the registry), several times
cheaper per step, which takes its deliveries without numpy (``wire.PlainDelivery``).
``make_state`` picks the scalar one when it can.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from rangeswarm.model import scalar
from rangeswarm.model.faults import resumed_send
from rangeswarm.model.laws import consensus_control
from rangeswarm.model.policies import PlanInput, resolve
from rangeswarm.model.schedules import NO_NEXT, next_after, send_steps
from rangeswarm.model.sendpolicies import RowSend, SendInput
from rangeswarm.model.sendpolicies import resolve as resolve_send
from rangeswarm.spec.scenario import Scenario
from rangeswarm.wire.messages import Delivery, PlainDelivery, Report, Vec

_UNDECIDED = -1  # next_of's value for a transmission whose gap is decided when it comes


class ProtocolError(ValueError):
    """A well-formed message that does not fit the agent's state (wrong step, own id...)."""


def _has(ids: np.ndarray | tuple[int, ...], i: int) -> bool:
    """Whether ``ids`` contain i (a list search: cheaper than numpy on a few ids)."""
    return i in (ids if isinstance(ids, tuple) else ids.tolist())


class AgentCore(ABC):
    """Identity, schedule, planned range and the checks of a delivery; the law is the
    subclass's (``_apply``). ``position`` and ``control`` (u_i[k-1], None before the
    first step) are whatever (x, y) pair the subclass keeps."""

    position: Vec | np.ndarray
    control: Vec | np.ndarray | None
    plain: bool = False  # whether ``_apply`` works on a PlainDelivery (else a Delivery)

    def __init__(self, scenario: Scenario, agent: int) -> None:
        spec = scenario.agents[agent]
        self.agent, self.n, self.steps = agent, scenario.n, scenario.steps
        self.T, self.gamma = scenario.T, scenario.gamma
        self.policy = resolve(scenario.policy)
        self.initial_range = spec.range
        # a send policy decides each next step at the transmission (``report``); the own
        # table then gives the first one only (docs/semantics.md §5)
        self.sender = resolve_send(scenario.send_policy)
        self.max_gap, self.alpha = scenario.max_gap, scenario.energy.alpha
        if self.sender is None:
            self.next_of = next_after(send_steps(spec.send, scenario.seed, agent,
                                                 scenario.steps))
        else:
            first = send_steps(spec.send, scenario.seed, agent, 1)
            self.next_of = {int(first[0]): _UNDECIDED} if first.size else {}
        # the latest ack received: (receivers, distances, the step of its transmission)
        self.send_ack: tuple[Any, Any, int] = ((), (), -1)
        self.k = 0
        self.control = None
        self.plan = spec.range  # range of the next transmission

    @property
    def done(self) -> bool:
        return self.k >= self.steps

    def sends(self, k: int) -> bool:
        return k < self.steps and k in self.next_of

    def report(self) -> Report:
        """The report opening round k: r_i[k], u_i[k-1], and the step-k transmission."""
        if self.sends(self.k):
            return Report(self.agent, self.k, self.position, self.control, self.plan,
                          self.next_step(self.k))
        return Report(self.agent, self.k, self.position, self.control)

    def next_step(self, k: int) -> int:
        """The step after k at which the agent transmits next (it transmits at k): its
        table's, or the send policy's decision, made once, here, at the transmission."""
        nxt = self.next_of[k]
        if nxt == _UNDECIDED:
            assert self.sender is not None
            nxt = self.next_of[k] = k + self._gap(k)
            for old in [j for j in self.next_of if j < k]:  # used: keep the dict small
                del self.next_of[old]
            self.next_of[nxt] = _UNDECIDED
        return nxt

    @abstractmethod
    def _gap(self, k: int) -> int:
        """The send policy's gap at the transmission of step k (before its deliveries)."""

    def on_delivery(self, d: Delivery | PlainDelivery) -> Report:
        """Step k: received messages and ack in (a scalar state takes either form); the
        report of round k+1 out."""
        k = self.k
        if self.done or d.k != k:
            raise ProtocolError(f"delivery for step {d.k}, agent is at step {k}")
        sent = self.sends(k)
        if (d.acked is not None) != sent:
            raise ProtocolError(f"step {k}: ack {'missing' if sent else 'for a silent step'}")
        if _has(d.senders, self.agent) or (d.acked is not None and _has(d.acked, self.agent)):
            raise ProtocolError(f"step {k}: own id among senders or receivers")
        if self.plain and isinstance(d, Delivery):  # a packed process's, from its bundle
            d = d.plain()
        if sent and self.sender is not None:
            self.send_ack = (d.acked, d.distance, k)
        self._apply(d, self.next_step(k) if sent else NO_NEXT)
        return self.report()

    @abstractmethod
    def _apply(self, d: Any, next_k: int) -> None:
        """Store the messages, compute u_i[k], plan (if ``next_k`` is a next transmission:
        not NO_NEXT), move; k += 1."""

    def resume(self, k: int, position: np.ndarray, announced: int | None = None) -> None:
        """A fresh process restarting after a crash (rangeswarm.model.faults): at step k at its
        true position, with no memory; it was still while down (u[k-1] = 0) and its next
        transmission uses its initial range. Under a send policy it is also told the
        ``announced`` next_k of its last transmission (None: it had not transmitted) and
        transmits first at ``resumed_send``; its own table goes on otherwise."""
        self.k = k
        self._forget(position)
        if self.sender is not None:
            pending = min(self.next_of, default=NO_NEXT) if announced is None else announced
            first = int(resumed_send(k, pending))
            self.next_of = {} if first == NO_NEXT else {first: _UNDECIDED}

    @abstractmethod
    def _forget(self, position: np.ndarray) -> None:
        """``resume``'s state: the true position, u[k-1] = 0, nothing held."""


class AgentState(AgentCore):
    """The step on the numpy laws themselves, one row (any policy)."""

    position: np.ndarray
    control: np.ndarray | None

    def __init__(self, scenario: Scenario, agent: int) -> None:
        super().__init__(scenario, agent)
        self.position = np.array(scenario.agents[agent].position, dtype=np.float64)
        self.held = np.zeros((self.n, 2))  # held position of each sender
        self.held_until = np.full(self.n, -1, dtype=np.int64)  # valid while step < this
        self.held_step = np.full(self.n, -1, dtype=np.int64)  # the step each was sent at
        # one-row arrays handed to the laws, allocated once
        self._gamma = np.array([self.gamma])
        self._T = np.array([self.T])
        self._d0 = np.array([self.initial_range])
        self._all = np.ones((1, self.n), dtype=np.bool_)
        # PlanInput rows, zero (False) except at the entries of the step being planned
        self._reached = np.zeros((1, self.n), dtype=np.bool_)
        self._distance = np.zeros((1, self.n))
        self._heard = np.zeros((1, self.n), dtype=np.bool_)
        self._delta = np.zeros(1, dtype=np.int64)
        self._range = np.zeros(1)
        self._heard_position = self.held[None]  # r_j[k] at every heard entry (a view)
        self._heard_position.flags.writeable = False
        self._held = np.zeros((1, self.n), dtype=np.bool_)
        self._held_age = np.zeros((1, self.n), dtype=np.int64)
        # extra PlanInput fields of the real-time clock (acked, latency, drifts): none here
        self.plan_extra: dict[str, np.ndarray] = {}

    def _forget(self, position: np.ndarray) -> None:
        self.position = np.array(position, dtype=np.float64)
        self.control = np.zeros(2)
        self.held_until[:] = -1

    def _gap(self, k: int) -> int:
        assert self.sender is not None
        acked, distance, at = self.send_ack
        reached = np.zeros((1, self.n), dtype=np.bool_)
        dist = np.zeros((1, self.n))
        reached[0, acked] = True
        dist[0, acked] = distance
        gap = self.sender.gaps(SendInput(
            step=np.array([k]), position=self.position[None, :],
            control=np.zeros((1, 2)) if self.control is None else self.control[None, :],
            range=np.array([self.plan]), held=(self.held_until > k)[None, :],
            held_position=self.held[None], held_age=(k - self.held_step)[None, :],
            reached=reached, distance=dist, ack_age=np.array([k - at if at >= 0 else -1]),
            T=self._T, gamma=self._gamma, alpha=np.array([self.alpha]),
            max_gap=np.array([self.max_gap])))
        return int(gap[0])

    def _apply(self, d: Delivery, next_k: int) -> None:
        k = self.k
        self.held[d.senders] = d.positions
        self.held_until[d.senders] = d.next_k
        self.held_step[d.senders] = k
        u = self.control_at(k)
        if next_k != NO_NEXT:
            assert d.acked is not None and d.distance is not None
            self.plan_next(d.acked, d.distance, d.senders, u, next_k - k)
        self.advance(u)

    def control_at(self, k: int) -> np.ndarray:
        """u_i[k] as a (1, 2) row, from the held messages still valid at step k.

        The law runs on the held messages only (ids increasing, as the full-width call sums
        them): O(held) instead of O(N), the same bits (tests/test_scale.py)."""
        held = (self.held_until > k).nonzero()[0]
        return consensus_control(self.position[None, :], self.held[None, held],
                                 self._all[:, :held.size], self._gamma)

    def advance(self, u: np.ndarray) -> None:
        """Apply the control row u: move and go to the next step."""
        self.control = u[0]
        self.position = self.position + self.T * u[0]
        self.k += 1

    def plan_next(self, acked: np.ndarray, distance: np.ndarray, heard: np.ndarray,
                  u: np.ndarray, delta: int) -> None:
        """Plan the next range with the policy: ``acked`` receivers at ``distance``, the
        messages ``heard`` this step (their positions just stored in ``held``). The
        PlanInput buffers are reset afterwards; ``held`` and ``held_age`` are filled from the
        held messages valid at the current step."""
        self._delta[0], self._range[0] = delta, self.plan
        np.greater(self.held_until, self.k, out=self._held[0])
        np.subtract(self.k, self.held_step, out=self._held_age[0])
        np.maximum(self._held_age, 0, out=self._held_age)  # a drifting sender may be ahead
        plan = PlanInput(
            reached=self._reached, distance=self._distance, control=u, delta=self._delta,
            range=self._range, initial_range=self._d0, T=self._T, gamma=self._gamma,
            position=self.position[None, :], heard=self._heard,
            heard_position=self._heard_position, held=self._held,
            held_position=self._heard_position, held_age=self._held_age,
            **self.plan_extra,
        )
        self._reached[0, acked] = True
        self._distance[0, acked] = distance
        self._heard[0, heard] = True
        try:
            self.plan = float(self.policy.ranges(plan)[0])
        finally:
            self._reached[0, acked] = False
            self._distance[0, acked] = 0.0
            self._heard[0, heard] = False


class ScalarAgentState(AgentCore):
    """The same step on plain floats (``rangeswarm.model.scalar``), for a policy with a row
    form: bitwise the numbers of ``AgentState`` (tests/test_scalar.py). Held messages are a dict
    sender -> (x, y, valid while step < this, sent at step), kept in increasing sender id
    and pruned of the expired ones every step."""

    position: Vec
    control: Vec | None
    plain = True

    def __init__(self, scenario: Scenario, agent: int) -> None:
        super().__init__(scenario, agent)
        x, y = scenario.agents[agent].position
        self.position = (float(x), float(y))
        self.held: dict[int, tuple[float, float, int, int]] = {}

    def _forget(self, position: np.ndarray) -> None:
        self.position = (float(position[0]), float(position[1]))
        self.control = (0.0, 0.0)
        self.held = {}

    def _gap(self, k: int) -> int:
        assert self.sender is not None
        if self.sender.row is None:
            raise AssertionError(f"send policy {self.sender.name} has no row form")
        acked, distance, at = self.send_ack
        x, y = self.position
        held = {j: h for j, h in self.held.items() if h[2] > k}
        return self.sender.row_gap(RowSend(
            self.n, k, (x, y), self.control or (0.0, 0.0), self.plan, held,
            tuple(acked or ()), tuple(distance or ()), at, self.T, self.gamma, self.alpha,
            self.max_gap))

    def _apply(self, d: PlainDelivery, next_k: int) -> None:
        k = self.k
        held, fresh = self.held, False
        pos = d.positions
        for j, x, y, until in zip(d.senders, pos[0::2], pos[1::2], d.next_k, strict=True):
            fresh = fresh or j not in held
            held[j] = (x, y, until, k)
        if fresh or any(h[2] <= k for h in held.values()):
            # in increasing ids, the messages valid at k only (an expired one stays so)
            held = self.held = {j: held[j] for j in sorted(held) if held[j][2] > k}
        u = scalar.control(self.position, [(h[0], h[1]) for h in held.values()], self.gamma)
        if next_k != NO_NEXT:
            assert d.acked is not None and d.distance is not None
            plan = scalar.RowPlan(self.n, k, d.acked, d.distance, u,
                                  next_k - k, self.initial_range, self.T, self.gamma,
                                  self.position, held)
            self.plan = self.policy.row_range(plan)
        self.control = u
        self.position = (self.position[0] + self.T * u[0], self.position[1] + self.T * u[1])
        self.k = k + 1


def make_state(scenario: Scenario, agent: int, fast: bool = True) -> AgentCore:
    """The agent's state: ``ScalarAgentState`` when the policy has a row form (unless
    ``fast`` is False), else ``AgentState`` (numpy rows: every custom policy)."""
    sender = resolve_send(scenario.send_policy)
    if fast and resolve(scenario.policy).row is not None and (sender is None
                                                             or sender.row is not None):
        return ScalarAgentState(scenario, agent)
    return AgentState(scenario, agent)
