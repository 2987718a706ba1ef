"""Per-step telemetry: what one completed step looked like, for viewers and recorders.

The channel publishes one ``StepRecord`` per completed lockstep step (msgpack, key
``swarm/<run>/telemetry``); the simulator yields the same records from a Trace, so that
live streams and recordings of both engines share one code path. Arrays become float and
bool lists only in ``to_wire``/``from_wire``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray
from rangeswarm.runs.trace import Trace


class TelemetryError(ValueError):
    """A telemetry message that does not decode to a valid StepRecord."""


@dataclass(frozen=True)
class StepRecord:
    """Step k of a run with N agents.

    positions (N, 2): r[k]; next_positions (N, 2): r[k+1]; controls (N, 2): u[k];
    sent (N,); ranges (N,) range transmitted with (NaN if silent); energy (N,) charged at k;
    delivered (N, N) [i, j] j heard i; lost (N,) edges lost by i at k; T: sampling period;
    dropped (N,) deliveries of i's transmission dropped by a loss fault (None: zeros);
    up (N,) who is up at k, False while crashed or dead (None: everyone).
    """

    k: int
    T: float
    positions: FloatArray
    next_positions: FloatArray
    controls: FloatArray
    sent: BoolArray
    ranges: FloatArray
    energy: FloatArray
    delivered: BoolArray
    lost: IntArray
    dropped: IntArray | None = None
    up: BoolArray | None = None

    @property
    def n(self) -> int:
        return int(self.sent.shape[0])

    def dropped_or_zeros(self) -> IntArray:
        return np.zeros(self.n, dtype=np.int64) if self.dropped is None else self.dropped

    def up_or_ones(self) -> BoolArray:
        return np.ones(self.n, dtype=np.bool_) if self.up is None else self.up

    def to_wire(self) -> bytes:
        n = self.n
        return bytes(msgpack.packb({
            "kind": "step", "k": self.k, "T": self.T, "n": n,
            "positions": self.positions.ravel().tolist(),
            "next_positions": self.next_positions.ravel().tolist(),
            "controls": self.controls.ravel().tolist(),
            "sent": self.sent.tolist(),
            "ranges": self.ranges.tolist(),
            "energy": self.energy.tolist(),
            "delivered": np.packbits(self.delivered.ravel()).tobytes(),
            "lost": self.lost.tolist(),
        } | ({} if self.dropped is None else {"dropped": self.dropped.tolist()})
          | ({} if self.up is None else {"up": self.up.tolist()})))

    @staticmethod
    def from_wire(payload: bytes) -> StepRecord:
        try:
            m: dict[str, Any] = msgpack.unpackb(payload)
            n = int(m["n"])
            bits = np.unpackbits(np.frombuffer(m["delivered"], dtype=np.uint8))[: n * n]
            record = StepRecord(
                k=int(m["k"]), T=float(m["T"]),
                positions=np.asarray(m["positions"], dtype=np.float64).reshape(n, 2),
                next_positions=np.asarray(m["next_positions"], dtype=np.float64).reshape(n, 2),
                controls=np.asarray(m["controls"], dtype=np.float64).reshape(n, 2),
                sent=np.asarray(m["sent"], dtype=np.bool_).reshape(n),
                ranges=np.asarray(m["ranges"], dtype=np.float64).reshape(n),
                energy=np.asarray(m["energy"], dtype=np.float64).reshape(n),
                delivered=bits.astype(np.bool_).reshape(n, n),
                lost=np.asarray(m["lost"], dtype=np.int64).reshape(n),
                dropped=np.asarray(m["dropped"], dtype=np.int64).reshape(n)
                if "dropped" in m else None,
                up=np.asarray(m["up"], dtype=np.bool_).reshape(n) if "up" in m else None,
            )
        except (ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
            raise TelemetryError(f"bad telemetry message: {exc}") from exc
        return record


def records(trace: Trace) -> Iterator[StepRecord]:
    """The StepRecords of a finished (or partial) trace, in step order."""
    for k in range(trace.steps):
        yield StepRecord(
            k=k, T=trace.scenario.T,
            positions=trace.positions[k], next_positions=trace.positions[k + 1],
            controls=trace.controls[k], sent=trace.sent[k], ranges=trace.ranges[k],
            energy=trace.energy[k], delivered=trace.delivered[k], lost=trace.lost[k],
            dropped=trace.dropped[k], up=trace.up[k],
        )


CLOCKS = ("lockstep", "realtime")


@dataclass(frozen=True)
class StartRecord:
    """First message of a run: the exact scenario (TOML text), the run's key and its clock
    (``realtime``: every crash, restart and death also comes as an EventRecord)."""

    run: str
    scenario_toml: str
    clock: str = "lockstep"

    def to_wire(self) -> bytes:
        return bytes(msgpack.packb({"kind": "start", "run": self.run,
                                    "scenario": self.scenario_toml, "clock": self.clock}))


@dataclass(frozen=True)
class EndRecord:
    """Last message of a run: how many steps completed, and why it ended."""

    steps: int
    reason: str = "completed"

    def to_wire(self) -> bytes:
        return bytes(msgpack.packb({"kind": "end", "steps": self.steps, "reason": self.reason}))


@dataclass(frozen=True)
class EventRecord:
    """A fault event (real-time clock): its kind, the step (the agent's own step; for a
    channel restart the nominal step), the agent (None: the channel) and a line of text."""

    kind: str
    step: int
    agent: int | None
    text: str

    def to_wire(self) -> bytes:
        return bytes(msgpack.packb({"kind": "event", "event": self.kind, "step": self.step,
                                    "agent": self.agent, "text": self.text}))


def decode(payload: bytes) -> StartRecord | StepRecord | EndRecord | EventRecord:
    """Decode any telemetry message; raises TelemetryError on anything malformed."""
    try:
        m = msgpack.unpackb(payload)
        kind = m.get("kind") if isinstance(m, dict) else None
    except (ValueError, msgpack.UnpackException) as exc:
        raise TelemetryError(f"bad telemetry message: {exc}") from exc
    match kind:
        case "step":
            return StepRecord.from_wire(payload)
        case "start" if (isinstance(m.get("run"), str) and isinstance(m.get("scenario"), str)
                         and m.get("clock", "lockstep") in CLOCKS):
            return StartRecord(m["run"], m["scenario"], m.get("clock", "lockstep"))
        case "end" if isinstance(m.get("steps"), int) and isinstance(m.get("reason"), str):
            return EndRecord(m["steps"], m["reason"])
        case "event" if (isinstance(m.get("event"), str) and isinstance(m.get("step"), int)
                         and isinstance(m.get("text"), str)
                         and (m.get("agent") is None or isinstance(m.get("agent"), int))):
            return EventRecord(m["event"], m["step"], m["agent"], m["text"])
    raise TelemetryError(f"bad telemetry message of kind {kind!r}")
