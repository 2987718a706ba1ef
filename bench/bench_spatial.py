"""Delivery step with and without the grid index, side by side in one run.

    PYTHONPATH=. python bench/bench_spatial.py [--agents 1000 10000] [--repeats 3]

With 3 repeats it took 38 s here on a lightly loaded 2-core machine; the dense N = 10000
step peaks at about 2.3 GB of memory.

For each team size N it builds a ``random_scenario`` (uniform density, initial ranges that
give a connected graph: the densities the emulator will see) and times, on the same
positions and ranges, the dense law ``delivery(pairwise_distances(r), d, sent)`` followed
by reading out the delivered pairs and their distances (what the channel needs for acks),
and ``spatial.sparse_delivery``. "wide" multiplies every range by 4 (about 16 times the
deliveries). Prints the median of the repeats and the ratio dense / grid; checks that both
give the same pairs and distances before timing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from rangeswarm.model.laws import delivery, pairwise_distances
from rangeswarm.model.spatial import sparse_delivery
from rangeswarm.study.generate import random_scenario

Pairs = tuple[np.ndarray, np.ndarray, np.ndarray]


def dense_step(pos: np.ndarray, ranges: np.ndarray, sent: np.ndarray) -> Pairs:
    dist = pairwise_distances(pos)
    heard = delivery(dist, ranges, sent)
    i, j = np.nonzero(heard)
    return i, j, dist[i, j]


def grid_step(pos: np.ndarray, ranges: np.ndarray, sent: np.ndarray) -> Pairs:
    d = sparse_delivery(pos, ranges, sent)
    return d.sender, d.receiver, d.distance


def median_seconds(step: Callable[..., Pairs], args: tuple[np.ndarray, ...],
                   repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step(*args)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'N':>6} {'ranges':>7} {'deliveries':>10} {'dense ms':>9} {'grid ms':>8} "
          f"{'dense/grid':>10}")
    for n in args.agents:
        scenario = random_scenario(n, args.seed, steps=1)
        pos = scenario.positions()
        sent = np.ones(n, dtype=np.bool_)
        for label, ranges in (("initial", scenario.initial_ranges()),
                              ("wide", 4.0 * scenario.initial_ranges())):
            a, b = dense_step(pos, ranges, sent), grid_step(pos, ranges, sent)
            for x, y in zip(a, b, strict=True):
                if x.tobytes() != y.tobytes():
                    raise SystemExit(f"N={n} {label}: grid and dense deliveries differ")
            inputs = (pos, ranges, sent)
            dense = median_seconds(dense_step, inputs, args.repeats)
            grid = median_seconds(grid_step, inputs, args.repeats)
            print(f"{n:>6} {label:>7} {a[0].size:>10} {dense * 1e3:>9.2f} {grid * 1e3:>8.2f} "
                  f"{dense / grid:>10.1f}")


if __name__ == "__main__":
    main()
