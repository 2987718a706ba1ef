"""Batched simulator against B single-scenario runs in a loop: same scenarios, same run.

Run: python bench/bench_batch.py [--trials 1000] [--agents 8] [--steps 300] [--subset 200]
[--full]. The batch runs all B scenarios in one ``simulate_batch`` call; the loop calls
``simulate`` once per scenario. The loop times only the first ``--subset`` scenarios
(``--full``: all B) and scales to B. Figures are medians of ``--repeats`` runs, measured
side by side (interleaved) in one process; the machine is shared, so read the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.study.generate import random_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=1000, help="B (default 1000)")
    parser.add_argument("--agents", type=int, default=8, help="N (default 8)")
    parser.add_argument("--steps", type=int, default=300, help="K (default 300)")
    parser.add_argument("--schedules", default="random:1-5,sync",
                        help="comma-separated schedule kinds (default random:1-5,sync)")
    parser.add_argument("--policy", default="safe", help="range policy (default safe)")
    parser.add_argument("--subset", type=int, default=200,
                        help="scenarios the loop times (default 200)")
    parser.add_argument("--full", action="store_true", help="loop over all B scenarios")
    parser.add_argument("--repeats", type=int, default=3, help="repeats (default 3)")
    args = parser.parse_args()
    looped = args.trials if args.full else min(args.subset, args.trials)
    print(f"B = {args.trials}, N = {args.agents}, K = {args.steps}, policy {args.policy}; "
          f"loop timed on {looped} of {args.trials} scenarios and scaled to B; "
          f"medians of {args.repeats}")
    print(f"{'schedule':<12} {'batch s':>9} {'loop s (B)':>11} {'batch ms/scen':>14} "
          f"{'loop ms/scen':>13} {'loop/batch':>11}")
    for kind in args.schedules.split(","):
        scenarios = [random_scenario(args.agents, seed=s, schedule=kind, policy=args.policy,
                                     steps=args.steps) for s in range(args.trials)]
        batch, loop = [], []
        for _ in range(args.repeats):
            start = time.perf_counter()
            simulate_batch(scenarios)
            batch.append(time.perf_counter() - start)
            start = time.perf_counter()
            for s in scenarios[:looped]:
                simulate(s)
            loop.append((time.perf_counter() - start) * args.trials / looped)
        b, lp = statistics.median(batch), statistics.median(loop)
        print(f"{kind:<12} {b:>9.2f} {lp:>11.2f} {1e3 * b / args.trials:>14.3f} "
              f"{1e3 * lp / args.trials:>13.3f} {lp / b:>10.1f}x")


if __name__ == "__main__":
    main()
