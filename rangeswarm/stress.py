"""Stress runs (docs/stress.md): many random scenarios, every policy on each, batched.

``run_stress`` generates B scenarios with a connected initial graph from one root seed, runs
each policy on all of them with ``simulate_batch`` (in chunks, to bound memory), and audits
every trace: lost edges and the first one, consensus within K, total energy against the
fixed-range baseline and against the clairvoyant lower bound. Trials that lose an edge are
written as scenario TOML files that replay them exactly.
"""

from __future__ import annotations

import csv
import json
import statistics
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rangeswarm.audit import Edge, clairvoyant_energy, first_lost_edge
from rangeswarm.compare import compare_traces
from rangeswarm.generate import random_scenario
from rangeswarm.scenario import Scenario, to_toml
from rangeswarm.sim import simulate_batch
from rangeswarm.trace import Trace


class Progress(Protocol):
    """(completed trials, total trials, what runs now: ``policy NAME``)."""

    def __call__(self, done: int, total: int, note: str = "") -> None: ...


Emulate = Callable[..., Trace]  # channel.emulate(scenario, out, quiet=True) -> Trace
CHUNK = 250  # scenarios per simulate_batch call


@dataclass(frozen=True)
class StressConfig:
    agents: int
    trials: int
    schedule: str
    policies: tuple[str, ...]
    steps: int
    seed: int


@dataclass(frozen=True)
class TrialResult:
    """One (trial, policy) run."""

    trial: int
    policy: str
    seed: int
    energy: float
    fixed_energy: float
    bound: float
    lost_edges: int
    first_lost: Edge | None
    consensus_step: int | None
    final_spread: float
    reproducer: str | None = None


@dataclass
class StressResult:
    config: StressConfig
    scenarios: list[Scenario]  # trial t's scenario, with the first policy listed
    trials: list[TrialResult] = field(default_factory=list)
    traces: dict[tuple[int, str], Trace] = field(default_factory=dict)  # kept for --emulate

    def rows(self, policy: str) -> list[TrialResult]:
        return [r for r in self.trials if r.policy == policy]


def trial_seeds(seed: int, trials: int) -> list[int]:
    """The scenario seed of each trial: children of the root seed (reproducible)."""
    state = np.random.SeedSequence(seed).generate_state(trials, dtype=np.uint32)
    return [int(s) for s in state]


def trial_scenarios(cfg: StressConfig) -> list[Scenario]:
    """The B random scenarios of a stress run (policy: the first one listed)."""
    return [
        random_scenario(cfg.agents, seed=s, schedule=cfg.schedule, policy=cfg.policies[0],
                        steps=cfg.steps, name=f"stress-s{cfg.seed}-t{t}")
        for t, s in enumerate(trial_seeds(cfg.seed, cfg.trials))
    ]


def audit(trial: int, trace: Trace) -> TrialResult:
    summary = trace.summary()
    return TrialResult(
        trial=trial, policy=trace.scenario.policy, seed=trace.scenario.seed,
        energy=summary["total_energy"], fixed_energy=summary["fixed_range_energy"],
        bound=clairvoyant_energy(trace), lost_edges=summary["lost_edges"],
        first_lost=first_lost_edge(trace), consensus_step=summary["consensus_step"],
        final_spread=summary["final_spread"],
    )


