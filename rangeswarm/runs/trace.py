"""A run's result (docs/semantics.md §8): the trace arrays, its summary, and the run
directory on disk."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.model.laws import BoolArray, FloatArray, IntArray, spread
from rangeswarm.model.numerical import numerical_lost
from rangeswarm.runs import tables
from rangeswarm.runs.atomic import write_text
from rangeswarm.runs.provenance import provenance, write_json
from rangeswarm.runs.tracefile import SparseDelivered, TraceFileError, read_trace, write_trace
from rangeswarm.spec.scenario import Scenario, ScenarioError, load, to_toml


class RunDirError(ValueError):
    """A run directory whose files cannot be read back (missing, cut short, corrupt)."""


ARRAYS = ("positions", "controls", "sent", "ranges", "energy", "delivered", "lost", "dropped",
          "up")


@dataclass(frozen=True)
class Trace:
    """Everything a run produced, K steps and N agents.

    positions (K+1, N, 2): r[k], k = 0..K. controls (K, N, 2): u[k].
    sent (K, N): who transmitted at k. ranges (K, N): range transmitted with (NaN if silent).
    energy (K, N): energy charged at k. delivered (K, N, N): [k, i, j] j received i's step-k
    transmission. lost (K, N): edges i lost at its step-k transmission. dropped (K, N):
    deliveries of i's step-k transmission that the channel dropped (fault injection; zeros
    when absent). up (K, N): whether agent i was up at step k, False while crashed or dead
    (fault injection; all True when absent). Units and the file form: docs/formats.md.

    ``delivered`` may be given as a rangeswarm.runs.tracefile.SparseDelivered (``load_run`` of
    a large team, the step log): it is densified when first read, and
    ``delivered_sparse()`` never densifies.
    """

    scenario: Scenario
    positions: FloatArray
    controls: FloatArray
    sent: BoolArray
    ranges: FloatArray
    energy: FloatArray
    delivered: BoolArray
    lost: IntArray
    dropped: IntArray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    up: BoolArray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.bool_))

    def __post_init__(self) -> None:
        if self.lost.shape[0] != self.sent.shape[0] or \
                _Delivered.raw(self).shape != (self.sent.shape[0], *self.sent.shape[1:2] * 2):
            raise ValueError("Trace: delivered must be (K, N, N) and lost (K, N)")
        if self.dropped.shape != self.lost.shape:
            object.__setattr__(self, "dropped", np.zeros_like(self.lost))
        if self.up.shape != self.sent.shape:
            object.__setattr__(self, "up", np.ones_like(self.sent))

    @property
    def steps(self) -> int:
        return int(self.sent.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAYS}

    def delivered_sparse(self) -> SparseDelivered:
        """``delivered`` as per-step sorted keys i*N+j and counts, without densifying a
        trace that holds it sparse (one loaded from a large team's trace.npz)."""
        raw = _Delivered.raw(self)
        return raw if isinstance(raw, SparseDelivered) else SparseDelivered.from_dense(raw)

    def to_frame(self) -> Any:
        """A pandas DataFrame, one row per step and agent (rangeswarm.runs.tables.agent_table)."""
        return tables.agent_table(self)

    def steps_frame(self) -> Any:
        """A pandas DataFrame, one row per step (rangeswarm.runs.tables.step_table)."""
        return tables.step_table(self)

    def deliveries_frame(self) -> Any:
        """A pandas DataFrame, one row per delivery (rangeswarm.runs.tables.delivery_table)."""
        return tables.delivery_table(self)

    def save(self, out: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """``save_run``: write this trace's run directory."""
        return save_run(self, out, extra)

    def spread(self) -> FloatArray:
        """Maximal pairwise distance at each recorded step: (K+1,)."""
        return spreads(self.positions)

    def fixed_range_energy(self) -> FloatArray:
        """Energy per step and agent had every agent kept its initial range (K, N)."""
        e = self.scenario.energy
        d0 = self.scenario.initial_ranges()
        return np.where(self.sent, e.epsilon * d0[None, :] ** e.alpha, 0.0)

    def numerical_lost(self) -> IntArray:
        """(K, N): how many of the edges counted in ``lost`` are numerical (beyond the range
        by at most the scenario's tolerance; rangeswarm.model.numerical)."""
        return numerical_lost(self.positions, self.ranges, self.sent, self.up, self.lost,
                              self.scenario.tolerance)

    def summary(self) -> dict[str, Any]:
        return summarize(self.scenario, self.positions, self.energy, self.lost, self.sent,
                         self.steps) | {"dropped_deliveries": int(self.dropped.sum()),
                                        "down_agent_steps": int(np.count_nonzero(~self.up)),
                                        "numerical_lost_edges": int(self.numerical_lost().sum())}


class _Delivered:
    """The descriptor behind ``Trace.delivered``: a trace may be built with a
    SparseDelivered (``load_run`` of a large team), kept as such until ``delivered`` is
    read, then densified once to (K, N, N) bool."""

    @staticmethod
    def raw(trace: Trace) -> BoolArray | SparseDelivered:
        value: BoolArray | SparseDelivered = trace.__dict__["_delivered"]
        return value

    def __get__(self, obj: Trace | None, owner: type) -> BoolArray:
        if obj is None:
            raise AttributeError("delivered")  # dataclasses: the field has no default
        value = _Delivered.raw(obj)
        if isinstance(value, SparseDelivered):
            value = obj.__dict__["_delivered"] = value.dense()
        return value

    def __set__(self, obj: Trace, value: BoolArray | SparseDelivered) -> None:
        obj.__dict__["_delivered"] = value


# after @dataclass made __init__: its assignment of ``delivered`` goes through __set__
setattr(Trace, "delivered", _Delivered())  # noqa: B010


def spreads(positions: FloatArray, budget: int = 1 << 22) -> FloatArray:
    """``laws.spread`` of each recorded step, (K+1, N, 2) -> (K+1,), a few steps at a time
    so that the (steps, N, N) distances stay within about ``budget`` floats."""
    chunk = max(1, budget // max(1, positions.shape[-2] ** 2))
    return np.concatenate([spread(positions[a:a + chunk])
                           for a in range(0, positions.shape[0], chunk)])


def summarize(
    scenario: Scenario,
    positions: FloatArray,
    energy: FloatArray,
    lost: IntArray,
    sent: BoolArray,
    steps: int,
) -> dict[str, Any]:
    """summary.json of a run (possibly partial: ``steps`` completed steps)."""
    spread_k = spreads(positions[: steps + 1])
    hits = np.flatnonzero(spread_k <= scenario.tolerance)
    per_agent = energy[:steps].sum(axis=0)
    e = scenario.energy
    baseline = (sent[:steps] * (e.epsilon * scenario.initial_ranges() ** e.alpha)).sum()
    return {
        "scenario": scenario.name,
        "steps": int(steps),
        "planned_steps": int(scenario.steps),
        "agents": scenario.n,
        "policy": scenario.policy,
        "send_policy": scenario.send_policy,
        "total_energy": float(per_agent.sum()),
        "energy_per_agent": [float(x) for x in per_agent],
        "fixed_range_energy": float(baseline),
        "transmissions": int(sent[:steps].sum()),
        "transmissions_per_agent": [int(x) for x in sent[:steps].sum(axis=0)],
        "lost_edges": int(lost[:steps].sum()),
        "final_spread": float(spread_k[-1]),
        "tolerance": scenario.tolerance,
        "consensus_step": int(hits[0]) if hits.size else None,
    }


def save_run(trace: Trace, out: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write scenario.toml, trace.npz and summary.json into ``out``; return ``out``. Each
    file is written whole or not at all (rangeswarm.runs.atomic.WriteFailed on a full disk).

    ``extra`` joins the summary; its ``provenance`` (rangeswarm.runs.provenance, made when the
    run started) defaults to one made now for ``extra["engine"]`` (default simulator).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "scenario.toml", to_toml(trace.scenario))
    write_trace(out / "trace.npz", trace_arrays(trace), trace.scenario.n)
    extra = extra or {}
    origin = extra.get("provenance") or provenance(extra.get("engine", "simulator"),
                                                   extra.get("clock", "lockstep"))
    write_json(out / "summary.json", trace.summary() | extra | {"provenance": origin})
    return out


def trace_arrays(trace: Trace) -> dict[str, np.ndarray | SparseDelivered]:
    """The arrays of trace.npz, ``delivered`` in the form the trace holds it."""
    return {name: _Delivered.raw(trace) if name == "delivered" else getattr(trace, name)
            for name in ARRAYS}


def load_run(run_dir: str | Path) -> Trace:
    """Read a run directory back into a Trace (the scenario's policy is not imported;
    ``delivered`` densified when first read); RunDirError if its files are missing or
    corrupt."""
    run_dir = Path(run_dir)
    try:
        scenario = load(run_dir / "scenario.toml", import_policy=False)
    except ScenarioError as exc:
        raise RunDirError(f"{run_dir}: {exc}") from None
    try:
        arrays = read_trace(run_dir / "trace.npz", ARRAYS)
    except TraceFileError as exc:
        raise RunDirError(str(exc)) from None
    check_shapes(scenario, arrays, run_dir / "trace.npz")
    return Trace(scenario=scenario, **arrays)  # type: ignore[arg-type]


def check_shapes(scenario: Scenario, arrays: dict[str, np.ndarray | SparseDelivered],
                 where: Path) -> None:
    """RunDirError unless the arrays have the shapes of one run of ``scenario``."""
    n = scenario.n
    missing = [a for a in ARRAYS[:7] if a not in arrays]
    if missing:
        raise RunDirError(f"{where}: no array {missing[0]!r}")
    sent = arrays["sent"]
    k = sent.shape[0] if len(sent.shape) else -1
    expected = {"positions": (k + 1, n, 2), "controls": (k, n, 2), "delivered": (k, n, n)}
    for name, a in arrays.items():
        want = expected.get(name, (k, n))
        if a.shape != want or k > scenario.steps:
            raise RunDirError(f"{where}: {name} has shape {a.shape}, expected {want} "
                              f"(a run of {n} agents, at most {scenario.steps} steps)")


def format_summary(summary: dict[str, Any]) -> str:
    """A short human summary of a run."""
    cs = summary["consensus_step"]
    lines = [
        f"scenario {summary['scenario']}: {summary['agents']} agents, {summary['steps']} steps, "
        f"policy {summary['policy']}" + (f", send {summary['send_policy']}"
                                         if summary.get("send_policy", "schedule") != "schedule"
                                         else ""),
        f"  transmissions   {summary['transmissions']}",
        f"  total energy    {summary['total_energy']:.6g}  "
        f"(fixed initial ranges: {summary['fixed_range_energy']:.6g})",
        f"  lost edges      {summary['lost_edges']}" + numerical_note(summary),
        f"  final spread    {summary['final_spread']:.3e}",
        "  consensus       "
        + (f"at step {cs} (spread <= {summary['tolerance']:g})" if cs is not None
           else f"not reached (tolerance {summary['tolerance']:g})"),
    ]
    return "\n".join(lines)


def numerical_note(summary: dict[str, Any]) -> str:
    """`` (M numerical: ...)`` after a count of lost edges, when M of them are numerical."""
    m = summary.get("numerical_lost_edges") or 0
    return (f" ({m} numerical: beyond the range by at most the tolerance "
            f"{summary['tolerance']:g})") if m else ""
