"""The public API, ``import rangeswarm as rs``: its names, with an example, are in the
package's docstring (rangeswarm/__init__.py) and docs/api.md.

This module loads numpy and the pure core only: no zenoh, rerun, asyncio, pandas or
matplotlib (``emulate`` imports the emulator when called; tables import pandas).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.model.policies import BUILTIN as POLICIES
from rangeswarm.model.policies import COMPARED, PlanInput, Policy, PolicyError, PolicySpec
from rangeswarm.model.policies import resolve as resolve_policy
from rangeswarm.model.schedules import At, Every, Random, Schedule
from rangeswarm.runs.compare import compare_traces
from rangeswarm.runs.provenance import version
from rangeswarm.runs.tables import MissingPandas
from rangeswarm.runs.trace import Trace, load_run, save_run
from rangeswarm.spec.scenario import (
    PAPER,
    AgentSpec,
    Allow,
    Crash,
    Energy,
    Faults,
    Scenario,
    ScenarioError,
    load,
    parse,
    to_toml,
)
from rangeswarm.study.generate import random_scenario

if TYPE_CHECKING:
    from rangeswarm.study.stress import Progress, StressResult

__all__ = [
    "PAPER", "POLICIES", "AgentSpec", "Allow", "At", "Crash", "Energy", "Every", "Faults",
    "MissingPandas", "PlanInput", "Policy", "PolicyError", "PolicySpec", "Random", "Scenario",
    "ScenarioError", "Schedule", "Trace", "build", "compare_traces", "emulate", "load",
    "load_run", "parse", "random_scenario", "resolve_policy", "save_run", "simulate",
    "simulate_batch", "stress_trials", "to_toml", "version",
]


def build(
    positions: Sequence[Sequence[float]],
    ranges: Sequence[float] | float,
    *,
    steps: int,
    T: float,
    gamma: float = 1.0,
    send: Schedule | Sequence[Schedule] | None = None,
    policy: str = "alg1",
    name: str = "scenario",
    **fields: Any,
) -> Scenario:
    """A scenario from arrays: agent positions (N, 2), initial ranges (N,) or one for all,
    send schedules (one for all or one per agent; default every step). ``fields`` are the
    other Scenario fields (seed, tolerance, energy, allow, faults). Validated like TOML."""
    n = len(positions)
    d = [float(ranges)] * n if isinstance(ranges, int | float) else list(ranges)
    if len(d) != n:
        raise ScenarioError(f"ranges: expected {n} (one per agent), got {len(d)}")
    sends: list[Schedule] = [Every()] * n if send is None else \
        [send] * n if isinstance(send, Every | At | Random) else list(send)
    if len(sends) != n:
        raise ScenarioError(f"send: expected {n} schedules (one per agent), got {len(sends)}")
    agents = tuple(AgentSpec(position=(p[0], p[1]), range=r, send=k)
                   for p, r, k in zip(positions, d, sends, strict=True))
    return Scenario(name=name, steps=steps, T=T, gamma=gamma, agents=agents, policy=policy,
                    **fields)


def emulate(scenario: Scenario, out: str | Path, *, clock: str = "lockstep",
            quiet: bool = True, **options: Any) -> Trace:
    """Run ``scenario`` on real processes (a channel and one process per agent, Zenoh on
    127.0.0.1), write the run directory ``out`` and return its Trace. ``clock``:
    ``lockstep`` (equal to ``simulate``; options of ``channel.emulator.emulate``, e.g.
    ``agents_per_process``, ``auth``, ``tls``) or ``realtime`` (options of
    ``channel.realtime.emulate_realtime``, e.g. ``speed``, ``drift``)."""
    if clock == "lockstep":
        from rangeswarm.channel.emulator import emulate as lockstep

        return lockstep(scenario, Path(out), quiet, **options)
    if clock == "realtime":
        from rangeswarm.channel.realtime import emulate_realtime

        return emulate_realtime(scenario, Path(out), quiet=quiet, **options)
    raise ValueError(f"clock: lockstep or realtime, got {clock!r}")


def stress_trials(agents: int, trials: int, *, schedule: str = "random:1-5",
           policies: Sequence[str] = COMPARED, steps: int = 300,
           seed: int = 0, progress: Progress | None = None) -> StressResult:
    """``swarm stress`` in Python (not ``stress``: that is the module rangeswarm.study.stress):
    ``trials`` random scenarios of ``agents`` agents with a connected initial graph, every
    policy on each (batched simulator). Returns a StressResult (``.trials``,
    ``.to_frame()``; ``rangeswarm.study.stress.write_outputs`` writes its files)."""
    from rangeswarm.study.generate import parse_kind
    from rangeswarm.study.stress import StressConfig, run_stress

    parse_kind(schedule)
    for p in policies:
        resolve_policy(p)
    cfg = StressConfig(agents=agents, trials=trials, schedule=schedule,
                       policies=tuple(policies), steps=steps, seed=seed)
    return run_stress(cfg, progress)
