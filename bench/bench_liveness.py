"""Liveness and fault figures of the lockstep emulator, measured in one run.

``python bench/bench_liveness.py [--repeats 3]``

1. Detection latency of an agent killed from outside (SIGKILL) and of a hung one
   (SIGSTOP: noticed through the lease, rangeswarm.net.bridge.LEASE_MS): wall time from
   the signal to the channel's "died" event; median and max over ``--repeats`` runs of
   the paper scenario.
2. Time per step of the paper scenario with no fault, with loss 0.3, and with a crash and
   restart (mean over the steps after the first 20, from steps.bin's growth), side by side.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.channel import emulate
from rangeswarm.engine.steplog import LOG_NAME, record_dtype
from rangeswarm.spec.scenario import PAPER, Crash, Faults, Scenario


def steps_on_disk(out: Path, n: int) -> int:
    try:
        return max(0, ((out / LOG_NAME).stat().st_size - 16) // record_dtype(n).itemsize)
    except FileNotFoundError:
        return 0


def detection(sig: signal.Signals, work: Path, run: str) -> float:
    scenario, out = replace(PAPER, steps=400), work / run
    job = threading.Thread(target=emulate, args=(scenario, out), kwargs={"run": run})
    job.start()
    while steps_on_disk(out, scenario.n) < 50:
        time.sleep(0.005)
    victim = next(p for p in psutil.Process().children(recursive=True)
                  if run in p.cmdline() and p.cmdline()[p.cmdline().index("--id") + 1] == "1")
    t0 = time.time()
    victim.send_signal(sig)
    job.join()
    summary = json.loads((out / "summary.json").read_text())
    died = next(e["time"] for e in summary["events"] if e["kind"] == "died")
    return float(summary.get("epoch", 0.0) + died - t0)  # events count from the epoch


def step_time(scenario: Scenario, out: Path) -> float:
    """Mean wall time per completed step after the first 20 (startup excluded)."""
    job = threading.Thread(target=emulate, args=(scenario, out))
    job.start()
    start: tuple[float, int] | None = None
    last = (0.0, 0)
    while job.is_alive():
        done = steps_on_disk(out, scenario.n)
        if done > last[1]:
            last = (time.perf_counter(), done)
            if start is None and done >= 20:
                start = last
        time.sleep(0.0005)
    job.join()
    assert start is not None and last[1] > start[1]
    return (last[0] - start[0]) / (last[1] - start[1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for sig in (signal.SIGKILL, signal.SIGSTOP):
            lat = [detection(sig, work, f"b{sig.name}{i}") for i in range(args.repeats)]
            print(f"{sig.name:8s} detected after: median {statistics.median(lat) * 1e3:7.1f} ms"
                  f", max {max(lat) * 1e3:7.1f} ms ({args.repeats} runs)")
        base = replace(PAPER, steps=600)
        cases = {
            "no fault": base,
            "loss 0.3": replace(base, faults=Faults(loss=0.3)),
            "crash+restart": replace(base, faults=Faults(crashes=(Crash(0, 100, 300),))),
        }
        times = {name: step_time(s, work / name.replace(" ", "_")) for name, s in cases.items()}
        for name, t in times.items():
            print(f"{name:14s} {t * 1e3:6.3f} ms/step  ratio to no fault "
                  f"{t / times['no fault']:5.2f}")


if __name__ == "__main__":
    main()
