"""A stress grid run locally and on a private Dask cluster of W processes, side by side.

Run: python bench/bench_cluster.py [--agents 8] [--trials 200] [--steps 300]
[--gammas 0.5,1,2] [--workers 2] [--repeats 1]. Both runs compute the same rows (checked
here); the cluster time includes starting and stopping the cluster. The machine is
shared: read the ratio, and expect a gain only with more cores than the local run uses.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.model.policies import COMPARED
from rangeswarm.study.cluster import run_on_cluster
from rangeswarm.study.stress import StressConfig, run_points, tidy_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--agents", type=int, default=8, help="N (default 8)")
    parser.add_argument("--trials", type=int, default=200, help="B per point (default 200)")
    parser.add_argument("--steps", type=int, default=300, help="K (default 300)")
    parser.add_argument("--gammas", default="0.5,1,2", help="the grid (default 0.5,1,2)")
    parser.add_argument("--workers", type=int, default=2, help="Dask processes (default 2)")
    parser.add_argument("--repeats", type=int, default=1, help="repeats (default 1)")
    args = parser.parse_args()
    points = [StressConfig(args.agents, args.trials, "random:1-5",
                           COMPARED, args.steps, 1, gamma=float(g))
              for g in args.gammas.split(",")]
    local, cluster = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        a = tidy_rows(run_points(points))
        local.append(time.perf_counter() - start)
        start = time.perf_counter()
        b = tidy_rows(run_on_cluster(points, workers=args.workers))
        cluster.append(time.perf_counter() - start)
        assert a == b, "the cluster's rows differ from the local run's"
    lo, cl = statistics.median(local), statistics.median(cluster)
    print(f"{len(points)} points x 4 policies x {args.trials} trials, N = {args.agents}, "
          f"K = {args.steps}; {len(a)} identical rows")
    print(f"local {lo:.1f} s, --workers {args.workers} {cl:.1f} s, local/cluster "
          f"{lo / cl:.2f}x (medians of {args.repeats})")


if __name__ == "__main__":
    main()
