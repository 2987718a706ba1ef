"""Reference simulator speed: agent-steps per second against a plain per-agent Python loop
(bench/loop_sim.py, same semantics) and against the floor, one N x N distance evaluation.

Run: python bench/bench_sim.py [--quick]. Figures are medians of repeated runs, measured
side by side in one run; the machine is shared and noisy, so read the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.loop_sim import loop_simulate
from rangeswarm.engine.sim import simulate
from rangeswarm.model.laws import pairwise_distances
from rangeswarm.study.generate import random_scenario


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 5
    print(f"{'N':>5} {'sim agent-steps/s':>18} {'loop agent-steps/s':>19} {'sim/loop':>9} "
          f"{'sim step ms':>12} {'floor ms':>9} {'step/floor':>11}")
    for n in (16, 128, 1024):
        base = random_scenario(n, seed=1, schedule="sync", policy="alg1")
        sim_steps = {16: 400, 128: 200, 1024: 20}[n] // (4 if args.quick else 1)
        loop_steps = {16: 100, 128: 10, 1024: 2}[n]
        sim_s = replace(base, steps=sim_steps)
        loop_s = replace(base, steps=loop_steps)
        t_sim = median_seconds(partial(simulate, sim_s), repeats) / sim_steps
        t_loop = median_seconds(partial(loop_simulate, loop_s), max(1, repeats // 2))
        t_loop /= loop_steps
        t_floor = median_seconds(partial(pairwise_distances, base.positions()), 20 * repeats)
        print(f"{n:>5} {n / t_sim:>18,.0f} {n / t_loop:>19,.0f} {t_loop / t_sim:>9.1f} "
              f"{t_sim * 1e3:>12.3f} {t_floor * 1e3:>9.3f} {t_sim / t_floor:>11.2f}")


if __name__ == "__main__":
    main()
