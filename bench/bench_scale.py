"""Scale-out figures, measured side by side in one run (docs/deploy.md, "Large runs").

``python bench/bench_scale.py [--sizes 100:50:100 1000:500:30 5000:2500:6] [--per-agent]
[--procs 200] [--proc-steps 40] [--skip-procs]``

1. Lockstep steps/s of ``channel.emulate`` with packed agents: for each N:M:K, a generated
   synchronous scenario of N agents (T = 0.5 / N < 1/N), M agents per process (ceil(N/M)
   processes), K steps, on the bundled wire (and with ``--per-agent`` also on one message
   per agent each way, ``emulate(bundle=False)``, in the next row); median time between
   completed steps (steps 2..K) and the run's total time including start-up; CPU seconds
   per step of the channel process and of all agent processes together (``cpu/core ms`` =
   max(channel, agents / cores)): a bound on the step time of an idle machine, less
   sensitive than wall time to other load.
2. The channel's own per-step work (World.transmit + encoding the deliveries in one bundle
   per process), sparse (what the channel runs) against the dense N x N laws
   (laws.delivery, dense lost edges and wire.encode_deliveries), medians over the same
   positions, and their ratio.
3. The compute floor of one packed agent process, per agent per step, no Zenoh:
   AgentState.on_delivery with decoding its Delivery and encoding its Report (per-agent
   wire), and with its share of decoding and splitting one DeliveryBundle and gathering
   and encoding one ReportBundle (bundled wire).
4. ``swarm run`` of a generated 200-agent scenario (T = 0.002) with 200 separate agent
   processes: wall time to completion, and memory of the agent processes sampled once
   the clock runs (RSS total and per process, USS per process).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.agents.state import AgentState
from rangeswarm.channel import emulate
from rangeswarm.engine.steplog import steps_on_disk
from rangeswarm.engine.world import World
from rangeswarm.model.laws import delivery, pairwise_distances
from rangeswarm.spec.scenario import to_toml
from rangeswarm.study.generate import random_scenario
from rangeswarm.wire.bundle import ReportBundle, decode_delivery_bundle, decode_report_bundle
from rangeswarm.wire.messages import decode_delivery, decode_report, encode_deliveries

ROOT = Path(__file__).resolve().parent.parent


def _cpu(p: psutil.Process) -> float:
    try:
        t = p.cpu_times()
    except psutil.Error:
        return 0.0
    return float(t.user + t.system)


def _agent_procs(me: psutil.Process) -> list[psutil.Process]:
    out = []
    for c in me.children():
        try:
            if "rangeswarm.agents" in c.cmdline():
                out.append(c)
        except psutil.Error:
            pass
    return out


def lockstep(n: int, per_process: int, steps: int,
             bundle: bool = True) -> tuple[float, float, float, float]:
    """Median s between completed steps (first two dropped), total s incl. start-up, and
    CPU s per step (same steps) of the channel and of all agent processes together."""
    scenario = random_scenario(n, seed=1, schedule="sync", steps=steps)
    stamps: list[float] = []
    cpu: dict[int, tuple[float, float]] = {}
    me = psutil.Process()

    def progress(done: int, total: int) -> None:
        stamps.append(time.perf_counter())
        if done in (2, total - 1):
            cpu[done] = (_cpu(me), sum(_cpu(c) for c in _agent_procs(me)))

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        emulate(scenario, Path(tmp) / "run", agents_per_process=per_process, progress=progress,
                bundle=bundle)
    total = time.perf_counter() - t0
    span = steps - 3
    return (statistics.median(b - a for a, b in itertools.pairwise(stamps[1:])), total,
            (cpu[steps - 1][0] - cpu[2][0]) / span, (cpu[steps - 1][1] - cpu[2][1]) / span)


def channel_work(n: int, per_process: int, reps: int = 5) -> tuple[float, float, int]:
    """Median s per step of the channel's transmit + encode (one bundle per process, as
    run): sparse, dense; deliveries."""
    s = random_scenario(n, seed=1, schedule="sync", steps=10)
    sent, ranges = np.ones(n, dtype=np.bool_), s.initial_ranges()
    nxt = np.ones(n, dtype=np.int64)
    sparse, dense = [], []
    pairs = 0
    groups = [np.arange(a, min(n, a + per_process)) for a in range(0, n, per_process)]
    for _ in range(reps):
        world = World(s)
        t0 = time.perf_counter()
        air = world.transmit(sent, ranges, nxt)
        air.bundles(groups)
        sparse.append(time.perf_counter() - t0)
        pairs = air.pairs.sender.size
        last = np.zeros((n, n), dtype=np.bool_)
        t0 = time.perf_counter()
        dist = pairwise_distances(world.positions)
        heard = delivery(dist, ranges, sent)
        np.sum(last & ~heard, axis=-1)
        np.copyto(last, heard, where=sent[:, None])
        encode_deliveries(0, heard, world.positions, nxt, sent, dist)
        dense.append(time.perf_counter() - t0)
    return statistics.median(sparse), statistics.median(dense), pairs


def agent_floor(n: int, steps: int = 5, bundled: bool = False) -> float:
    """Median s per agent per step of decode + AgentState.on_delivery + encode: per-agent
    messages, or (``bundled``) one DeliveryBundle split for all n agents and one
    ReportBundle gathered from their reports."""
    s = random_scenario(n, seed=1, schedule="sync", steps=steps + 1)
    world = World(s)
    agents = [AgentState(s, i) for i in range(n)]
    reports = [decode_report(a.report().to_wire(), n) for a in agents]
    everyone = [np.arange(n)]
    times = []
    for _ in range(steps):
        air = world.transmit(np.array([r.sends for r in reports]),
                             np.array([r.range or 0.0 for r in reports]),
                             np.array([r.next_k for r in reports]))
        if bundled:
            (wire,) = air.bundles(everyone)
            t0 = time.perf_counter()
            split = decode_delivery_bundle(wire, n).split()
            gathered = ReportBundle.gather([a.on_delivery(d) for a, d in zip(agents, split,
                                                                             strict=True)])
            encoded = gathered.to_wire()
            times.append((time.perf_counter() - t0) / n)
            b = decode_report_bundle(encoded, n)
            assert b.controls is not None
            controls = b.controls
            reports = [a.report() for a in agents]
        else:
            per_agent = air.wire()
            t0 = time.perf_counter()
            out = [a.on_delivery(decode_delivery(w, n)).to_wire()
                   for a, w in zip(agents, per_agent, strict=True)]
            times.append((time.perf_counter() - t0) / n)
            reports = [decode_report(r, n) for r in out]
            controls = np.array([r.control for r in reports])
        world.advance(controls)
    return statistics.median(times)


def separate_processes(n: int, steps: int) -> tuple[float, int, float, float, float]:
    """``swarm run`` with n agent processes: wall s, returncode, RSS total MB, median RSS
    and USS per agent process (MB), sampled once the first step is on disk."""
    scenario = random_scenario(n, seed=2, schedule="sync", steps=steps, T=0.002)
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "s.toml", Path(tmp) / "run"
        path.write_text(to_toml(scenario))
        t0 = time.perf_counter()
        launcher = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", "run", str(path),
                                     "--out", str(out), "--quiet", "--no-record"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        rss: list[float] = []
        uss: list[float] = []
        try:
            while launcher.poll() is None and steps_on_disk(out) < 1:
                time.sleep(0.2)
            try:
                children = psutil.Process(launcher.pid).children()
            except psutil.Error:  # the launcher is gone already (a failed run)
                children = []
            for child in children:
                try:
                    info = child.memory_full_info()
                    rss.append(info.rss / 2**20)
                    uss.append(info.uss / 2**20)
                except psutil.Error:
                    pass
            _, err = launcher.communicate(timeout=600)
        finally:
            if launcher.poll() is None:
                launcher.terminate()
                launcher.wait(30)
        wall = time.perf_counter() - t0
        if launcher.returncode != 0:
            print(err.decode(errors="replace")[-2000:], file=sys.stderr)
        done = steps_on_disk(out)
    print(f"  separate processes: {len(rss)} agent processes sampled, {done}/{steps} steps")
    return (wall, launcher.returncode, sum(rss), statistics.median(rss or [0.0]),
            statistics.median(uss or [0.0]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="+", default=["100:50:100", "1000:500:30", "5000:2500:6"],
                   help="N:M:K (agents, agents per process, steps)")
    p.add_argument("--procs", type=int, default=200)
    p.add_argument("--proc-steps", type=int, default=40)
    p.add_argument("--skip-procs", action="store_true")
    p.add_argument("--per-agent", action="store_true",
                   help="also run each size on the per-agent wire (bundle=False)")
    args = p.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    cores = os.cpu_count() or 1
    print(f"load average {os.getloadavg()[0]:.1f} on {cores} cores")
    print(f"{'N':>5} {'M':>5} {'procs':>5} {'wire':>9} {'steps':>5} {'ms/step':>8} "
          f"{'steps/s':>8} {'total s':>8} {'ch cpu':>7} {'ag cpu':>7} {'cpu/core':>8} "
          f"{'chan ms':>8} {'dense ms':>9} {'ratio':>6} {'pairs':>6} {'agent us':>8} "
          f"{'bundle us':>9}", flush=True)
    for size in args.sizes:
        n, m, k = (int(v) for v in size.split(":"))
        sparse, dense, pairs = channel_work(n, m)
        floor, bundled = agent_floor(n), agent_floor(n, bundled=True)
        for wire in ("bundle", "per-agent") if args.per_agent else ("bundle",):
            step, total, ch, ag = lockstep(n, m, k, bundle=wire == "bundle")
            bound = max(ch, ag / cores)
            print(f"{n:>5} {m:>5} {-(-n // m):>5} {wire:>9} {k:>5} {step * 1e3:>8.1f} "
                  f"{1 / step:>8.1f} {total:>8.1f} {ch * 1e3:>7.0f} {ag * 1e3:>7.0f} "
                  f"{bound * 1e3:>8.0f} {sparse * 1e3:>8.2f} {dense * 1e3:>9.2f} "
                  f"{dense / sparse:>6.1f} {pairs:>6} {floor * 1e6:>8.0f} "
                  f"{bundled * 1e6:>9.0f}", flush=True)
            print(f"load average {os.getloadavg()[0]:.1f}", flush=True)
    print("ch cpu / ag cpu: CPU ms per step of the channel / of all agent processes; "
          "cpu/core = max(ch, ag / cores).\n"
          "chan ms / dense ms: the channel's transmit + delivery encoding per step, sparse "
          "(as run) and with the dense N x N laws; ratio = dense / sparse.\n"
          "agent us / bundle us: decode + AgentState.on_delivery + encode, per agent per step "
          "(no Zenoh), per-agent wire / bundled wire.")
    if not args.skip_procs:
        wall, rc, total_rss, rss, uss = separate_processes(args.procs, args.proc_steps)
        print(f"swarm run, {args.procs} agent processes, {args.proc_steps} steps, T = 0.002: "
              f"exit {rc}, {wall:.1f} s wall; agent RSS total {total_rss:.0f} MB, per process "
              f"median RSS {rss:.1f} MB, USS {uss:.1f} MB")


if __name__ == "__main__":
    main()
