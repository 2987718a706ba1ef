"""How often real-time runs lose edges, against lockstep runs of the same scenarios.

``python bench/realtime_edge_loss.py [--runs 8] [--speeds 10 50] [--steps 200]``

For each case (``paper`` with ``alg1`` and with ``safe``, and a generated 8-agent team on
``random:1-3`` schedules with ``safe``) and each speed, ``--runs`` real-time runs
(``channel.emulate_realtime``: own timers, no barrier, delivery on arrival) and one lockstep
run of the real emulator (``channel.emulate``; deterministic, and checked equal to
``swarm simulate``). Prints per case and speed: real-time runs with at least one lost edge,
lost edges in all, lost edges per 1000 transmissions, consensus rate, and the lockstep
figures. Wall-clock timing decides real-time losses, so they depend on the machine's load:
quote the figures with the load they were measured under (printed at the end).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from channel import emulate
from channel.realtime import emulate_realtime
from rangeswarm.compare import compare_traces
from rangeswarm.generate import random_scenario
from rangeswarm.scenario import Scenario, load
from rangeswarm.sim import simulate
from rangeswarm.trace import Trace


def cases(steps: int) -> dict[str, Scenario]:
    paper = dataclasses.replace(load("paper"), steps=steps)
    team = random_scenario(8, seed=2, schedule="random:1-3", policy="safe", steps=steps)
    return {"paper alg1": paper.with_policy("alg1"), "paper safe": paper.with_policy("safe"),
            "8 agents random:1-3 safe": team}


def figures(traces: list[Trace]) -> tuple[int, int, float, float]:
    """Runs with a lost edge, lost edges, per 1000 transmissions, consensus rate."""
    lossy = sum(int(t.lost.sum() > 0) for t in traces)
    lost = sum(int(t.lost.sum()) for t in traces)
    sent = sum(int(t.sent.sum()) for t in traces)
    consensus = sum(t.summary()["consensus_step"] is not None for t in traces) / len(traces)
    return lossy, lost, 1000.0 * lost / max(sent, 1), consensus


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=8, help="real-time runs per case and speed")
    p.add_argument("--speeds", type=float, nargs="+", default=[10.0, 50.0])
    p.add_argument("--steps", type=int, default=200)
    args = p.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")])
    print(f"{'case':<26} {'clock':<13} {'runs':>4} {'lossy runs':>10} {'lost':>5} "
          f"{'per 1000 tx':>11} {'consensus':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, scenario in cases(args.steps).items():
            lock = emulate(scenario, Path(tmp) / f"{name}-lockstep".replace(" ", "_"))
            if compare_traces(lock, simulate(scenario)):
                raise SystemExit(f"{name}: the lockstep emulator disagrees with simulate")
            lossy, lost, rate, cons = figures([lock])
            print(f"{name:<26} {'lockstep':<13} {1:>4} {lossy:>10} {lost:>5} {rate:>11.3f} "
                  f"{cons:>9.0%}", flush=True)
            for speed in args.speeds:
                runs = []
                for r in range(args.runs):
                    out = Path(tmp) / f"{name}-{speed:g}-{r}".replace(" ", "_")
                    runs.append(emulate_realtime(scenario, out, speed=speed))
                    print(f"  {name}, speed {speed:g}: run {r + 1}/{args.runs}",
                          end="\r", file=sys.stderr, flush=True)
                lossy, lost, rate, cons = figures(runs)
                print(f"{name:<26} {f'realtime x{speed:g}':<13} {args.runs:>4} {lossy:>10} "
                      f"{lost:>5} {rate:>11.3f} {cons:>9.0%}", flush=True)
    load1, load5, _ = os.getloadavg()
    print(f"load average at the end: {load1:.2f} (1 min), {load5:.2f} (5 min) on "
          f"{os.cpu_count()} cores")


if __name__ == "__main__":
    main()
