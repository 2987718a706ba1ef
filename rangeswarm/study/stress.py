"""Stress runs (docs/stress.md): many random scenarios, every policy on each, batched.

A stress run has one or more points (a parameter grid, rangeswarm.study.sweep); each point
generates B scenarios with a connected initial graph from one root seed. Each (point,
policy) is cut into batches of trials, each run by ``run_batch`` with ``simulate_batch``
(locally, or on a Dask cluster: rangeswarm.study.cluster), and every trace is audited: lost edges
and the first one (and how many are numerical: rangeswarm.model.numerical), consensus within K
and the time and energy it took (medians with bootstrap intervals: rangeswarm.study.bootstrap),
total energy against the fixed-range baseline and against the clairvoyant lower bounds (of
the trace's instants, and of any instants: rangeswarm.study.joint).
Trials that lose an edge are written as scenario TOML files that replay them exactly.
"""

from __future__ import annotations

import contextlib
import statistics
from collections.abc import Callable, Container, Generator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rangeswarm.engine.sim import simulate_batch
from rangeswarm.model.checks import within
from rangeswarm.model.sendpolicies import MAX_GAP, SCHEDULE
from rangeswarm.runs.atomic import write_text
from rangeswarm.runs.compare import compare_traces
from rangeswarm.runs.progress import Weighted
from rangeswarm.runs.provenance import csv_comment, now, provenance, write_json
from rangeswarm.runs.trace import Trace
from rangeswarm.spec.scenario import Energy, Faults, Scenario, to_toml
from rangeswarm.study.audit import Edge, clairvoyant_energy, first_lost_edge
from rangeswarm.study.bootstrap import median_interval
from rangeswarm.study.csvfile import write_csv
from rangeswarm.study.generate import default_T, draw_crashes, random_scenario
from rangeswarm.study.joint import joint_energy, joint_energy_many


class Progress(Protocol):
    """(completed trials, total trials, what runs now: ``policy NAME``)."""

    def __call__(self, done: int, total: int, note: str = "") -> None: ...


Emulate = Callable[..., Trace]  # channel.emulate(scenario, out, quiet=True) -> Trace
CHUNK = 250  # trials per simulate_batch call (default)


@dataclass(frozen=True)
class StressConfig:
    """One point of a stress run: how its B random scenarios are made (docs/stress.md)."""

    agents: int
    trials: int
    schedule: str
    policies: tuple[str, ...]
    steps: int
    seed: int
    T: float | None = None  # None: generate.default_T(agents)
    gamma: float = 1.0
    alpha: float = 2.0
    epsilon: float = 1.0
    loss: float = 0.0
    crashes: int = 0  # agents that crash once (generate.draw_crashes)
    down: int = 0  # steps a crashed agent stays down (0: for good)
    spacing: float = 1.5
    name: str = ""  # scenario name prefix (default stress-s<seed>)
    send: str = SCHEDULE  # the send policy ([policy] send); schedule: the drawn tables
    max_gap: int = MAX_GAP  # [policy] max_gap

    @property
    def period(self) -> float:
        return default_T(self.agents) if self.T is None else self.T

    def columns(self) -> dict[str, Any]:
        """The configuration columns of trials.csv (every parameter, T resolved)."""
        return {"agents": self.agents, "steps": self.steps, "schedule": self.schedule,
                "seed": self.seed, "trials": self.trials, "T": self.period,
                "gamma": self.gamma, "alpha": self.alpha, "epsilon": self.epsilon,
                "loss": self.loss, "crashes": self.crashes, "down": self.down,
                "spacing": self.spacing, "send": self.send, "max_gap": self.max_gap}


CONFIG_COLUMNS = tuple(StressConfig(1, 1, "sync", ("fixed",), 1, 0).columns())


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
    numerical_lost_edges: int = 0  # of lost_edges, beyond the range by <= the tolerance
    consensus_time: float | None = None  # consensus_step * T (None: never within K)
    consensus_energy: float | None = None  # energy of steps 0..consensus_step - 1
    transmissions: int = 0  # transmissions of all agents in the trial
    joint_bound: float = 0.0  # the joint clairvoyant bound (any instants, max_gap)


