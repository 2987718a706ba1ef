"""rangeswarm: consensus with variable communication ranges, simulated and emulated.

The public API (docs/api.md, defined in rangeswarm.api)::

    import dataclasses
    import rangeswarm as rs

    s = rs.load("paper")                        # a built-in or a TOML file
    s = dataclasses.replace(s, gamma=0.5)       # validated like a TOML file
    trace = rs.simulate(s)                      # the reference simulator: a Trace
    trace.summary()["total_energy"]
    trace.to_frame()                            # pandas, one row per step and agent
    trace.save("runs/gamma-0.5")                # a run directory; rs.load_run reads it
    rs.emulate(s, "runs/emu")                   # real processes over Zenoh: a Trace
    rs.stress_trials(agents=8, trials=20).to_frame()  # random scenarios x policies

The names load on first use, so that importing a submodule (the command line, an agent
process) does not load the whole core first; the API itself loads numpy and the pure core
only: no zenoh, rerun, asyncio, pandas or matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rangeswarm.api import (
        PAPER,
        POLICIES,
        SEND_POLICIES,
        AgentSpec,
        Allow,
        At,
        Crash,
        Energy,
        Every,
        Faults,
        MissingPandas,
        PlanInput,
        Policy,
        PolicyError,
        PolicySpec,
        Random,
        RowSend,
        Scenario,
        ScenarioError,
        Schedule,
        SendInput,
        SendPolicyError,
        SendSpec,
        Trace,
        build,
        compare_traces,
        emulate,
        load,
        load_run,
        parse,
        random_scenario,
        resolve_policy,
        resolve_send,
        save_run,
        simulate,
        simulate_batch,
        stress_trials,
        to_toml,
    )

__all__ = [
    "PAPER", "POLICIES", "SEND_POLICIES", "AgentSpec", "Allow", "At", "Crash", "Energy",
    "Every", "Faults", "MissingPandas", "PlanInput", "Policy", "PolicyError", "PolicySpec",
    "Random", "RowSend", "Scenario", "ScenarioError", "Schedule", "SendInput",
    "SendPolicyError", "SendSpec", "Trace", "__version__", "build", "compare_traces",
    "emulate", "load", "load_run", "parse", "random_scenario", "resolve_policy",
    "resolve_send", "save_run", "simulate", "simulate_batch", "stress_trials", "to_toml",
]


def __getattr__(name: str) -> Any:
    """The public names, from rangeswarm.api on first use (PEP 562)."""
    if name == "__version__":
        from rangeswarm.runs.provenance import version

        return version()
    if name in __all__:
        from rangeswarm import api

        return getattr(api, name)
    raise AttributeError(f"module 'rangeswarm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
