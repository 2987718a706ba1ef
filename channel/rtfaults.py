"""Faults of the real-time clock on the channel's side (docs/emulator.md, "Real-time clock").

``RtFaults`` knows the scenario's crashes (own steps of the agent) and channel restarts
(nominal steps: wall time ``t0 + step * T / speed``) and keeps the run's fault events.
A crash at own step s: the channel SIGKILLs agent i's process right after its own-step-s
report arrived (``crash_due``; the report carries its last control, its transmission is
discarded); a restart at own step r spawns a fresh process at the due time of i's own step
r (``due_time``), which joins at the current own step of its clock (its first report:
a ``rejoin`` event). An unexpected death is a ``died`` event. Every fault is an event
``{"kind", "agent", "step", "time"}`` (``time``: s after the epoch t0; ``step``: the
agent's own step, or the nominal step of a channel restart), written to ``events.jsonl``
with the dropped deliveries, and counted in summary.json.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.engine.rtworld import RtWorld
from rangeswarm.model.timing import due_time
from rangeswarm.runs.atomic import write_text
from rangeswarm.runs.events import event
from rangeswarm.spec.scenario import Scenario


class RtFaults:
    def __init__(self, scenario: Scenario, drift: list[float], speed: float) -> None:
        self.K = scenario.steps
        self.T, self.speed, self.drift = scenario.T, speed, drift
        self.phase = [a.phase for a in scenario.agents]
        self.nominal = scenario.T / speed
        self.crashes: dict[int, list[tuple[int, int | None]]] = {}  # agent -> (step, restart)
        for c in sorted(scenario.faults.crashes, key=lambda c: c.step):
            restart = c.restart if c.restart is not None and c.restart < self.K else None
            self.crashes.setdefault(c.agent, []).append((c.step, restart))
        self.channel_restarts = list(scenario.faults.channel_restarts)
        self.events: list[dict[str, Any]] = []
        self.killed_at: dict[int, float] = {}  # agent -> wall time of its kill (token pending)
        self.t0 = float("nan")
        self.on_event: Callable[[dict[str, Any]], None] | None = None

    def event(self, kind: str, agent: int | None, step: int, now: float, publish: bool = True,
              **extra: Any) -> dict[str, Any]:
        """Record an event (and hand it to ``on_event``, the telemetry, unless told not to:
        a channel restart goes out once what it cost is known)."""
        e = event(kind, agent, step, now - self.t0, **extra)
        self.events.append(e)
        if publish and self.on_event is not None:
            self.on_event(e)
        return e

    def crash_due(self, i: int, k: int) -> int | None:
        """The restart step (or -1 for none) if agent i is to be killed at its own-step-k
        report; None if no crash is due."""
        todo = self.crashes.get(i)
        if not todo or k < todo[0][0]:
            return None
        _, restart = todo.pop(0)
        return -1 if restart is None else restart

    def due_time(self, i: int, k: int) -> float:
        """Wall time of agent i's own step k."""
        return due_time(self.t0, k, self.T, self.speed, self.drift[i], self.phase[i])

    def channel_restart_times(self) -> list[tuple[int, float]]:
        return [(s, self.t0 + s * self.nominal) for s in self.channel_restarts]

    def summary(self, world: RtWorld) -> dict[str, Any]:
        counts = Counter(e["kind"] for e in self.events)
        counts["dropped"] = int(world.dropped.sum())
        counts["delayed"] = world.delayed
        down = [{"kind": e["kind"], "agent": e["agent"], "step": e["step"], "time": e["time"],
                 "restart": e.get("restart")} for e in self.events
                if e["kind"] in ("crash", "died")]
        return {"fault_counts": dict(sorted(counts.items())), "crashed": down,
                "events": [e for e in self.events if e["kind"] != "dropped"]}

    def write(self, out: Path, world: RtWorld) -> None:
        """events.jsonl: every fault event, the dropped deliveries (one event per
        transmission that lost any) included, in time order."""
        dropped = [event("dropped", int(i), int(k), float(world.send_time[k, i]),
                         receivers=world.dropped_at[(int(k), int(i))].tolist())
                   for k, i in zip(*np.nonzero(world.dropped), strict=True)]
        events = sorted(self.events + dropped, key=lambda e: (e["time"], e["kind"]))
        write_text(out / "events.jsonl", "".join(json.dumps(e) + "\n" for e in events))
