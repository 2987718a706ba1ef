"""Real-time clock: latency and timer lag at several speeds, side by side in one run.

``python bench/bench_realtime.py [--speeds 1 10 20] [--steps 100] [--repeat 1]``

For each speed, ``channel.emulate(..., clock="realtime")`` runs the built-in ``paper``
scenario (4 agent processes) for ``--steps`` own steps and reports the medians over repeats
of: report latency p50 / p99 (agent stamp -> channel arrival), the timer lag p50 / p99 (agent's send
stamp minus its due tick time), the final spread and lost edges. The ratio column is each
speed's latency p50 over the first speed's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np

from rangeswarm.channel.emulator import emulate
from rangeswarm.runs.tracefile import load_arrays
from rangeswarm.spec.scenario import load


def one(speed: float, steps: int) -> dict[str, float]:
    scenario = dataclasses.replace(load("paper"), steps=steps)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        emulate(scenario, out, clock="realtime", speed=speed)
        s = json.loads((out / "summary.json").read_text())
        data = load_arrays(out / "trace.npz")
        due = np.arange(steps + 1)[:, None] * s["period_s"]
        lag = (data["send_time"] - due) * 1e3
    return {"p50": s["latency_ms"]["p50"], "p99": s["latency_ms"]["p99"],
            "lag50": float(np.median(lag)), "lag99": float(np.percentile(lag, 99)),
            "spread": s["final_spread"], "lost": s["lost_edges"],
            "period": s["period_s"] * 1e3}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--speeds", type=float, nargs="+", default=[1.0, 10.0, 20.0])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeat", type=int, default=1)
    args = p.parse_args()
    print(f"{'speed':>6} {'period ms':>9} {'lat p50':>8} {'lat p99':>8} {'lag p50':>8} "
          f"{'lag p99':>8} {'ratio':>6} {'spread':>9} {'lost':>4}   (ms, medians)")
    base = None
    for speed in args.speeds:
        runs = [one(speed, args.steps) for _ in range(args.repeat)]
        m = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        base = base or m["p50"]
        print(f"{speed:6g} {m['period']:9.1f} {m['p50']:8.3f} {m['p99']:8.3f} "
              f"{m['lag50']:8.3f} {m['lag99']:8.3f} {m['p50'] / base:6.2f} "
              f"{m['spread']:9.2e} {int(m['lost']):4d}")


if __name__ == "__main__":
    main()
