"""Real-time faults, measured: one row per fault on ``paper`` at one speed, side by side.

``python bench/bench_rtfaults.py [--speed 10] [--steps 200] [--repeat 3]``

Each row runs ``channel.emulate(..., clock="realtime")`` (4 agent processes, no recording) with one
fault and reports medians over repeats:

- ``loss 0.2``: the share of in-range deliveries dropped (the seeded law's rate is 0.2);
- ``latency 0.2T + jitter 0.2T``: the channel's hold (arrival -> publication) minus the
  seeded delay, p50 and p99 (the timer's lag), and the delivery latency p50;
- ``crash + restart``: SIGKILL at own step 40, restart at 80: the token DELETE after the
  kill (ms), the fresh process's start-up (restart -> first report, s and own steps);
- ``channel restart``: router restart at nominal step 80: reopen time, time until every
  agent's reports arrive again (s), reports lost.
Every row also gives the final spread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.channel.emulator import emulate
from rangeswarm.model.faults import delivery_delays
from rangeswarm.runs.tracefile import load_arrays
from rangeswarm.spec.scenario import Crash, Faults, Scenario, load


def run(scenario: Scenario, speed: float) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        emulate(scenario, out, clock="realtime", speed=speed)
        summary = json.loads((out / "summary.json").read_text())
        arrays = load_arrays(out / "trace.npz")
    return summary, arrays


def loss(s: Scenario, speed: float) -> dict[str, float]:
    summary, a = run(dataclasses.replace(s, faults=Faults(loss=0.2)), speed)
    in_range = a["delivered"].sum() + a["dropped"].sum()
    return {"drop rate": a["dropped"].sum() / in_range, "spread": summary["final_spread"]}


def latency(s: Scenario, speed: float) -> dict[str, float]:
    lat = jit = 0.2 * s.T
    summary, a = run(dataclasses.replace(s, faults=Faults(latency=lat, jitter=jit)), speed)
    k, i, j = np.nonzero(a["delivered"])
    want = np.array([delivery_delays(s.seed, int(b), int(c), s.n, lat, jit)[d]
                     for b, c, d in zip(i, k, j, strict=True)]) / speed
    extra = (a["delivery_latency"][k, i, j] - a["latency"][k, i] - want) * 1e3
    return {"hold-delay p50 ms": float(np.median(extra)),
            "hold-delay p99 ms": float(np.percentile(extra, 99)),
            "delivery p50 ms": summary["delivery_latency_ms"]["p50"],
            "spread": summary["final_spread"]}


def crash(s: Scenario, speed: float) -> dict[str, float]:
    summary, _ = run(dataclasses.replace(s, faults=Faults(crashes=(Crash(1, 40, 80),))), speed)
    ev = {e["kind"]: e for e in summary["events"]}
    return {"token after kill ms": ev["token_gone"]["after_kill_ms"],
            "start-up s": ev["rejoin"]["time"] - ev["restart"]["time"],
            "joined after steps": ev["rejoin"]["step"] - 80, "spread": summary["final_spread"]}


def channel(s: Scenario, speed: float) -> dict[str, float]:
    summary, _ = run(dataclasses.replace(s, faults=Faults(channel_restarts=(80,))), speed)
    (ev,) = [e for e in summary["events"] if e["kind"] == "channel_restart"]
    return {"reopen ms": ev["reopen_ms"], "recovered s": ev["recovered_s"],
            "lost reports": ev["lost_reports"], "spread": summary["final_spread"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--speed", type=float, default=10.0)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    s = dataclasses.replace(load("paper"), steps=args.steps)
    print(f"paper, {args.steps} steps, speed {args.speed:g} (period "
          f"{s.T / args.speed * 1e3:g} ms), medians of {args.repeat}")
    for name, f in (("loss 0.2", loss), ("latency 0.2T + jitter 0.2T", latency),
                    ("crash + restart", crash), ("channel restart", channel)):
        rows = [f(s, args.speed) for _ in range(args.repeat)]
        m = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        print(f"{name:28s} " + "  ".join(f"{k} {v:.4g}" for k, v in m.items()))


if __name__ == "__main__":
    main()
