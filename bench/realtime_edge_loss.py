"""How often real-time runs lose edges, per range policy, and whether the model explains it.

``python bench/realtime_edge_loss.py [--runs 8] [--speeds 10 50] [--steps 200]
[--latency-ms 20] [--policies P1,P2,...] [--cases paper,team]`` (policies: default every
built-in, ``rangeswarm.model.policies.BUILTIN``)

Cases: ``paper`` (4 agents, every step, no drift) and ``team`` (a generated 8-agent team on
``random:1-3`` schedules with declared drifts of +2 % and -2 %, alternating). For each case,
policy and speed, ``--runs`` real-time runs (``channel.emulate(..., clock="realtime")``: own
timers, no barrier, delivery on arrival) with the real-time model's bound L set to ``--latency-ms``
wall milliseconds (``[realtime] latency`` = latency_ms / 1000 * speed model seconds), and
the lockstep figures (``simulate``, which the lockstep emulator equals). Prints per row:
runs whose assumptions held (no report late, early, skipped or stale:
``summary.json`` ``realtime_model``), the edges lost in those runs (the target is 0 for
``safe_rt``), all lost edges split into fault / assumption / law, the median energy over
the runs against lockstep ``safe`` on the same scenario, the median share of the energy
spent in the second half of the own steps, how many runs reached consensus
with the median consensus step, and the median over the runs of the p99 of a report's
arrival after its due time (``lateness_ms``). Wall-clock timing decides which assumptions hold,
so the figures depend on the machine's load: the load averages are printed with them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.channel.emulator import emulate
from rangeswarm.engine.sim import simulate
from rangeswarm.model.policies import BUILTIN
from rangeswarm.spec.scenario import Realtime, Scenario, load
from rangeswarm.study.generate import random_scenario


def cases(steps: int) -> dict[str, Scenario]:
    paper = dataclasses.replace(load("paper"), steps=steps)
    team = random_scenario(8, seed=2, schedule="random:1-3", policy="safe", steps=steps)
    drifted = tuple(dataclasses.replace(a, drift=0.02 if i % 2 == 0 else -0.02)
                    for i, a in enumerate(team.agents))
    return {"paper": paper, "team": dataclasses.replace(team, agents=drifted)}


def late_share(energy: np.ndarray) -> float:
    """The share of a run's energy spent in the second half of its own steps."""
    total = float(energy.sum())
    return float(energy[energy.shape[0] // 2:].sum()) / total if total else 0.0


def row(summaries: list[dict[str, Any]], safe_energy: float, halves: list[float]) -> str:
    models = [s["realtime_model"] for s in summaries]
    held = [s for s, m in zip(summaries, models, strict=True) if m["assumptions_held"]]
    kinds = {k: sum(m["lost_edges"][k] for m in models) for k in ("fault", "assumption", "law")}
    ratio = statistics.median(s["total_energy"] for s in summaries) / safe_energy
    steps = [s["consensus_step"] for s in summaries if s["consensus_step"] is not None]
    med = f"{statistics.median(steps):.0f}" if steps else "-"
    late = [m["lateness_ms"]["p99"] for m in models if m.get("lateness_ms", {}).get("count")]
    p99 = f"{statistics.median(late):.1f}" if late else "-"
    return (f"{len(held):>2}/{len(summaries):<2} {sum(s['lost_edges'] for s in held):>5} "
            f"{kinds['fault']:>3}/{kinds['assumption']:>3}/{kinds['law']:>3} {ratio:>7.3f} "
            f"{statistics.median(halves):>9.2e} {len(steps):>2} {med:>5} {p99:>7}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=8, help="real-time runs per row and speed")
    p.add_argument("--speeds", type=float, nargs="+", default=[10.0, 50.0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--latency-ms", type=float, default=20.0,
                   help="the model's report latency bound L in wall milliseconds")
    p.add_argument("--policies", default=",".join(BUILTIN), help="default: every built-in")
    p.add_argument("--cases", default="paper,team")
    args = p.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")])
    policies = args.policies.split(",")
    print(f"L = {args.latency_ms:g} ms wall; per row: runs whose assumptions held / runs, "
          f"edges lost in those, all lost edges fault/assumption/law, median energy / "
          f"lockstep safe, share of the energy in the second half, runs reaching consensus "
          f"and the median step, median over runs of "
          f"the p99 of arrival - due (ms)", flush=True)
    print(f"{'case':<6} {'policy':<8} {'clock':<12} {'held':>5} {'lost':>5} "
          f"{'f/a/law':>11} {'E/safe':>7} {'2nd half':>9} {'consensus':>8} {'late p99':>7}")
    loads = [os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp:
        for cname, base in cases(args.steps).items():
            if cname not in args.cases.split(","):
                continue
            safe_energy = float(simulate(base.with_policy("safe")).energy.sum())
            for policy in policies:
                trace = simulate(base.with_policy(policy))
                lock = trace.summary()
                lock["realtime_model"] = {"assumptions_held": True, "lost_edges": {
                    "fault": 0, "assumption": 0, "law": lock["lost_edges"]}}
                first = row([lock], safe_energy, [late_share(trace.energy)])
                print(f"{cname:<6} {policy:<8} {'lockstep':<12} {first}", flush=True)
                for speed in args.speeds:
                    s = dataclasses.replace(base.with_policy(policy), realtime=Realtime(
                        args.latency_ms / 1e3 * speed))
                    summaries, halves = [], []
                    for r in range(args.runs):
                        out = Path(tmp) / f"{cname}-{policy}-{speed:g}-{r}"
                        halves.append(late_share(
                            emulate(s, out, clock="realtime", speed=speed).energy))
                        summaries.append(json.loads((out / "summary.json").read_text()))
                        print(f"  {cname} {policy} x{speed:g}: run {r + 1}/{args.runs}",
                              end="\r", file=sys.stderr, flush=True)
                    print(f"{cname:<6} {policy:<8} {f'realtime x{speed:g}':<12} "
                          f"{row(summaries, safe_energy, halves)}", flush=True)
                    loads.append(os.getloadavg())
    one = [x[0] for x in loads]
    print(f"load average (1 min) during the run: {min(one):.1f} to {max(one):.1f} on "
          f"{os.cpu_count()} cores; 5 min at the end: {loads[-1][1]:.1f}")


if __name__ == "__main__":
    main()
