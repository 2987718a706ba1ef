"""Recording cost per step, measured side by side with the steps it records, in one run.

``python bench/bench_viz.py [--agents 4 16 64] [--steps 400] [--repeats 5]``

1. Simulator: median time of one reference-simulator step (``simulate`` / K).
2. Recorder: time of ``Recorder.log`` per StepRecord into a file sink (.rrd), amortized
   over the recording (steps are sent in batches), and with decoding each record from its
   wire form first (what the viz process does); median over the repeats.
3. If the emulator's ``channel`` package is importable: the lockstep step time of
   ``channel.emulate`` with and without the viz process recording (``python -m rangeswarm.viz
   --record``): the median time between completed steps (or, if ``emulate`` reports no
   progress, the difference of runs of K and 2K steps); bare and recorded runs
   interleaved; medians of the repeats. Target: at most +20 %.
4. ``--instants``: what the transmission instants (rangeswarm.viz.instants) add to the
   recorder: the whole recording of each team with and without their columns, in this
   process, interleaved, CPU seconds of all its threads (the sinks' included) per step,
   medians of ``--repeats``: a ratio that a loaded machine does not blur as it does wall
   time.
"""

from __future__ import annotations

import argparse
import inspect
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rangeswarm.engine.sim import simulate  # noqa: E402
from rangeswarm.spec.scenario import Scenario, load  # noqa: E402
from rangeswarm.study.generate import random_scenario  # noqa: E402
from rangeswarm.viz.recorder import Recorder  # noqa: E402
from rangeswarm.viz.sinks import open_sinks  # noqa: E402
from rangeswarm.wire.telemetry import StepRecord, records  # noqa: E402


def team(agents: int, steps: int) -> Scenario:
    if agents == 4:
        return replace(load("paper"), steps=steps)
    return random_scenario(agents=agents, seed=1, schedule="sync", policy="alg1", steps=steps)


def sim_step(scenario: Scenario, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        simulate(scenario)
        times.append((time.perf_counter() - t) / scenario.steps)
    return statistics.median(times)


def record_step(scenario: Scenario, repeats: int, wire: bool) -> float:
    """Per-step time of (decode +) Recorder.log, amortized over a whole recording (the
    Recorder buffers steps and sends them in batches, so a per-call median would hide the
    batches); median over ``repeats`` recordings."""
    trace = simulate(scenario)
    payloads = [r.to_wire() for r in records(trace)]
    steps = list(records(trace))
    per_step = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            with open_sinks(f"bench{i}", Path(tmp) / f"{i}.rrd") as sinks:
                recorder = Recorder(sinks.stream, scenario, f"bench{i}")
                t = time.perf_counter()
                for payload, record in zip(payloads, steps, strict=True):
                    recorder.log(StepRecord.from_wire(payload) if wire else record)
                recorder.finish(None)
                per_step.append((time.perf_counter() - t) / len(steps))
    return statistics.median(per_step)


def instants_cost(scenario: Scenario, repeats: int) -> tuple[float, float]:
    """CPU seconds per step of a whole recording (flushed) without and with the instants'
    columns (without: their static, send and finish do nothing), interleaved."""
    from rangeswarm.viz import instants

    parts = ("static", "send", "finish")
    real = {name: getattr(instants.Instants, name) for name in parts}
    steps = list(records(simulate(scenario)))
    cpu: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for on in (True, False) if i % 2 else (False, True):
                for name in parts:
                    setattr(instants.Instants, name,
                            real[name] if on else lambda *a, **kw: None)
                with open_sinks(f"inst{i}{on}", Path(tmp) / f"{i}{on}.rrd") as sinks:
                    t = time.process_time()
                    recorder = Recorder(sinks.stream, scenario, f"inst{i}")
                    for record in steps:
                        recorder.log(record)
                    recorder.finish(None)
                    sinks.stream.flush(timeout_sec=30.0)
                    cpu[on].append((time.process_time() - t) / len(steps))
    for name in parts:
        setattr(instants.Instants, name, real[name])
    return statistics.median(cpu[False]), statistics.median(cpu[True])


def emulator_step(scenario: Scenario, record: bool) -> float | None:
    """Lockstep seconds per step of the emulator, or None if it is not installed: the
    median time between completed steps (first 20 dropped) where ``emulate`` reports
    progress, else the difference of runs of K and 2K steps (startup removed)."""
    try:
        from rangeswarm.channel import emulate  # type: ignore[import-not-found, unused-ignore]
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        def run(steps: int, **kw: Any) -> float:
            out = Path(tmp) / f"{steps}-{record}"
            observer = ["--record", str(out / "session.rrd")] if record else None
            t = time.perf_counter()
            emulate(replace(scenario, steps=steps), out, quiet=True, observer=observer, **kw)
            return time.perf_counter() - t

        if "progress" in inspect.signature(emulate).parameters:
            stamps: list[float] = []
            run(scenario.steps, progress=lambda done, total: stamps.append(time.perf_counter()))
            return statistics.median(np.diff(stamps[20:]).tolist())
        return (run(2 * scenario.steps) - run(scenario.steps)) / scenario.steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--emulator-agents", type=int, nargs="+", default=[4],
                   help="team sizes for the emulator comparison (default 4)")
    p.add_argument("--emulator-steps", type=int, default=300,
                   help="K of the emulator runs (K and 2K are run; default 300)")
    p.add_argument("--emulator-repeats", type=int, default=3)
    p.add_argument("--instants", action="store_true",
                   help="only the cost of the transmission instants (CPU, with and without)")
    args = p.parse_args()

    if args.instants:
        print("recorder CPU per step in microseconds, without and with the instants "
              f"(medians of {args.repeats}, interleaved)")
        for n in args.agents:
            without, with_ = instants_cost(team(n, args.steps), args.repeats)
            print(f"N={n:>4}: {without * 1e6:8.1f} {with_ * 1e6:8.1f}  ratio "
                  f"{with_ / without:.3f}")
        return
    print("per step in microseconds (medians over repeats)")
    print(f"{'N':>4} {'simulate':>10} {'log':>10} {'decode+log':>11} {'log/sim':>9}")
    for n in args.agents:
        s = team(n, args.steps)
        sim = sim_step(s, args.repeats)
        log = record_step(s, args.repeats, wire=False)
        both = record_step(s, args.repeats, wire=True)
        print(f"{n:>4} {sim * 1e6:>10.1f} {log * 1e6:>10.1f} {both * 1e6:>11.1f} "
              f"{log / sim:>9.2f}")

    for n in args.emulator_agents:
        s = team(n, args.emulator_steps)
        bares, recs = [], []
        for _ in range(args.emulator_repeats):  # interleaved, against drifting load
            bare = emulator_step(s, record=False)
            if bare is None:
                print("emulator: the channel package is not importable; comparison skipped")
                return
            recorded = emulator_step(s, record=True)
            assert recorded is not None
            bares.append(bare)
            recs.append(recorded)
        bare, recorded = statistics.median(bares), statistics.median(recs)
        cost = (recorded - bare) / bare
        verdict = "meets" if cost <= 0.20 else "MISSES"
        print(f"emulator N={n}: lockstep step {bare * 1e3:.3f} ms bare, "
              f"{recorded * 1e3:.3f} ms recording: +{cost * 100:.1f} % ({verdict} the "
              f"20 % target)")


if __name__ == "__main__":
    main()