@dataclass(frozen=True)
class Grid:
    """How the points of a run were made (stress.json's ``sweep``; rangeswarm.study.sweep)."""

    axes: tuple[str, ...] = ()  # every swept name, in grid order (zipped ones included)
    labels: tuple[str, ...] = ()  # per point: the values of its label axes, "a=1, b=2"
    zipped: tuple[tuple[str, ...], ...] = ()  # the zipped groups of axes
    relative: tuple[tuple[str, str], ...] = ()  # settings given relative: ("T", "0.5/N")


def as_grid(axes: Sequence[str] | Grid) -> Grid:
    return axes if isinstance(axes, Grid) else Grid(axes=tuple(axes))


@dataclass
class StressResult:
    """One point's rows, in policy order then trial order."""

    config: StressConfig
    trials: list[TrialResult] = field(default_factory=list)
    traces: dict[tuple[int, str], Trace] = field(default_factory=dict)  # kept for --emulate
    point: int = 0
    started: str = field(default_factory=now)  # UTC start time, for the provenance

    def rows(self, policy: str) -> list[TrialResult]:
        return [r for r in self.trials if r.policy == policy]

    def scenario(self, trial: int) -> Scenario:
        return trial_scenario(self.config, trial)

    def to_frame(self) -> Any:
        """A pandas DataFrame, one row per (policy, trial): exactly trials.csv (``tidy_rows``,
        columns TRIAL_COLUMNS, docs/stress.md); None (NaN) where a value is absent."""
        from rangeswarm.runs.tables import pandas

        return pandas().DataFrame(tidy_rows(self), columns=list(TRIAL_COLUMNS))


@dataclass(frozen=True)
class Batch:
    """Trials start..stop-1 of one point with one policy: one ``simulate_batch`` call."""

    point: int
    policy: str
    start: int
    stop: int


def trial_seeds(seed: int, trials: int) -> list[int]:
    """The scenario seed of each trial: children of the root seed (reproducible)."""
    state = np.random.SeedSequence(seed).generate_state(trials, dtype=np.uint32)
    return [int(s) for s in state]


def trial_scenario(cfg: StressConfig, t: int, seed: int | None = None) -> Scenario:
    """Trial t's random scenario (policy: the first one listed)."""
    seed = trial_seeds(cfg.seed, t + 1)[t] if seed is None else seed  # a prefix of B seeds
    s = random_scenario(cfg.agents, seed=seed, schedule=cfg.schedule, policy=cfg.policies[0],
                        steps=cfg.steps, T=cfg.T, gamma=cfg.gamma, spacing=cfg.spacing,
                        name=f"{cfg.name or f'stress-s{cfg.seed}'}-t{t}")
    crashes = draw_crashes(cfg.agents, cfg.steps, cfg.crashes, cfg.down, seed)
    with within("energy"):  # errors name the key as in a scenario file
        energy = Energy(epsilon=cfg.epsilon, alpha=cfg.alpha)
    with within("faults"):
        faults = Faults(loss=cfg.loss, crashes=crashes)
    with within("policy"):
        return replace(s, energy=energy, faults=faults, send_policy=cfg.send,
                       max_gap=cfg.max_gap)


def trial_scenarios(cfg: StressConfig, start: int = 0, stop: int | None = None) -> list[Scenario]:
    """Trials start..stop-1 of a point (default: all B)."""
    seeds = trial_seeds(cfg.seed, cfg.trials)
    return [trial_scenario(cfg, t, seeds[t]) for t in range(start, cfg.trials if stop is None
                                                                 else stop)]


def audit(trial: int, trace: Trace, joint: float | None = None) -> TrialResult:
    """The trial's row (``joint``: its joint bound if already computed)."""
    summary = trace.summary()
    c = summary["consensus_step"]
    return TrialResult(
        trial=trial, policy=trace.scenario.policy, seed=trace.scenario.seed,
        energy=summary["total_energy"], fixed_energy=summary["fixed_range_energy"],
        bound=clairvoyant_energy(trace), lost_edges=summary["lost_edges"],
        first_lost=first_lost_edge(trace), consensus_step=c,
        final_spread=summary["final_spread"],
        numerical_lost_edges=summary["numerical_lost_edges"],
        consensus_time=None if c is None else c * trace.scenario.T,
        consensus_energy=None if c is None else float(trace.energy[:c].sum()),
        transmissions=summary["transmissions"],
        joint_bound=joint_energy(trace) if joint is None else joint,
    )


