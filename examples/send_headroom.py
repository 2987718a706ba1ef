"""How much could a send policy still save under `safe`? (docs/policies.md, section 9.4)

Two estimates, both for alpha = 2 and in the units of docs/policies.md, section 9.2:

1. **The model.** An agent's farthest receiver is at `b` (in units of `gamma T`) and comes
   closer by `v` per step; a transmission planned at `b` with a gap `delta` costs
   `(b + 2 delta - 1)^2`. ``model_table`` prints the cheapest gap sequence (dynamic
   programming over the whole approach) and the rule of `selftriggered` against
   every-step transmissions.
2. **Hindsight on real trajectories.** ``replay`` takes a simulated trace and prices other
   instants on its trajectory: a transmission at t' planned at t costs
   ``epsilon (b_i[t] + (2 (t' - t) - 1) g[t] T)^alpha``, with ``b_i[t]`` what the ack tells
   (the farthest receiver i has reached by t in the trace, plus ``T ||u_i[t]||``) and
   ``g[t] = min(gamma, (N - 1) D[t])``, D the team's diameter (the certified speed bound
   at its smallest). ``hindsight`` is the cheapest instants knowing the whole trajectory;
   a rule replays a send policy's gaps. The trajectory and the receivers stay the trace's:
   other instants would move the agents and capture other receivers, which is what the
   comparison between traces shows.

Run ``python examples/send_headroom.py [trials]`` (default 60): stress seed 1, N = 8,
300 steps, range policy `safe`, as in docs/results.md.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable

import numpy as np

import rangeswarm as rs
from rangeswarm.model.laws import FloatArray, IntArray, norm2, pairwise_distances
from rangeswarm.model.sendpolicies import MAX_GAP, SCALE
from rangeswarm.study.joint import cheapest_instants
from rangeswarm.study.stress import StressConfig, trial_scenarios

Rule = Callable[[float], int]  # x = b / (gamma T) -> gap, at most the default max_gap


def rule(scale: float = SCALE) -> Rule:
    """`selftriggered`'s gap with SCALE = ``scale`` (alpha = 2; the built-in's at the
    default, tests/test_send_headroom.py)."""
    return lambda x: int(min(max(math.floor(scale * (x - 1.0) / 2.0), 1), MAX_GAP))


def model_cost(b: float, v: float, gaps: Rule) -> float:
    """The model's energy of the approach from b down to 1 under a gap rule (v > 0)."""
    if not v > 0:
        raise ValueError(f"v must be > 0 (the distance must fall), not {v}")
    total = 0.0
    while b > 1.0:
        gap = gaps(b)
        total += (b + 2 * gap - 1) ** 2
        b = max(b - v * gap, 0.0)
    return total


def model_best(b0: float, v: float, grid: int = 8) -> tuple[float, int]:
    """The cheapest gap sequence of the model (b on a grid of 1/``grid``) and its first gap
    (v > 0)."""
    if not v > 0:
        raise ValueError(f"v must be > 0 (the distance must fall), not {v}")

    @functools.cache
    def best(q: int) -> tuple[float, int]:
        b = q / grid
        if b <= 1.0:
            return 0.0, 1
        return min(((b + 2 * g - 1) ** 2 + best(round(max(b - v * g, 0.0) * grid))[0], g)
                   for g in range(1, MAX_GAP + 1))

    return best(round(b0 * grid))


def model_table() -> None:
    print("model: first gap and energy against every-step sends (cheapest / SCALE 0.5 / 1)")
    for v in (1.0, 1.5, 2.0):
        cells = []
        for b0 in (8.0, 16.0, 30.0):
            one = model_cost(b0, v, lambda x: 1)
            cost, gap = model_best(b0, v)
            cells.append(f"b={b0:g}: gap {gap} vs {rule(0.5)(b0)} / {rule(1.0)(b0)}, "
                         f"{cost / one:.2f} / {model_cost(b0, v, rule(0.5)) / one:.2f} / "
                         f"{model_cost(b0, v, rule(1.0)) / one:.2f}")
        print(f"  v = {v}: " + "; ".join(cells))


def farthest(trace: rs.Trace) -> tuple[np.ndarray, np.ndarray]:
    """(K, N) b_i[t] as an ack tells it, and the gap-speed g[t] (K,), per the docstring."""
    s = trace.scenario
    dist = pairwise_distances(trace.positions[:-1])  # [t, i, j]
    ever = np.maximum.accumulate(np.asarray(trace.delivered), axis=0)  # [t, i, j]
    own = s.T * norm2(trace.controls)
    b = np.where(ever.any(-1), np.max(np.where(ever, dist, 0.0), axis=-1) + own, np.nan)
    g = np.minimum(s.gamma, (len(s.agents) - 1) * trace.spread()[:-1])
    return b, g


def replay(trace: rs.Trace, gaps: Rule | None) -> float:
    """The trace's energy on its trajectory with other instants: ``gaps`` (None: hindsight).
    Every agent transmits first at step 0 at its initial range (the `sync` tables)."""
    s = trace.scenario
    b, g = farthest(trace)
    steps, n = b.shape
    gt = s.gamma * s.T
    total = float(np.sum(s.energy.epsilon * s.initial_ranges() ** s.energy.alpha))

    def cost(t: IntArray | int, gap: int, i: IntArray | int) -> FloatArray:
        """The transmission planned at t with ``gap`` (0 for an agent that reached nobody)."""
        return np.where(np.isnan(b[t, i]), 0.0, s.energy.epsilon * (
            b[t, i] + (2 * gap - 1) * g[t] * s.T) ** s.energy.alpha)

    if gaps is None:  # the shortest path of the joint bound, with these costs
        w = np.full((steps, MAX_GAP, n), np.inf)
        for gap in range(1, min(MAX_GAP, steps - 1) + 1):
            w[gap:, gap - 1] = cost(np.arange(steps - gap)[:, None], gap, np.arange(n))
        return total + float(np.sum(cheapest_instants(np.zeros(n, dtype=np.int64),
                                                      np.zeros(n), w, MAX_GAP)))
    for i in range(n):
        t, known = 0, math.nan  # the gap is chosen before the instant's ack: from the last
        while True:
            gap = 1 if math.isnan(known) else gaps(known / gt)
            if t + gap >= steps:
                break
            total += float(cost(t, gap, i))
            t, known = t + gap, b[t, i]
    return total


def trials_table(trials: int) -> None:
    print(f"trials (stress seed 1, {trials} trials), median energy against every-step sends:")
    base: np.ndarray | None = None
    for send in ("every_step", "selftriggered"):
        cfg = StressConfig(agents=8, steps=300, seed=1, trials=trials, schedule="sync",
                           policies=("safe",), send=send)
        traces = rs.simulate_batch(trial_scenarios(cfg))
        real = np.array([t.energy.sum() for t in traces])
        base = real if base is None else base
        cells = {"as run": real}
        for name, gaps in (("every step", lambda x: 1), (f"SCALE {SCALE}", rule()),
                           ("hindsight", None)):
            cells[name] = np.array([replay(t, gaps) for t in traces])
        print(f"  on {send}'s trajectories: " + ", ".join(
            f"{k} {np.median(v / base):.2f}" for k, v in cells.items()))


if __name__ == "__main__":
    model_table()
    trials_table(int(sys.argv[1]) if len(sys.argv) > 1 else 60)
