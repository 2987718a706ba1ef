"""The public API, ``import rangeswarm as rs``: its names, with an example, are in the
package's docstring (rangeswarm/__init__.py) and docs/api.md.

This module loads numpy and the pure core only: no zenoh, rerun, asyncio, pandas or
matplotlib (``emulate`` imports the emulator when called; tables import pandas).
"""

from __future__ import annotations

from argparse import Namespace
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rangeswarm.engine.sim import simulate, simulate_batch
from rangeswarm.model.policies import BUILTIN as POLICIES
from rangeswarm.model.policies import PlanInput, Policy, PolicyError, PolicySpec
from rangeswarm.model.policies import resolve as resolve_policy
from rangeswarm.model.schedules import At, Every, Random, Schedule
from rangeswarm.model.sendpolicies import BUILTIN as SEND_POLICIES
from rangeswarm.model.sendpolicies import RowSend, SendInput, SendPolicyError, SendSpec
from rangeswarm.model.sendpolicies import resolve as resolve_send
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
    from rangeswarm.study.runner import Study
    from rangeswarm.study.stress import Emulate, Progress

__all__ = [
    "PAPER", "POLICIES", "SEND_POLICIES", "AgentSpec", "Allow", "At", "Crash", "Energy", "Every",
    "Faults", "MissingPandas", "PlanInput", "Policy", "PolicyError", "PolicySpec", "Random",
    "RowSend", "Scenario", "ScenarioError", "Schedule", "SendInput", "SendPolicyError", "SendSpec",
    "Trace", "build", "compare_traces", "emulate", "load", "load_run", "parse", "random_scenario",
    "resolve_policy", "resolve_send", "save_run", "simulate", "simulate_batch", "stress_trials",
    "to_toml", "version",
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
    ``lockstep`` (equal to ``simulate``) or ``realtime`` (``speed``, ``drift``); the
    options are those of ``channel.emulator.emulate``, e.g. ``agents_per_process``,
    ``auth``, ``tls``."""
    from rangeswarm.channel.emulator import emulate as run

    return run(scenario, Path(out), quiet, clock=clock, **options)


def stress_trials(
    agents: int | None = None, trials: int | None = None, *,
    schedule: str | None = None, policies: str | Sequence[str] | None = None,
    steps: int | str | None = None, seed: int | None = None, T: float | str | None = None,
    gamma: float | None = None, alpha: float | None = None, epsilon: float | None = None,
    loss: float | None = None, crashes: int | None = None, down: int | None = None,
    spacing: float | None = None, send: str | None = None, max_gap: int | None = None,
    param: Mapping[str, Sequence[Any]] | None = None,
    zipped: Sequence[Mapping[str, Sequence[Any]]] = (), sweep: str | Path | None = None,
    workers: int | None = None, scheduler: str | None = None, batch: int | None = None,
    emulate: int = 0, out: str | Path | None = None, progress: Progress | None = None,
) -> Study:
    """``swarm stress`` in Python (not ``stress``: that is the module rangeswarm.study.stress),
    by the same code (rangeswarm.study.runner): random scenarios with a connected initial graph,
    every policy on each. Every option of the command is a keyword of the same name (None:
    not given, the command's default); ``steps="3tc"`` and ``T="0.5/N"`` are relative to
    the team (``send``, ``max_gap``: the send policy, docs/semantics.md §5);
    ``param={"gamma": [1, 2]}`` is ``--param gamma=1,2`` (each key an axis; ``"policy.send"``
    is ``"send"``) and
    ``zipped=[{"agents": [4, 16], "steps": ["3tc", "2tc"]}]`` one ``--zip``; the grid is
    the product of the ``param`` axes, then the ``zipped`` groups. ``out`` (which must be
    new or empty) receives the files of the command; ``emulate=M`` needs it. Returns a
    Study (``.points``, ``.trials``, ``.to_frame()`` = trials.csv, ``.summary_frame()``,
    ``.table()``). Bad input raises ValueError (the command's message)."""
    from rangeswarm.runs.rundir import run_dir
    from rangeswarm.study import runner as study

    options = {"agents": agents, "trials": trials, "schedule": schedule, "steps": steps,
               "seed": seed, "T": T, "gamma": gamma, "alpha": alpha, "epsilon": epsilon,
               "loss": loss, "crashes": crashes, "down": down, "spacing": spacing,
               "send": send, "max_gap": max_gap}
    groups = [{k: v} for k, v in (param or {}).items()] + list(zipped)
    plan = study.plan(options, policies, groups, sweep, batch, workers, scheduler)
    emulator: Emulate | None = None
    if emulate:
        if out is None:
            raise ValueError("emulate: give out, the directory of the emulated runs")
        from rangeswarm.channel.emulator import emulate as lockstep

        emulator = lockstep
    where = None if out is None else run_dir(Namespace(out=str(out), force=False), "", "")
    result = study.run(plan, where, progress, workers, scheduler, batch)
    if emulator is not None:
        bad = study.emulate(result, emulate, emulator)
        if bad:
            raise study.StudyError(study.disagreement(bad[0]))
    return result