def run_batch(cfg: StressConfig, policy: str, start: int, stop: int,
              tick: Callable[[int, int], None] | None = None) -> list[TrialResult]:
    """Simulate and audit trials start..stop-1 of ``cfg`` under ``policy`` (a pure task:
    the same arguments give the same rows, here or on a Dask worker). ``tick(k, n)``: k of
    n done, the simulation's steps then the audits (each about half of the time)."""
    scenarios = [s.with_policy(policy) for s in trial_scenarios(cfg, start, stop)]
    traces = simulate_batch(scenarios, None if tick is None else
                            lambda k, steps: tick(k, 2 * steps))
    rows, joints = [], joint_energy_many(traces)  # one shortest-path loop for the batch
    for i, trace in enumerate(traces):
        rows.append(audit(start + i, trace, joints[i]))
        if tick is not None:
            tick(len(traces) + i + 1, 2 * len(traces))
    return rows


Key = tuple[int, str, int]  # (point, policy, trial): one row of trials.csv


def plan_batches(points: Sequence[StressConfig], size: int | Sequence[int] = CHUNK,
                 done: Container[Key] = ()) -> list[Batch]:
    """Every point's (policy, trial range) batches, in the order of the result rows: runs
    of at most ``size`` consecutive trials (one size, or one per point), leaving out the
    trials ``done`` (a resume)."""
    sizes = [size] * len(points) if isinstance(size, int) else list(size)
    out: list[Batch] = []
    for p, cfg in enumerate(points):
        limit = sizes[p]
        for policy in cfg.policies:
            start = None
            for t in range(cfg.trials + 1):
                if start is not None and (t == cfg.trials or (p, policy, t) in done
                                          or t - start == limit):
                    out.append(Batch(p, policy, start, t))
                    start = None
                if start is None and t < cfg.trials and (p, policy, t) not in done:
                    start = t
    return out


def trial_cost(cfg: StressConfig) -> float:
    """The relative cost of one trial of a point, for the progress display: steps times
    N^1.5 (the batched simulator's time per trial and step grows about so from N = 8 to
    64; docs/stress.md)."""
    return float(cfg.steps * cfg.agents ** 1.5)


Sink = Callable[[Batch, list[TrialResult]], None]  # called as each batch is done
Finished = Generator[tuple[int, list[TrialResult]], None, None]  # (batch index, its rows)
Runner = Callable[[Sequence[StressConfig], Sequence[Batch], Weighted],
                  Finished]


def run_local(points: Sequence[StressConfig], batches: Sequence[Batch],
              work: Weighted) -> Finished:
    """Run the batches one after the other in this process, yielding (index, rows) as each
    is done; progress at every step of a batch."""
    for i, b in enumerate(batches):
        size, note = b.stop - b.start, f"policy {b.policy}"

        def tick(k: int, steps: int, i: int = i, size: int = size, note: str = note) -> None:
            work.advance(i, size * k / steps, note)

        yield i, run_batch(points[b.point], b.policy, b.start, b.stop, tick)
        work.advance(i, size, note)


def run_points(points: Sequence[StressConfig], progress: Progress | None = None,
               runner: Runner = run_local, batch: int | Sequence[int] = CHUNK,
               done: dict[Key, TrialResult] | None = None,
               sink: Sink | None = None) -> list[StressResult]:
    """Run every point (every policy on every trial); rows in (point, policy, trial) order,
    whatever the runner and the batch size (simulate_batch is exact per scenario). ``done``:
    rows already run (a resumed run), not run again; ``sink`` gets each batch's rows as
    soon as the batch is done (the journal of rangeswarm.study.journal)."""
    started, rows = now(), dict(done or {})
    batches = plan_batches(points, batch, rows)
    work = Weighted([b.stop - b.start for b in batches],
                    [trial_cost(points[b.point]) for b in batches], progress,
                    len(rows), sum(trial_cost(points[p]) for p, _, _ in rows))
    with contextlib.closing(runner(points, batches, work)) as finished:
        for i, batch_rows in finished:
            if sink is not None:
                sink(batches[i], batch_rows)
            rows |= {(batches[i].point, r.policy, r.trial): r for r in batch_rows}
    return [StressResult(cfg, trials=[rows[(p, policy, t)] for policy in cfg.policies
                                      for t in range(cfg.trials)], point=p,
                         started=started)
            for p, cfg in enumerate(points)]


