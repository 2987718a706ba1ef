"""Which edges faults cost each policy, by cause (docs/policies.md, section 4.2).

``python bench/fault_edge_loss.py [--trials 200] [--steps 200] [--policies lemma,safe]``

Runs the simulator on ``--trials`` generated 8-agent teams (``random:1-5`` schedules) under
two faults: delivery loss 0.2, and agent 8 (id 7) down during steps 50..79. Every lost edge
(a receiver of the sender's previous transmission not reached at this one) is put in the
first class that fits: the receiver is down; the sender was down since its previous
transmission (it restarted with its initial range); the receiver's previous delivery was
dropped, so it was never acked; otherwise an acked receiver was lost, which ``safe``'s
theorem forbids. Not a timing benchmark: counts only, deterministic for given options.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.engine.sim import simulate_batch
from rangeswarm.model.faults import alive_table
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Crash, Faults, Scenario
from rangeswarm.study.audit import lost_edges, previous_send
from rangeswarm.study.generate import random_scenario

FAULTS = {"loss 0.2": Faults(loss=0.2), "agent 8 down 50..79": Faults(crashes=(Crash(7, 50, 80),))}
CAUSES = ("to a down receiver", "after own restart", "never acked", "ACKED")


def causes(s: Scenario, t: Trace) -> Counter[str]:
    alive = alive_table(s.n, s.steps, s.faults.crash_triples())
    prev = previous_send(t.sent)
    out: Counter[str] = Counter()
    for e in lost_edges(t):
        before = prev[e.step, e.sender]
        if not alive[e.step, e.receiver]:
            out[CAUSES[0]] += 1
        elif not alive[before:e.step, e.sender].all():
            out[CAUSES[1]] += 1
        elif not t.delivered[before, e.sender, e.receiver]:
            out[CAUSES[2]] += 1
        else:
            out[CAUSES[3]] += 1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--policies", default="lemma,safe")
    args = parser.parse_args()
    print(f"{'fault':<20} {'policy':<7} {'lost':>6} " + " ".join(f"{c:>18}" for c in CAUSES))
    for name, faults in FAULTS.items():
        for policy in args.policies.split(","):
            batch = [replace(random_scenario(8, seed=7000 + t, schedule="random:1-5",
                                             policy=policy, steps=args.steps), faults=faults)
                     for t in range(args.trials)]
            total: Counter[str] = Counter()
            for s, t in zip(batch, simulate_batch(batch), strict=True):
                total += causes(s, t)
            print(f"{name:<20} {policy:<7} {sum(total.values()):>6} "
                  + " ".join(f"{total[c]:>18}" for c in CAUSES))


if __name__ == "__main__":
    main()
