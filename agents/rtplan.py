"""Planning from an ack that came back after the agent acted (real-time clock only).

Under the real-time clock an agent acts half a period after its tick, and the ack of its
transmission may come later. A policy that ``plans_without_ack`` (``safe_rt``) has then
planned from its missing-ack rule; ``Pending`` keeps what that plan was made of (the own
step k, r_i[k], u_i[k], delta, d_k), and when the ack of step k arrives before the next
transmission, ``replan`` plans again from it (the ack's bound holds whenever it is computed:
docs/policies.md, section 8) with nothing held or heard, which only widens ``safe``'s
bounds. Both plans bound every receiver of that transmission; the agent keeps the smaller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rangeswarm.model import scalar
from rangeswarm.model.policies import PlanInput, PolicySpec
from rangeswarm.wire.realtime import RtAck


@dataclass(frozen=True)
class Pending:
    """A plan made without the ack of the own step ``k``."""

    k: int
    position: np.ndarray  # r_i[k]
    control: np.ndarray  # u_i[k], a (1, 2) row
    delta: int
    range: float  # d_k, the range transmitted with at k
    announced: float | None = None  # the bound announced at k (a policy that announces)


def replan(policy: PolicySpec, p: Pending, ack: RtAck, n: int, initial_range: float,
           T: float, gamma: float, extra: dict[str, np.ndarray]) -> float:
    """The policy's range from the ack of ``p.k`` (one row, ack_age 0)."""
    reached = np.zeros((1, n), dtype=np.bool_)
    distance = np.zeros((1, n))
    reached[0, ack.receivers] = True
    distance[0, ack.receivers] = ack.distance
    nothing = np.zeros((1, n), dtype=np.bool_)
    own: dict[str, np.ndarray] = {}
    if p.announced is not None:  # the own bound of step k, the receivers' from this ack
        bound = np.full((1, n), gamma)
        if ack.bound is not None:
            bound[0, ack.receivers] = ack.bound
        own = {"announced": np.array([p.announced]), "team_bound": bound}
        if ack.steps is not None and "seen_step" in extra:  # F8'': the steps measured
            seen = extra["seen_step"].copy()
            np.maximum.at(seen[0], ack.receivers, ack.steps)
            own["seen_step"] = seen
    plan = PlanInput(
        reached=reached, distance=distance, control=p.control, delta=np.array([p.delta]),
        range=np.array([p.range]), initial_range=np.array([initial_range]),
        T=np.array([T]), gamma=np.array([gamma]), position=p.position[None, :],
        heard=nothing, heard_position=np.zeros((1, n, 2)), held=nothing,
        held_position=np.zeros((1, n, 2)), held_age=np.zeros((1, n), dtype=np.int64),
        **(extra | {"ack_age": np.zeros(1, dtype=np.int64), "ack_position": p.position[None, :],
                    "step": np.array([p.k])} | own))
    return float(policy.ranges(plan)[0])


def scalar_policy(policy: PolicySpec) -> bool:
    """Whether a real-time agent may plan by the policy's row form: it has one, and it
    plans the real-time rows (``realtime_row``: ``safe_rt``, ``safe_ann``) or is the
    policy's own law there (not a ``lockstep_as`` twin of a real-time law, nor one that
    ``plans_without_ack``)."""
    return policy.row is not None and (policy.realtime_row or (
        policy.lockstep_as is None and not policy.plans_without_ack))


class Held(Protocol):
    """What ``row_plan`` reads of an agent (agents.realtime.RtAgent's numpy state)."""

    k: int
    n: int
    held: np.ndarray
    held_until: np.ndarray
    held_step: np.ndarray
    position: np.ndarray
    initial_range: float
    T: float
    gamma: float
    plan: float  # d_k, the range planned for this step's transmission


def row_plan(agent: Held, acked: np.ndarray, distance: np.ndarray, heard: np.ndarray,
             u: np.ndarray, delta: int, rt: dict[str, np.ndarray] | None = None
             ) -> scalar.RowPlan | None:
    """The one-row plan of a real-time agent at its own step k with this step's ack, on
    plain floats: what ``AgentState.plan_next`` gives the policy (held: the messages valid
    at k, with the sender's step as their age's origin; heard: since the last act). None
    when a heard message is no longer held (the row form cannot say it: numpy plans).
    ``rt``: the agent's real-time fields (``RtAgent.plan_extra``), for a row form that
    reads them."""
    k = agent.k
    ids = (agent.held_until > k).nonzero()[0]
    ids_l, heard_l = ids.tolist(), frozenset(heard.tolist())
    if not heard_l.issubset(ids_l):
        return None
    held = {j: (x, y, until, at) for j, (x, y), until, at in zip(
        ids_l, agent.held[ids].tolist(), agent.held_until[ids].tolist(),
        agent.held_step[ids].tolist(), strict=True)}
    ux, uy = u[0].tolist()
    x, y = agent.position.tolist()
    return scalar.RowPlan(agent.n, k, acked.tolist(), distance.tolist(), (ux, uy), delta,
                          agent.initial_range, agent.T, agent.gamma, (x, y), held, heard_l,
                          None if rt is None else rt_row(agent.plan, rt))


def rt_row(d_k: float, rt: dict[str, np.ndarray]) -> scalar.RtRow:
    """The real-time fields of the agent's row (one row of ``PlanInput``'s), on floats."""
    ax, ay = rt["ack_position"][0].tolist()
    bound = rt.get("team_bound")
    announced = rt.get("announced")
    phase, team_phase = rt.get("phase"), rt.get("team_phase")
    return scalar.RtRow(
        d_k, float(rt["latency"][0]), float(rt["drift"][0]), rt["team_drift"][0].tolist(),
        int(rt["step"][0]), rt["seen_step"][0].tolist(), int(rt["ack_age"][0]), (ax, ay),
        None if announced is None else float(announced[0]),
        None if bound is None else bound[0].tolist(),
        None if phase is None else float(phase[0]),
        None if team_phase is None else team_phase[0].tolist())
