"""The vectorized reference simulator: docs/semantics.md §2 step by step, no loop over agents.

``simulate_batch`` advances B independent scenarios of the same team size, step count and
policy in one pass (a leading batch axis); ``simulate`` is the batch of one. Per step it
applies, in order: transmissions at the planned ranges, the delivery rule and energy on the
true positions, the held-message update, the bounded consensus control and the move, and
each transmitter's plan for its next range from its acks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rangeswarm.model.faults import alive_table, dropped_deliveries, resumed_send
from rangeswarm.model.laws import (
    consensus_control,
    delivery,
    pairwise_distances,
    transmit_energy,
)
from rangeswarm.model.policies import PlanInput, resolve
from rangeswarm.model.schedules import NO_NEXT, schedule_table, send_steps
from rangeswarm.model.sendpolicies import SendInput, SendSpec
from rangeswarm.model.sendpolicies import resolve as resolve_send
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.engines import require_lockstep
from rangeswarm.spec.scenario import Scenario

Progress = Callable[[int, int], None]  # (completed steps, total steps)


def heard_positions(pos: np.ndarray, batch_rows: np.ndarray) -> np.ndarray:
    """PlanInput.heard_position for planners of the given batch rows: every row sees its
    scenario's r[k] (only the entries it heard are meaningful). A view for one scenario."""
    if pos.shape[0] == 1:
        view: np.ndarray = np.broadcast_to(pos[0], (batch_rows.size, *pos.shape[1:]))
        return view
    rows: np.ndarray = pos[batch_rows]
    return rows


def planner_rows(table: np.ndarray, bi: np.ndarray, ii: np.ndarray) -> np.ndarray:
    """The planners' (bi, ii) rows of a (B, N, ...) table of what each agent holds: a
    read-only view when the planners are one whole scenario in id order (every agent
    plans), else a copy."""
    if table.shape[0] == 1 and ii.size == table.shape[1]:  # bi == 0, ii == 0..N-1
        view: np.ndarray = table[0].view()
        view.flags.writeable = False
        return view
    rows: np.ndarray = table[bi, ii]
    return rows


def simulate(scenario: Scenario, progress: Progress | None = None) -> Trace:
    """Run one scenario; see ``simulate_batch``."""
    return simulate_batch([scenario], progress)[0]


