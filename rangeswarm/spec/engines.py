"""Which engine takes which scenario: the faults that only the real-time clock has."""

from __future__ import annotations

from rangeswarm.spec.scenario import Faults, Scenario, ScenarioError


def realtime_only(faults: Faults) -> list[str]:
    """The real-time-only fault keys that ``faults`` sets (the lockstep clock and the
    simulator have no notion of them and refuse them)."""
    keys = [k for k in ("latency", "jitter") if getattr(faults, k) > 0.0]
    return keys + (["channel_restart"] if faults.channel_restarts else [])


def require_lockstep(scenario: Scenario, engine: str) -> None:
    """Raise ScenarioError if ``scenario`` sets a fault that only the real-time clock has."""
    keys = realtime_only(scenario.faults)
    if keys:
        raise ScenarioError(f"faults.{keys[0]}: {engine} has no notion of it (a real-time "
                            "fault: use swarm run --clock realtime)")
