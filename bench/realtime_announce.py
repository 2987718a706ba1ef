"""Energy and convergence of the real-time range laws on the virtual clock, against lockstep.

``python bench/realtime_announce.py [--steps 400] [--teams 5] [--transit 0.4] [--back 0.1]
[--latency 1.0] [--policies safe_rt,safe_ann] [--spread]``

Runs the production channel service and agents' tick loops on the deterministic virtual
clock (tests/virtual_clock.py: model time, no wall clock, so the machine's load does not
enter the figures) on the ``paper`` scenario and on ``--teams`` generated 8-agent teams on
``random:1-3`` schedules with declared drifts of +2 % and -2 % (alternating). Every report
reaches the channel within ``--transit`` T of its due time and every delivery and ack its
agent within ``--back`` T of publication (uniform; an idle 2-core machine at --speed 10
measured p90 3.9 ms of a 10 ms period, docs/results.md), the model's bound L is
``--latency`` T. Prints per case and policy: energy / lockstep ``safe``, the share of the
energy spent in the second half of the steps, the consensus step (spread <= the
scenario's tolerance) against lockstep ``safe``'s, lost edges and counted violations.
``--spread``: every case also with its agents' phases spread (agent i at i / N of a
period, ``swarm run --phases spread``), as a row of its own beside the aligned one.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from virtual_clock import run_virtual  # type: ignore[import-not-found]  # noqa: E402

from rangeswarm.engine.rtworld import RtWorld  # noqa: E402
from rangeswarm.engine.sim import simulate  # noqa: E402
from rangeswarm.runs.trace import Trace  # noqa: E402
from rangeswarm.spec.scenario import Realtime, Scenario, load  # noqa: E402
from rangeswarm.study.generate import random_scenario  # noqa: E402


def cases(steps: int, teams: int, latency: float) -> dict[str, Scenario]:
    out = {"paper": dataclasses.replace(load("paper"), steps=steps)}
    for seed in range(teams):
        team = random_scenario(8, seed=seed, schedule="random:1-3", policy="safe", steps=steps)
        drifted = tuple(dataclasses.replace(a, drift=0.02 if i % 2 == 0 else -0.02)
                        for i, a in enumerate(team.agents))
        out[f"team{seed}"] = dataclasses.replace(team, agents=drifted)
    return {k: dataclasses.replace(s, realtime=Realtime(latency * s.T)) for k, s in out.items()}


def consensus(positions: np.ndarray, tolerance: float) -> int | None:
    x, y = positions[..., 0], positions[..., 1]
    spread = np.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :]).max((1, 2))
    hit = np.flatnonzero(spread <= tolerance)
    return int(hit[0]) if hit.size else None


def half(energy: np.ndarray) -> float:
    total = float(energy.sum())
    return float(energy[energy.shape[0] // 2:].sum()) / total if total else 0.0


def run(s: Scenario, transit: float, back: float) -> RtWorld:
    """One virtual-clock run: report and delivery delays uniform up to their share of T."""
    rng = np.random.default_rng(1)
    world: RtWorld = run_virtual(s, transit=lambda j, k: float(transit * s.T * rng.uniform()),
                                 back=lambda j, k: float(back * s.T * rng.uniform()))
    return world


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--teams", type=int, default=5)
    p.add_argument("--transit", type=float, default=0.4, help="report delay, at most, in T")
    p.add_argument("--back", type=float, default=0.1, help="delivery delay, at most, in T")
    p.add_argument("--latency", type=float, default=1.0, help="the model's L, in T")
    p.add_argument("--policies", default="safe_rt,safe_ann")
    p.add_argument("--spread", action="store_true",
                   help="also every case with its agents' phases spread (i / N)")
    args = p.parse_args()
    print(f"virtual clock: reports within {args.transit:g} T, deliveries within "
          f"{args.back:g} T, L = {args.latency:g} T, {args.steps} steps")
    print(f"{'case':<7} {'policy':<12} {'E/safe':>7} {'2nd half':>9} {'consensus':>9} "
          f"{'safe':>5} {'lost':>5} {'violations':>10}")
    ratios: dict[str, list[float]] = {}
    for name, s in cases(args.steps, args.teams, args.latency).items():
        ref: Trace = simulate(s.with_policy("safe"))
        e_ref = float(ref.energy.sum())
        c_ref = consensus(ref.positions, s.tolerance)
        policies = args.policies.split(",")
        variants = [(policy, policy, s) for policy in policies]  # (row label, policy, case)
        if args.spread:
            variants += [(f"{policy}/spr", policy, s.with_spread_phases())
                         for policy in policies]
        for label, policy, case in variants:
            world = run(case.with_policy(policy), args.transit, args.back)
            model = world.assume.summary()["realtime_model"]
            ratio = float(world.energy.sum()) / e_ref
            ratios.setdefault(label, []).append(ratio)
            print(f"{name:<7} {label:<12} {ratio:>7.3f} {half(world.energy):>9.2e} "
                  f"{consensus(world.positions, s.tolerance)!s:>9} {c_ref!s:>5} "
                  f"{int(world.lost.sum()):>5} {sum(model['violations'].values()):>10}",
                  flush=True)
    for label, r in ratios.items():
        print(f"{label}: energy / lockstep safe, median {np.median(r):.3f}, max {max(r):.3f}")


if __name__ == "__main__":
    main()
