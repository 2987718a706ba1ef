"""A plain per-agent Python loop of docs/semantics.md §2: the benchmark's baseline and the
tests' oracle.

Written independently of rangeswarm.model.laws (math.hypot, explicit loops over agents and pairs)
so that agreement with the vectorized simulator means something. Built-in policies only.
"""

from __future__ import annotations

import math

import numpy as np

from rangeswarm.model.schedules import NO_NEXT, send_steps
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Scenario


def loop_simulate(s: Scenario) -> Trace:
    n, steps, T, gamma = s.n, s.steps, s.T, s.gamma
    eps, alpha = s.energy.epsilon, s.energy.alpha
    nexts = []
    for i, a in enumerate(s.agents):
        ks = [int(k) for k in send_steps(a.send, s.seed, i, steps)]
        nexts.append(dict(zip(ks, [*ks[1:], NO_NEXT], strict=True)))
    pos = [list(a.position) for a in s.agents]
    plan = [a.range for a in s.agents]
    held: list[dict[int, tuple[float, float, int]]] = [{} for _ in range(n)]
    last: list[set[int]] = [set() for _ in range(n)]
    out_pos = [[p[:] for p in pos]]
    controls, sent_t, ranges_t, energy_t, deliv_t, lost_t = [], [], [], [], [], []
    for k in range(steps):
        sent = [k in nexts[i] for i in range(n)]
        deliv = [[False] * n for _ in range(n)]
        dist = [[math.hypot(pos[i][0] - pos[j][0], pos[i][1] - pos[j][1]) for j in range(n)]
                for i in range(n)]
        lost = [0] * n
        for i in range(n):
            if not sent[i]:
                continue
            for j in range(n):
                if j != i and dist[i][j] <= plan[i]:
                    deliv[i][j] = True
                    held[j][i] = (pos[i][0], pos[i][1], nexts[i][k])
            now = {j for j in range(n) if deliv[i][j]}
            lost[i] = len(last[i] - now)
            last[i] = now
        us = []
        for j in range(n):
            sx = sy = 0.0
            for i in sorted(held[j]):
                hx, hy, until = held[j][i]
                if k < until:
                    sx += pos[j][0] - hx
                    sy += pos[j][1] - hy
            norm = math.hypot(sx, sy)
            if norm > gamma:
                sx, sy = gamma * sx / norm, gamma * sy / norm
            us.append((-sx, -sy))
        ranges = [plan[i] if sent[i] else math.nan for i in range(n)]
        energy = [eps * plan[i] ** alpha if sent[i] else 0.0 for i in range(n)]
        for i in range(n):
            if not sent[i] or nexts[i][k] == NO_NEXT:
                continue
            far = max([dist[i][j] for j in range(n) if deliv[i][j]], default=0.0)
            margin = (nexts[i][k] - k) * (math.hypot(*us[i]) + gamma) * T
            everyone = sum(deliv[i]) == n - 1
            if s.policy == "fixed":
                plan[i] = s.agents[i].range
            elif s.policy == "lemma" or (s.policy == "alg1" and not everyone):
                plan[i] = far + margin
            elif s.policy == "alg1":
                plan[i] = 2.0 * far
            else:
                raise ValueError(f"loop_simulate knows only built-in policies, not {s.policy}")
        pos = [[pos[j][0] + T * us[j][0], pos[j][1] + T * us[j][1]] for j in range(n)]
        out_pos.append([p[:] for p in pos])
        controls.append(us)
        sent_t.append(sent)
        ranges_t.append(ranges)
        energy_t.append(energy)
        deliv_t.append(deliv)
        lost_t.append(lost)
    return Trace(
        scenario=s, positions=np.array(out_pos), controls=np.array(controls),
        sent=np.array(sent_t), ranges=np.array(ranges_t), energy=np.array(energy_t),
        delivered=np.array(deliv_t), lost=np.array(lost_t, dtype=np.int64),
    )