def simulate_batch(scenarios: Sequence[Scenario], progress: Progress | None = None) -> list[Trace]:
    """Run B scenarios with equal N, steps and policy at once; one Trace per scenario.

    Each returned trace equals what ``simulate`` gives for its scenario alone.
    """
    if not scenarios:
        return []
    first = scenarios[0]
    n, steps, policy_name = first.n, first.steps, first.policy
    for s in scenarios:
        if (s.n, s.steps, s.policy, s.send_policy) != (n, steps, policy_name, first.send_policy):
            raise ValueError("a batch needs equal agents, steps, policy and send policy in "
                             "every scenario")
        require_lockstep(s, "the simulator")
    policy = resolve(policy_name)
    sender = resolve_send(first.send_policy)
    b = len(scenarios)

    def per_scenario(values: list[float]) -> np.ndarray:
        return np.repeat(np.asarray(values, dtype=np.float64)[:, None], n, axis=1)

    T = per_scenario([s.T for s in scenarios])  # (B, N)
    gamma = per_scenario([s.gamma for s in scenarios])
    epsilon = per_scenario([s.energy.epsilon for s in scenarios])
    alpha = per_scenario([s.energy.alpha for s in scenarios])
    initial = np.stack([s.initial_ranges() for s in scenarios])  # (B, N)
    if sender is None:
        tables = [schedule_table([a.send for a in s.agents], s.seed, steps) for s in scenarios]
        sent_all = np.stack([t[0] for t in tables], axis=1)  # (K, B, N)
        next_all = np.stack([t[1] for t in tables], axis=1)  # (K, B, N)
    else:  # decided as the run goes (``sends``); the tables give the first steps only
        sent_all = np.zeros((steps, b, n), dtype=np.bool_)
        decide = Sends(sender, scenarios, T, gamma, alpha)

    positions = np.empty((steps + 1, b, n, 2))
    positions[0] = np.stack([s.positions() for s in scenarios])
    controls = np.empty((steps, b, n, 2))
    ranges = np.full((steps, b, n), np.nan)
    energy = np.zeros((steps, b, n))
    delivered = np.zeros((steps, b, n, n), dtype=np.bool_)
    lost = np.zeros((steps, b, n), dtype=np.int64)
    dropped = np.zeros((steps, b, n), dtype=np.int64)
    lossy = [(i, s) for i, s in enumerate(scenarios) if s.faults.loss > 0.0]
    alive = np.stack([alive_table(n, steps, s.faults.crash_triples()) for s in scenarios],
                     axis=1)  # (K, B, N)
    crashes = not alive.all()

    plan = initial.copy()  # range of each agent's next transmission
    held = np.zeros((b, n, n, 2))  # [receiver j, sender i]: held position of i
    held_until = np.full((b, n, n), -1, dtype=np.int64)  # valid while step < held_until
    held_step = np.zeros((b, n, n), dtype=np.int64)  # the step each held message was sent
    last_reached = np.zeros((b, n, n), dtype=np.bool_)  # [sender, receiver] at its last send

    for k in range(steps):
        pos = positions[k]
        if crashes:
            up = alive[k]
            restarted = up & ~alive[k - 1] if k else np.zeros_like(up)
            held_until[restarted] = -1  # a restarted agent has lost its memory
            plan[restarted] = initial[restarted]  # it transmits with its initial range
            if sender is not None:
                decide.restart(k, restarted)
        if sender is None:
            sent, next_k = sent_all[k], next_all[k]
        else:
            sent, next_k = decide.at(k, pos, controls[k - 1] if k else None, plan, held,
                                     held_until, held_step, up if crashes else None)
            sent_all[k] = sent
        dist = pairwise_distances(pos)
        if crashes:
            sent = sent_all[k] = sent & up
        in_range = delivery(dist, plan, sent)  # [sender i, receiver j]
        if crashes:
            in_range &= up[..., None, :]
        heard = in_range
        if lossy:
            heard = in_range.copy()
            for i, s in lossy:
                heard[i] &= ~dropped_deliveries(s.seed, k, n, s.faults.loss)
            dropped[k] = np.sum(in_range & ~heard, axis=-1)
        delivered[k] = heard
        energy[k] = transmit_energy(plan, sent, epsilon, alpha)
        ranges[k] = np.where(sent, plan, np.nan)
        lost[k] = np.count_nonzero(last_reached & ~in_range, axis=-1) * sent
        np.copyto(last_reached, in_range, where=sent[..., None])
        if sender is not None:
            decide.acked(k, sent, heard, dist)

        received = heard.transpose(0, 2, 1)  # [receiver j, sender i]
        np.copyto(held, pos[:, None, :, :], where=received[..., None])
        np.copyto(held_until, np.broadcast_to(next_k[:, None, :], held_until.shape),
                  where=received)
        np.copyto(held_step, k, where=received)
        valid = held_until > k
        u = consensus_control(pos, held, valid, gamma)
        if crashes:
            u[~alive[k]] = 0.0  # a crashed agent does not move
        controls[k] = u
        positions[k + 1] = pos + T[..., None] * u

        bi, ii = np.nonzero(sent & (next_k != NO_NEXT))  # planners, in row-major order
        if bi.size:
            reached = heard[bi, ii]
            hears = received[bi, ii]
            plan[bi, ii] = policy.ranges(PlanInput(
                reached=reached,
                distance=np.where(reached, dist[bi, ii], 0.0),
                control=u[bi, ii],
                delta=next_k[bi, ii] - k,
                range=plan[bi, ii],
                initial_range=initial[bi, ii],
                T=T[bi, ii],
                gamma=gamma[bi, ii],
                position=pos[bi, ii],
                heard=hears,
                heard_position=heard_positions(pos, bi),
                held=planner_rows(valid, bi, ii),
                held_position=planner_rows(held, bi, ii),
                held_age=k - planner_rows(held_step, bi, ii),
            ))
        if progress is not None:
            progress(k + 1, steps)

    return [
        Trace(
            scenario=s,
            positions=positions[:, i],
            controls=controls[:, i],
            sent=sent_all[:, i],
            ranges=ranges[:, i],
            energy=energy[:, i],
            delivered=delivered[:, i],
            lost=lost[:, i],
            dropped=dropped[:, i],
            up=alive[:, i].copy(),
        )
        for i, s in enumerate(scenarios)
    ]