def run_stress(cfg: StressConfig, progress: Progress | None = None, keep: int = 0) -> StressResult:
    """Run every policy on every trial; keep the traces of the first ``keep`` trials."""
    result = run_points([cfg], progress)[0]
    keep_traces(result, keep)
    return result


def keep_traces(result: StressResult, keep: int) -> None:
    """Simulate again the first ``keep`` trials of every policy, for --emulate (the same
    traces as in the run: simulate_batch is exact per scenario)."""
    first = trial_scenarios(result.config, 0, min(keep, result.config.trials))
    for policy in result.config.policies:
        traces = simulate_batch([s.with_policy(policy) for s in first])
        for t, trace in enumerate(traces):
            result.traces[(t, policy)] = trace


def reproducer_text(scenario: Scenario, edge: Edge, lost: int, numerical: int = 0) -> str:
    """A scenario file that replays a lossy trial, its first lost edge named on top."""
    names = scenario.names()
    head = [
        f"# Reproducer: policy {scenario.policy} loses {lost} edge(s) in this scenario"
        + (f" ({numerical} numerical: beyond the range by at most the tolerance)."
           if numerical else "."),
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
        s = result.scenario(row.trial).with_policy(row.policy)
        name = f"{s.name}-{row.policy}"
        s = replace(s, name=name)
        path = out / "reproducers" / f"{name}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, reproducer_text(s, row.first_lost, row.lost_edges,
                                         row.numerical_lost_edges))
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
    to_joint = [r.energy / r.joint_bound if r.joint_bound > 0 else 1.0 for r in rows]
    seed = result.config.seed
    horizon_free = {
        f"{name}_{stat}": value
        for name in ("consensus_time", "consensus_energy")
        for stat, value in zip(("median", "lo", "hi"),
                               median_interval([getattr(r, name) for r in rows], seed),
                               strict=True)
    }
    return {
        "policy": policy,
        "trials": len(rows),
        "trials_with_lost_edge": sum(r.lost_edges > 0 for r in rows),
        "lost_edges": sum(r.lost_edges for r in rows),
        "trials_with_real_lost_edge": sum(r.lost_edges > r.numerical_lost_edges for r in rows),
        "numerical_lost_edges": sum(r.numerical_lost_edges for r in rows),
        "consensus_rate": sum(r.consensus_step is not None for r in rows) / len(rows),
        **horizon_free,
        "energy_median": med,
        "energy_q25": q1,
        "energy_q75": q3,
        "energy_iqr": q3 - q1,
        "energy_mean": statistics.fmean(energy),
        "vs_fixed_median": float(np.median(to_fixed)),
        "vs_bound_median": float(np.median(to_bound)),
        "vs_joint_median": float(np.median(to_joint)),
        "transmissions_median": float(np.median([r.transmissions for r in rows])),
    }


def as_points(results: StressResult | Sequence[StressResult]) -> list[StressResult]:
    return [results] if isinstance(results, StressResult) else list(results)


def summary_rows(results: StressResult | Sequence[StressResult]) -> list[dict[str, Any]]:
    """summary.csv: one row per (point, policy), the point's configuration in columns."""
    return [{"point": r.point, **r.config.columns()} | policy_summary(r, p)
            for r in as_points(results) for p in r.config.policies]