def run_stress(cfg: StressConfig, progress: Progress | None = None, keep: int = 0) -> StressResult:
    """Run every policy on every trial; keep the traces of the first ``keep`` trials."""
    scenarios = trial_scenarios(cfg)
    chunks = [scenarios[i:i + CHUNK] for i in range(0, len(scenarios), CHUNK)]
    total = len(cfg.policies) * len(scenarios)  # trials, every policy
    result = StressResult(cfg, scenarios)
    done = 0
    for policy in cfg.policies:
        start = 0
        for chunk in chunks:
            def tick(k: int, steps: int, base: int = done, size: int = len(chunk),
                     policy: str = policy) -> None:
                if progress is not None:  # trials of the chunk done in proportion
                    progress(base + size * k // max(1, steps), total, f"policy {policy}")

            traces = simulate_batch([s.with_policy(policy) for s in chunk], tick)
            for offset, trace in enumerate(traces):
                t = start + offset
                result.trials.append(audit(t, trace))
                if t < keep:
                    result.traces[(t, policy)] = trace
            start += len(chunk)
            done += len(chunk)
    return result


def reproducer_text(scenario: Scenario, edge: Edge, lost: int) -> str:
    """A scenario file that replays a lossy trial, its first lost edge named on top."""
    names = scenario.names()
    head = [
        f"# Reproducer: policy {scenario.policy} loses {lost} edge(s) in this scenario.",
        f"# first lost edge: step {edge.step}, sender {edge.sender}, receiver {edge.receiver} "
        f"(0-based ids; agents {names[edge.sender]} -> {names[edge.receiver]})",
        f"# replay: swarm simulate {scenario.name}.toml",
    ]
    return "\n".join(head) + "\n" + to_toml(scenario)


def write_reproducers(result: StressResult, out: Path) -> None:
    """Save every lossy (trial, policy) as out/reproducers/<name>.toml and note the path."""
    for idx, row in enumerate(result.trials):
        if row.first_lost is None:
            continue
        s = result.scenarios[row.trial].with_policy(row.policy)
        name = f"{s.name}-{row.policy}"
        s = replace(s, name=name)
        path = out / "reproducers" / f"{name}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(reproducer_text(s, row.first_lost, row.lost_edges))
        result.trials[idx] = replace(row, reproducer=str(path))


def _quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    q = np.quantile(np.asarray(values, dtype=np.float64), [0.25, 0.5, 0.75])
    return float(q[0]), float(q[1]), float(q[2])


def policy_summary(result: StressResult, policy: str) -> dict[str, Any]:
    """The per-policy figures of the stress table."""
    rows = result.rows(policy)
    energy = [r.energy for r in rows]
    q1, med, q3 = _quartiles(energy)
    to_fixed = [r.energy / r.fixed_energy if r.fixed_energy > 0 else 1.0 for r in rows]
    to_bound = [r.energy / r.bound if r.bound > 0 else 1.0 for r in rows]
    return {
        "policy": policy,
        "trials": len(rows),
        "trials_with_lost_edge": sum(r.lost_edges > 0 for r in rows),
        "lost_edges": sum(r.lost_edges for r in rows),
        "consensus_rate": sum(r.consensus_step is not None for r in rows) / len(rows),
        "energy_median": med,
        "energy_q25": q1,
        "energy_q75": q3,
        "energy_iqr": q3 - q1,
        "energy_mean": statistics.fmean(energy),
        "vs_fixed_median": float(np.median(to_fixed)),
        "vs_bound_median": float(np.median(to_bound)),
    }


def format_table(result: StressResult) -> str:
    cfg = result.config
    w = max(8, *map(len, cfg.policies))  # the policy column fits the longest name
    lines = [
        f"stress: {cfg.trials} trials, {cfg.agents} agents, {cfg.steps} steps, "
        f"schedule {cfg.schedule}, seed {cfg.seed}",
        f"{'policy':<{w}} {'lossy':>7} {'lost':>6} {'consensus':>9} {'energy med':>11} "
        f"{'IQR':>10} {'/fixed':>7} {'/bound':>7}",
    ]
    for p in cfg.policies:
        s = policy_summary(result, p)
        lines.append(
            f"{p:<{w}} {s['trials_with_lost_edge']:>7} {s['lost_edges']:>6} "
            f"{s['consensus_rate']:>9.1%} {s['energy_median']:>11.4g} {s['energy_iqr']:>10.4g} "
            f"{s['vs_fixed_median']:>7.3f} {s['vs_bound_median']:>7.3f}"
        )
    lines.append("lossy: trials with a lost edge; /fixed, /bound: medians of per-trial ratios "
                 "to the fixed-range energy and to the clairvoyant bound")
    return "\n".join(lines)


def _row(r: TrialResult) -> dict[str, Any]:
    d = asdict(r)
    d["first_lost"] = r.first_lost._asdict() if r.first_lost else None
    return d


def write_outputs(result: StressResult, out: Path, extra: dict[str, Any] | None = None) -> None:
    """stress.json (config, per-policy summary, per-trial rows), summary.csv, trials.csv."""
    out.mkdir(parents=True, exist_ok=True)
    summaries = [policy_summary(result, p) for p in result.config.policies]
    doc = {"config": asdict(result.config), "policies": summaries,
           "trials": [_row(r) for r in result.trials]} | (extra or {})
    (out / "stress.json").write_text(json.dumps(doc, indent=2) + "\n")
    with (out / "summary.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summaries[0]))
        w.writeheader()
        w.writerows(summaries)
    with (out / "trials.csv").open("w", newline="") as f:
        fields = ["trial", "policy", "seed", "energy", "fixed_energy", "bound", "lost_edges",
                  "first_lost_step", "first_lost_sender", "first_lost_receiver",
                  "consensus_step", "final_spread", "reproducer"]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in result.trials:
            e = r.first_lost
            w.writerow({
                "trial": r.trial, "policy": r.policy, "seed": r.seed, "energy": r.energy,
                "fixed_energy": r.fixed_energy, "bound": r.bound, "lost_edges": r.lost_edges,
                "first_lost_step": e.step if e else "", "first_lost_sender": e.sender if e else "",
                "first_lost_receiver": e.receiver if e else "",
                "consensus_step": "" if r.consensus_step is None else r.consensus_step,
                "final_spread": r.final_spread, "reproducer": r.reproducer or "",
            })


def emulate_trials(result: StressResult, out: Path, count: int, emulate: Emulate,
                   atol: float = 1e-9) -> list[dict[str, Any]]:
    """Replay the first ``count`` trials, every policy, through ``emulate`` and compare each
    trace with the simulator's (``compare_traces``); one record per run, ``ok`` or not."""
    records = []
    for t in range(min(count, len(result.scenarios))):
        for policy in result.config.policies:
            run_dir = out / "emulate" / f"t{t}-{policy}"
            emulated = emulate(result.scenarios[t].with_policy(policy), run_dir, quiet=True)
            diffs = compare_traces(result.traces[(t, policy)], emulated, atol=atol)
            records.append({"trial": t, "policy": policy, "run_dir": str(run_dir),
                            "ok": not diffs, "differences": diffs})
    return records
