"""Real-time capacity: the knee in reports/s, beside lockstep's reports/s, in one run.

``python bench/realtime_capacity.py [--agents 8 64 256] [--per-process 1 1 32]
[--start 250] [--factor 1.5] [--seconds 4] [--min-steps 40] [--repeats 3]
[--schedule random:1-3] [--base DIR] [--spread] [--floor] [--quick]``

For each N (``--per-process M``: agents packed M to a process, ``--agents-per-process``),
on ``random_scenario(N, seed=1, schedule)`` (T = min(0.1, 0.5 / N), L = T):

1. Lockstep: ``channel.emulate`` without recorder, ``--repeats`` runs; reports/s = N over
   the median time between completed steps (the first 10 dropped).
2. Real time: ``channel.emulate(clock="realtime")`` without recorder at offered rates ``--start``,
   ``--start * --factor``, ... reports/s (speed = rate T / N), each run ``--seconds`` of
   clock (at least ``--min-steps`` own steps). At each rate, ``--repeats`` runs; the rate
   passes while the median of the runs' report lateness p99 (``summary.json``
   ``realtime_model.lateness_ms``: arrival at the channel minus the report's due time)
   stays within the model's bound L (``latency_bound_ms``, L / speed of wall time). The
   ladder stops after ``--misses`` (2) failing rates in a row (a shared machine's stall
   can fail one); the knee is the last rate that passed. Since the knee moves with the
   machine's load, the CPU capacity is printed too: the cores over the channel's and the
   agents' CPU per report (median over the rungs).
   Beside it per rate: the late share (late reports / reports), report latency p50/p99,
   the CPU per offered report of the channel (the launcher's process) and of the agent
   processes (all threads, sampled every 0.25 s over the clock's window), and
   whether the run was representative (``summary.json``).

Every run is a fresh worker process. ``--base DIR``: also run every rung with the checkout
at DIR (``PYTHONPATH=DIR``), alternating which side goes first; the table then gives both
sides and their ratios (knee; channel's and agents' CPU per report at the rates both
ran). ``--spread``: also this checkout with the agents' phases spread (agent i ticks at
i / N of a period, ``swarm run --phases spread``) as a side of its own, ``spread``.
``--floor``: for each N run one agent to a process, also the transport's floor
(bench/transport_floor.py: Zenoh alone, as many client processes, the real-time runs'
puts per report, trivial callbacks) at ``--start`` reports/s, ``--repeats`` times: the
least CPU a report costs with one session per agent, and the CPU capacity it leaves.
``--quick``: N = 8 and 64, one run per rung, factor 2, 2 s of clock. Medians
throughout; the 1-min load averages around the runs are printed (the machine is shared).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

from bench import transport_floor  # noqa: E402

Figures = dict[str, Any]


def _scenario(n: int, schedule: str, steps: int) -> Any:
    from rangeswarm.study.generate import random_scenario

    return random_scenario(n, seed=1, schedule=schedule, steps=steps)


def lockstep(n: int, m: int, schedule: str, steps: int) -> Figures:
    """One lockstep run: reports/s from the median gap between completed steps."""
    from rangeswarm.channel import emulate

    stamps: list[float] = []
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        emulate(_scenario(n, schedule, steps), Path(tmp) / "run", agents_per_process=m,
                progress=lambda done, total: stamps.append(time.perf_counter()))
    gaps = [b - a for a, b in itertools.pairwise(stamps[10:])]
    return {"rate": n / statistics.median(gaps), "load": (load, os.getloadavg()[0])}


def realtime(n: int, m: int, schedule: str, rate: float, seconds: float,
             min_steps: int, spread: bool = False) -> Figures:
    """One real-time run at an offered ``rate`` reports/s (``spread``: agent i ticking at
    phase i / N): its latency figures."""
    from rangeswarm.channel import emulate

    T = _scenario(n, schedule, 2).T
    speed = rate * T / n
    steps = max(min_steps, round(seconds * rate / n))
    scenario = dataclasses.replace(_scenario(n, schedule, steps), steps=steps)
    if spread:
        scenario = scenario.with_spread_phases()
    load = os.getloadavg()[0]
    samples: list[tuple[float, float, float]] = []  # wall, channel CPU, agents' CPU
    stop = threading.Event()
    sampler = threading.Thread(target=_sample, args=(samples, stop), daemon=True)
    sampler.start()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        emulate(scenario, out, clock="realtime", speed=speed, agents_per_process=m)
        s = json.loads((out / "summary.json").read_text())
    stop.set()
    sampler.join()
    # the clock's window: from half a second after the epoch to the last sample before
    # the end (start-up and shut-down left out)
    end = s["epoch"] + steps * T / speed
    window = [x for x in samples if s["epoch"] + 0.5 <= x[0] <= end]
    first, last = (window[0], window[-1]) if len(window) > 1 else (samples[0], samples[-1])
    span_reports = max(1e-9, (last[0] - first[0]) * rate)
    model = s["realtime_model"]
    reports = model["lateness_ms"].get("count", 0)
    puts = s["delivery_latency_ms"].get("count", 0) + s["transmissions"]  # deliveries, acks
    return {"rate": rate, "speed": speed, "steps": steps,
            "p99_late": model["lateness_ms"].get("p99", float("inf")),
            "bound": model["latency_bound_ms"],
            "late": model["violations"]["late_reports"] / max(1, reports),
            "lat50": s["latency_ms"].get("p50", float("nan")),
            "lat99": s["latency_ms"].get("p99", float("nan")),
            "cpu": (last[1] - first[1]) / span_reports,
            "agent_cpu": (last[2] - first[2]) / span_reports,
            "representative": bool(s.get("representative")),
            "fan": puts / max(1, reports), "load": (load, os.getloadavg()[0])}


def _sample(samples: list[tuple[float, float, float]], stop: threading.Event) -> None:
    """Every 0.25 s: the wall time, this process's CPU (the channel, all threads) and its
    children's (the agent processes, all threads)."""
    import psutil

    me = psutil.Process()
    while not stop.wait(0.25):
        try:
            kids = sum(sum(k.cpu_times()[:2]) for k in me.children())
            samples.append((time.time(), sum(me.cpu_times()[:2]), kids))
        except psutil.Error:
            continue