def cell_text(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


TRIAL_COLUMNS = ("point", *CONFIG_COLUMNS, "policy", "trial", "trial_seed", "energy",
                 "fixed_energy", "bound", "lost_edges", "numerical_lost_edges",
                 "first_lost_step", "first_lost_sender", "first_lost_receiver",
                 "consensus_step", "consensus_time", "consensus_energy", "final_spread",
                 "transmissions", "transmissions_per_agent", "reproducer", "joint_bound")


def tidy_rows(results: StressResult | Sequence[StressResult]) -> list[dict[str, Any]]:
    """One flat record per (point, policy, trial), columns TRIAL_COLUMNS (docs/stress.md);
    None where a value is absent (no lost edge, no consensus, no reproducer)."""
    out = []
    for r in as_points(results):
        cols = {"point": r.point, **r.config.columns()}
        for t in r.trials:
            e = t.first_lost
            out.append(cols | {
                "policy": t.policy, "trial": t.trial, "trial_seed": t.seed, "energy": t.energy,
                "fixed_energy": t.fixed_energy, "bound": t.bound, "lost_edges": t.lost_edges,
                "numerical_lost_edges": t.numerical_lost_edges,
                "first_lost_step": e.step if e else None,
                "first_lost_sender": e.sender if e else None,
                "first_lost_receiver": e.receiver if e else None,
                "consensus_step": t.consensus_step, "consensus_time": t.consensus_time,
                "consensus_energy": t.consensus_energy, "final_spread": t.final_spread,
                "transmissions": t.transmissions,
                "transmissions_per_agent": t.transmissions / r.config.agents,
                "reproducer": t.reproducer, "joint_bound": t.joint_bound,
            })
    return out


def stress_document(results: StressResult | Sequence[StressResult],
                    axes: Sequence[str] | Grid = ()) -> dict[str, Any]:
    """stress.json: the points (configurations), per (point, policy) figures, per-trial
    rows. Add keys with ``write_outputs(..., extra=...)``."""
    points = as_points(results)
    grid = as_grid(axes)
    labels = grid.labels or [", ".join(f"{a}={cell_text(r.config.columns()[a])}"
                                       for a in grid.axes) for r in points]
    return {
        "config": asdict(points[0].config) if len(points) == 1 else None,
        "sweep": {"axes": list(grid.axes), "zip": [list(g) for g in grid.zipped],
                  "relative": dict(grid.relative),
                  "points": [{"point": r.point, "label": label} | asdict(r.config)
                             for r, label in zip(points, labels, strict=True)]},
        "policies": summary_rows(points),
        "trials": tidy_rows(points),
    }


def write_outputs(results: StressResult | Sequence[StressResult], out: Path,
                  extra: dict[str, Any] | None = None, axes: Sequence[str] | Grid = ()
                  ) -> None:
    """stress.json (stress_document | extra), summary.csv and trials.csv (tidy: one row
    per point, policy and trial, the configuration in columns)."""
    out.mkdir(parents=True, exist_ok=True)
    doc = stress_document(results, axes) | (extra or {})
    doc["provenance"] = provenance("simulator", "lockstep", as_points(results)[0].started)
    write_json(out / "stress.json", doc)
    comment = csv_comment(doc["provenance"])
    write_csv(out / "summary.csv", doc["policies"], comment=comment)
    write_csv(out / "trials.csv", doc["trials"], TRIAL_COLUMNS, comment)


def emulate_trials(result: StressResult, out: Path, count: int, emulate: Emulate,
                   atol: float = 1e-9, point: int | None = None) -> list[dict[str, Any]]:
    """Replay the first ``count`` trials, every policy, through ``emulate`` and compare each
    trace with the simulator's (``compare_traces``); one record per run, ``ok`` or not.
    ``point``: the index of ``result`` in a grid (its runs go to ``emulate/p<point>/``)."""
    if any((t, p) not in result.traces for t in range(min(count, result.config.trials))
           for p in result.config.policies):
        keep_traces(result, count)
    where = out / "emulate" if point is None else out / "emulate" / f"p{point}"
    records = []
    for t in range(min(count, result.config.trials)):
        for policy in result.config.policies:
            run_dir = where / f"t{t}-{policy}"
            emulated = emulate(result.scenario(t).with_policy(policy), run_dir, quiet=True)
            diffs = compare_traces(result.traces[(t, policy)], emulated, atol=atol)
            records.append(({} if point is None else {"point": point})
                           | {"trial": t, "policy": policy, "run_dir": str(run_dir),
                              "ok": not diffs, "differences": diffs})
    return records