class Sends:
    """The transmissions a send policy decides (docs/semantics.md §5): each agent's first
    step is its send table's; at each transmission at k the policy, on what the agent knows
    then (before the step-k deliveries), gives the gap to the next one, the message's
    ``next_k``. Keeps each agent's next step (for a crashed agent: the one it announced
    last) and its latest ack."""

    def __init__(self, sender: SendSpec, scenarios: Sequence[Scenario], T: np.ndarray,
                 gamma: np.ndarray, alpha: np.ndarray) -> None:
        b, n = T.shape
        self.sender, self.T, self.gamma, self.alpha = sender, T, gamma, alpha
        self.max_gap = np.repeat(np.array([s.max_gap for s in scenarios], dtype=np.int64)
                                 [:, None], n, axis=1)
        self.next_send = np.full((b, n), NO_NEXT, dtype=np.int64)
        for bi, s in enumerate(scenarios):
            for i, a in enumerate(s.agents):
                first = send_steps(a.send, s.seed, i, 1)
                if first.size:
                    self.next_send[bi, i] = first[0]
        self.ack_reached = np.zeros((b, n, n), dtype=np.bool_)
        self.ack_distance = np.zeros((b, n, n))
        self.ack_step = np.full((b, n), -1, dtype=np.int64)

    def at(self, k: int, pos: np.ndarray, last_u: np.ndarray | None, plan: np.ndarray,
           held: np.ndarray, held_until: np.ndarray, held_step: np.ndarray,
           up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(sent, next_k) of step k: who transmits, and the next step each announces.
        An agent that is down (``up`` False) decides nothing: its announced step stays."""
        sent = self.next_send == k
        if up is not None:
            sent &= up
        next_k = np.full(sent.shape, NO_NEXT, dtype=np.int64)
        bi, ii = np.nonzero(sent)
        if bi.size:
            control = np.zeros((bi.size, 2)) if last_u is None else last_u[bi, ii]
            acked = self.ack_step[bi, ii]
            gaps = self.sender.gaps(SendInput(
                step=np.full(bi.size, k, dtype=np.int64), position=pos[bi, ii],
                control=control, range=plan[bi, ii], held=held_until[bi, ii] > k,
                held_position=held[bi, ii], held_age=k - held_step[bi, ii],
                reached=self.ack_reached[bi, ii], distance=self.ack_distance[bi, ii],
                ack_age=np.where(acked >= 0, k - acked, -1), T=self.T[bi, ii],
                gamma=self.gamma[bi, ii], alpha=self.alpha[bi, ii],
                max_gap=self.max_gap[bi, ii]))
            next_k[bi, ii] = k + gaps
            self.next_send[bi, ii] = k + gaps
        return sent, next_k

    def restart(self, k: int, restarted: np.ndarray) -> None:
        """The agents that restart at k (docs/semantics.md §6): their ack is forgotten, and
        they transmit first at ``resumed_send`` of the step each last announced."""
        if restarted.any():
            self.next_send[restarted] = resumed_send(k, self.next_send[restarted])
            self.ack_reached[restarted] = False
            self.ack_distance[restarted] = 0.0
            self.ack_step[restarted] = -1

    def acked(self, k: int, sent: np.ndarray, heard: np.ndarray, dist: np.ndarray) -> None:
        """Keep the step-k acks of the transmitters (``heard``: [sender, receiver])."""
        np.copyto(self.ack_reached, heard, where=sent[..., None])
        np.copyto(self.ack_distance, np.where(heard, dist, 0.0), where=sent[..., None])
        self.ack_step[sent] = k