def worker(root: Path | None, job: dict[str, Any]) -> Figures:
    """``job`` in a fresh process, with the checkout at ``root`` (None: this one)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(root or ROOT)
    cmd = [sys.executable, str(HERE), "--worker", json.dumps(job)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(root or ROOT),
                         check=False)
    if out.returncode:
        raise RuntimeError(f"worker {job} failed:\n{out.stderr[-2000:]}")
    result: Figures = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _med(runs: list[Figures], key: str) -> float:
    return float(statistics.median(r[key] for r in runs))


def _loads(runs: list[Figures]) -> str:
    xs = [x for r in runs for x in r["load"]]
    return f"{min(xs):.1f}-{max(xs):.1f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, nargs="+")
    p.add_argument("--per-process", type=int, nargs="+", metavar="M")
    p.add_argument("--start", type=float, default=250.0, help="first offered reports/s")
    p.add_argument("--factor", type=float)
    p.add_argument("--seconds", type=float, help="clock seconds per real-time run")
    p.add_argument("--min-steps", type=int, default=40)
    p.add_argument("--lockstep-steps", type=int, default=150)
    p.add_argument("--repeats", type=int)
    p.add_argument("--max-rate", type=float, default=20000.0)
    p.add_argument("--misses", type=int, default=2,
                   help="failing rungs in a row that end the ladder (one may be noise)")
    p.add_argument("--schedule", default="random:1-3")
    p.add_argument("--base", type=Path, metavar="DIR", help="also run the checkout at DIR")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--spread", action="store_true",
                   help="also this checkout with spread phases (agent i at i / N of a "
                   "period: swarm run --phases spread), side by side")
    p.add_argument("--floor", action="store_true",
                   help="also the transport's floor (bench/transport_floor.py) per N")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        job = json.loads(a.worker)
        kind = job.pop("kind")
        run: dict[str, Callable[..., Figures]] = {
            "lockstep": lockstep, "realtime": realtime, "floor": transport_floor.floor}
        print(json.dumps(run[kind](**job)))
        return
    agents = a.agents or ([8, 64] if a.quick else [8, 64, 256])
    per = a.per_process or [32 if n >= 256 else 1 for n in agents]
    if len(per) != len(agents):
        p.error("give one --per-process value per --agents value")
    factor = a.factor or (2.0 if a.quick else 1.5)
    seconds = a.seconds or (2.0 if a.quick else 4.0)
    repeats = a.repeats or (1 if a.quick else 3)
    sides: list[tuple[str, Path | None]] = [("base", a.base.resolve())] if a.base else []
    sides.append(("new", None))
    if a.spread:
        sides.append(("spread", None))  # this checkout, agent i at phase i / N
    print(f"load average {os.getloadavg()[0]:.1f} at start; {os.cpu_count()} cores; "
          f"schedule {a.schedule}; L = T; medians of {repeats}")
    summary: list[str] = []
    for n, m in zip(agents, per, strict=True):
        lock: dict[str, list[Figures]] = {name: [] for name, _ in sides}
        for r in range(repeats):
            for name, root in (sides if r % 2 == 0 else sides[::-1]):
                lock[name].append(worker(root, {"kind": "lockstep", "n": n, "m": m,
                                                "schedule": a.schedule,
                                                "steps": a.lockstep_steps}))
        knee: dict[str, float] = {}
        failed: dict[str, float] = {}
        cpu: dict[str, dict[float, float]] = {name: {} for name, _ in sides}
        agcpu: dict[str, dict[float, float]] = {name: {} for name, _ in sides}
        print(f"\nN = {n}, {m} per process: lockstep " + ", ".join(
            f"{name} {_med(lock[name], 'rate'):.0f} reports/s (load {_loads(lock[name])})"
            for name, _ in sides))
        print(f"{'side':>5} {'rate/s':>7} {'speed':>7} {'steps':>5} {'late p99':>9} "
              f"{'bound':>7} {'late %':>6} {'lat p50':>8} {'lat p99':>8} {'us/rep':>7} "
              f"{'repr':>4} {'load':>9}   (ms)")
        rate, active = a.start, [s for s in sides]
        misses = {name: 0 for name, _ in sides}  # failing rungs in a row
        fans: list[list[Figures]] = []  # this checkout's runs, for the floor's puts per report
        while active and rate <= a.max_rate:
            runs: dict[str, list[Figures]] = {name: [] for name, _ in active}
            for r in range(repeats):
                for name, root in (active if r % 2 == 0 else active[::-1]):
                    job = {"kind": "realtime", "n": n, "m": m, "schedule": a.schedule,
                           "rate": rate, "seconds": seconds, "min_steps": a.min_steps}
                    runs[name].append(worker(root, job | ({"spread": True}
                                                          if name == "spread" else {})))
            fans.append(runs.get("new", []))
            for name, root in list(active):
                rs = runs[name]
                p99, bound = _med(rs, "p99_late"), _med(rs, "bound")
                cpu[name][rate] = _med(rs, "cpu")
                agcpu[name][rate] = _med(rs, "agent_cpu")
                print(f"{name:>5} {rate:7.0f} {_med(rs, 'speed'):7.3g} {rs[0]['steps']:5d} "
                      f"{p99:9.2f} {bound:7.2f} {100 * _med(rs, 'late'):6.2f} "
                      f"{_med(rs, 'lat50'):8.2f} {_med(rs, 'lat99'):8.2f} "
                      f"{1e6 * _med(rs, 'cpu'):7.0f} {1e6 * _med(rs, 'agent_cpu'):6.0f} "
                      f"{sum(x['representative'] for x in rs):>2}/{len(rs)} "
                      f"{_loads(rs):>9}", flush=True)
                if p99 <= bound:
                    knee[name], misses[name] = rate, 0
                    failed.pop(name, None)
                else:
                    failed.setdefault(name, rate)
                    misses[name] += 1
                    if misses[name] >= a.misses:
                        active.remove((name, root))
            rate *= factor
        if a.floor and m == 1:
            fan = statistics.median(x["fan"] for rs in fans for x in rs)
            fl = [worker(None, {"kind": "floor", "n": n, "rate": a.start, "fan": fan,
                                "seconds": seconds}) for _ in range(repeats)]
            us = _med(fl, "router_us") + _med(fl, "clients_us")
            line = (f"N = {n:>3}: transport floor at {a.start:.0f} reports/s, {fan:.2f} puts "
                    f"per report: router {_med(fl, 'router_us'):.0f} us, clients "
                    f"{_med(fl, 'clients_us'):.0f} us per report, latency p50 "
                    f"{_med(fl, 'lat50_ms'):.2f} ms, p99 {_med(fl, 'lat99_ms'):.2f} ms; "
                    f"floor CPU capacity {1e6 * (os.cpu_count() or 1) / us:.0f} reports/s")
            print(line)
            summary.append(line)
        for name, _ in sides:
            lk, kn = _med(lock[name], "rate"), knee.get(name, 0.0)
            per = [cpu[name][x] + agcpu[name][x] for x in cpu[name]]
            cap = (os.cpu_count() or 1) / statistics.median(per) if per else float("nan")
            line = (f"N = {n:>3}, M = {m:>2}, {name}: knee {kn:.0f} reports/s (fails from "
                    f"{failed.get(name, float('nan')):.0f}), lockstep {lk:.0f} reports/s, "
                    f"knee / lockstep {kn / lk:.2f}; CPU capacity {cap:.0f} reports/s")
            print(line)
            summary.append(line)
        first = sides[0][0]
        for other, _ in sides[1:]:  # each side against the first, at the rates both ran
            common = sorted(set(cpu[first]) & set(cpu[other]))
            ratios = [cpu[other][x] / cpu[first][x] for x in common if cpu[first][x] > 0]
            aratios = [agcpu[other][x] / agcpu[first][x] for x in common
                       if agcpu[first][x] > 0]
            kb, kr = knee.get(first, 0.0), knee.get(other, 0.0)
            kratio = kr / kb if kb else float("nan")
            cratio = statistics.median(ratios) if ratios else float("nan")
            lratio = _med(lock[other], "rate") / _med(lock[first], "rate")
            aratio = statistics.median(aratios) if aratios else float("nan")
            line = (f"N = {n:>3}: {other} / {first}: knee {kratio:.2f}x; CPU per report "
                    f"(median over the {len(ratios)} rates both ran): channel {cratio:.2f}x, "
                    f"agents {aratio:.2f}x; lockstep reports/s {lratio:.2f}x")
            print(line)
            summary.append(line)
    print("\n" + "\n".join(summary))
    print("rate/s: offered reports/s (N speed / T); late p99: report lateness p99 (arrival "
          "minus due time); bound: L / speed; late %: late reports; us/rep: the channel "
          "process's CPU per offered report (all threads, over the clock's window); ag us: "
          "the agent processes' (all of them, all threads); repr: representative runs. "
          "CPU capacity: the cores over the channel's and agents' CPU per report (median "
          "over the rungs): the rate that would keep every core busy.")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
