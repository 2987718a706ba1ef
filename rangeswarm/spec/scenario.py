"""Scenarios (docs/semantics.md §7): frozen dataclasses that validate themselves, and
their TOML form.

Every dataclass checks its values in ``__post_init__`` (rangeswarm.model.checks) and
``Scenario`` adds the cross-field rules (``validate``), so a scenario built or changed in
Python (``dataclasses.replace(load("paper"), T=5.0)``) is refused exactly like the same
TOML file. Errors name the key and the reason (``agents[2].range: must be > 0, got
-1.0``). The paper's example of Section V is built in as ``paper``.
"""

from __future__ import annotations

import hashlib
import itertools
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.model.checks import ScenarioError as ScenarioError
from rangeswarm.model.checks import (
    boolean,
    integer,
    number,
    positive,
    string,
    within,
)
from rangeswarm.model.laws import has_spanning_tree
from rangeswarm.model.policies import PolicyError, check_name, resolve
from rangeswarm.model.schedules import At, Every, Random, Schedule
from rangeswarm.model.sendpolicies import MAX_GAP, SCHEDULE, SendPolicyError
from rangeswarm.model.sendpolicies import check_name as check_send
from rangeswarm.model.sendpolicies import resolve as resolve_send
from rangeswarm.model.spatial import sparse_delivery


def _set(obj: object, name: str, value: Any) -> None:
    """Store a field's canonical value in a frozen dataclass (in ``__post_init__``)."""
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class Energy:
    epsilon: float = 1.0
    alpha: float = 2.0

    def __post_init__(self) -> None:
        _set(self, "epsilon", positive(self.epsilon, "epsilon"))
        _set(self, "alpha", positive(self.alpha, "alpha"))


@dataclass(frozen=True)
class Allow:
    """Explicit overrides of two checks, for experiments outside the paper's assumptions."""

    any_alpha: bool = False  # alpha outside [2, 4]
    no_spanning_tree: bool = False  # initial graph without a directed spanning tree

    def __post_init__(self) -> None:
        boolean(self.any_alpha, "any_alpha")
        boolean(self.no_spanning_tree, "no_spanning_tree")


@dataclass(frozen=True)
class Crash:
    """Agent ``agent`` (0-based id) is down from ``step`` until ``restart`` (or for good)."""

    agent: int
    step: int
    restart: int | None = None

    def __post_init__(self) -> None:
        _set(self, "agent", integer(self.agent, "agent", 0))
        _set(self, "step", integer(self.step, "step", 0))
        if self.restart is not None:
            _set(self, "restart", integer(self.restart, "restart", self.step + 1))


@dataclass(frozen=True)
class Faults:
    """Injected faults (rangeswarm.model.faults): delivery loss probability and agent crashes;
    real-time clock only (rangeswarm.model.faults): delivery latency and jitter (model
    seconds, the unit of T) and channel (router) restarts at nominal steps."""

    loss: float = 0.0
    crashes: tuple[Crash, ...] = ()
    latency: float = 0.0
    jitter: float = 0.0
    channel_restarts: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        loss = number(self.loss, "loss")
        if not 0.0 <= loss < 1.0:
            raise ScenarioError(f"loss: must lie in [0, 1), got {loss!r}")
        _set(self, "loss", loss)
        for k in ("latency", "jitter"):
            v = number(getattr(self, k), k)
            if v < 0.0:
                raise ScenarioError(f"{k}: must be >= 0 (model seconds), got {v!r}")
            _set(self, k, v)
        crashes = tuple(self.crashes)
        for c, crash in enumerate(crashes):
            if not isinstance(crash, Crash):
                raise ScenarioError(f"crash[{c}]: must be a Crash, got {crash!r}")
        by_agent = sorted(crashes, key=lambda c: (c.agent, c.step))
        for a, b in itertools.pairwise(by_agent):
            if a.agent == b.agent and (a.restart is None or b.step < a.restart):
                raise ScenarioError(f"crash: crashes of agent {a.agent} overlap")
        _set(self, "crashes", crashes)
        restarts = tuple(integer(k, f"channel_restart[{c}].step", 1)
                         for c, k in enumerate(self.channel_restarts))
        for c in range(1, len(restarts)):
            if restarts[c] <= restarts[c - 1]:
                raise ScenarioError(f"channel_restart[{c}].step: steps must be strictly "
                                    "increasing")
        _set(self, "channel_restarts", restarts)

    def crash_triples(self) -> tuple[tuple[int, int, int | None], ...]:
        return tuple((c.agent, c.step, c.restart) for c in self.crashes)


@dataclass(frozen=True)
class Realtime:
    """The real-time clock's model (``[realtime]``; docs/policies.md, section 8): ``latency``
    is the bound L (model seconds) on a report's arrival after its due time; None means the
    default, one period T. The simulator and the lockstep clock ignore it (L = 0 there)."""

    latency: float | None = None

    def __post_init__(self) -> None:
        if self.latency is not None:
            latency = number(self.latency, "latency")
            if latency < 0.0:
                raise ScenarioError(f"latency: must be >= 0 (model seconds), got {latency!r}")
            _set(self, "latency", latency)


@dataclass(frozen=True)
class AgentSpec:
    position: tuple[float, float]
    range: float
    send: Schedule = field(default_factory=Every)
    name: str = ""
    drift: float = 0.0  # relative clock drift (real-time clock only), in (-0.5, 0.5)
    phase: float = 0.0  # offset of the own ticks, in own periods (real-time only), in [0, 1)

    def __post_init__(self) -> None:
        pos = self.position
        if isinstance(pos, str) or not isinstance(pos, Sequence | np.ndarray) or len(pos) != 2:
            raise ScenarioError("position: must be [x, y]")
        _set(self, "position", (number(pos[0], "position[0]"), number(pos[1], "position[1]")))
        _set(self, "range", positive(self.range, "range"))
        if not isinstance(self.send, Every | At | Random):
            raise ScenarioError(f"send: must be a schedule (Every, At, Random), got "
                                f"{self.send!r}")
        string(self.name, "name")
        drift = number(self.drift, "drift")
        if not -0.5 < drift < 0.5:
            raise ScenarioError(f"drift: must lie in (-0.5, 0.5), got {drift!r}")
        _set(self, "drift", drift)
        phase = number(self.phase, "phase")
        if not 0.0 <= phase < 1.0:
            raise ScenarioError(f"phase: must lie in [0, 1), got {phase!r}")
        _set(self, "phase", phase)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (docs/semantics.md §7): built from TOML by ``parse``/``load``
    or in Python (``Scenario(...)``, ``dataclasses.replace``), checked by the same rules
    either way."""

    name: str
    steps: int
    T: float
    gamma: float
    agents: tuple[AgentSpec, ...]
    seed: int = 0
    tolerance: float = 1e-6
    policy: str = "alg1"
    send_policy: str = SCHEDULE  # [policy] send: a send policy, or the agents' own tables
    max_gap: int = MAX_GAP  # [policy] max_gap: the largest gap a send policy may choose
    energy: Energy = field(default_factory=Energy)
    allow: Allow = field(default_factory=Allow)
    faults: Faults = field(default_factory=Faults)
    realtime: Realtime = field(default_factory=Realtime)

    def __post_init__(self) -> None:
        string(self.name, "name")
        _set(self, "steps", integer(self.steps, "steps", 1))
        _set(self, "T", positive(self.T, "T"))
        _set(self, "gamma", positive(self.gamma, "gamma"))
        _set(self, "seed", integer(self.seed, "seed", 0))
        _set(self, "tolerance", positive(self.tolerance, "tolerance"))
        string(self.policy, "policy.range")
        try:
            check_name(self.policy)
        except PolicyError as exc:
            raise ScenarioError(f"policy.range: {exc}") from None
        string(self.send_policy, "policy.send")
        try:
            check_send(self.send_policy)
        except SendPolicyError as exc:
            raise ScenarioError(f"policy.send: {exc}") from None
        _set(self, "max_gap", integer(self.max_gap, "policy.max_gap", 1))
        if isinstance(self.agents, str | bytes) or not isinstance(self.agents, Sequence):
            raise ScenarioError("agents: must be a non-empty sequence of AgentSpec")
        agents = tuple(self.agents)
        if not agents:
            raise ScenarioError("agents: must be a non-empty array of tables ([[agents]])")
        for i, a in enumerate(agents):
            if not isinstance(a, AgentSpec):
                raise ScenarioError(f"agents[{i}]: must be an AgentSpec, got {a!r}")
        _set(self, "agents", agents)
        for key, kind in (("energy", Energy), ("allow", Allow), ("faults", Faults),
                          ("realtime", Realtime)):
            if not isinstance(getattr(self, key), kind):
                raise ScenarioError(f"{key}: must be a {kind.__name__}")
        validate(self)

    @property
    def n(self) -> int:
        return len(self.agents)

    @property
    def latency_bound(self) -> float:
        """L of the real-time model, model seconds: ``[realtime] latency``, by default T."""
        return self.T if self.realtime.latency is None else self.realtime.latency

    def names(self) -> list[str]:
        """Display names: the agent's own, else 1-based as in the paper."""
        return [a.name or str(i + 1) for i, a in enumerate(self.agents)]

    def positions(self) -> np.ndarray:
        return np.array([a.position for a in self.agents], dtype=np.float64)

    def initial_ranges(self) -> np.ndarray:
        return np.array([a.range for a in self.agents], dtype=np.float64)

    def with_policy(self, policy: str) -> Scenario:
        return replace(self, policy=policy)

    def with_spread_phases(self) -> Scenario:
        """Agent i at phase i / N (real-time clock): the team's ticks spread evenly over
        a period instead of all at once."""
        return replace(self, agents=tuple(replace(a, phase=i / self.n)
                                          for i, a in enumerate(self.agents)))

    @property
    def decides_sends(self) -> bool:
        """Whether a send policy decides the transmissions (else the agents' tables)."""
        return self.send_policy != SCHEDULE


# ----------------------------------------------------------------------------- decoding

_TOP_KEYS = {"name", "steps", "T", "gamma", "seed", "tolerance", "energy", "policy", "agents",
             "allow", "faults", "realtime"}


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        prefix = f"{where}." if where else ""
        raise ScenarioError(
            f"{prefix}{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})"
        )


def _table(value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: must be a table, got {type(value).__name__}")
    return value


def _list(value: Any, key: str, what: str) -> list[Any]:
    if not isinstance(value, list):
        raise ScenarioError(f"{key}: must be {what}")
    return value


def _schedule(value: Any, key: str) -> Schedule:
    table = _table(value, key)
    kinds = [k for k in ("every", "at", "random") if k in table]
    if len(kinds) != 1:
        raise ScenarioError(f"{key}: give exactly one of every, at, random")
    kind = kinds[0]
    with within(key):
        if kind == "every":
            _check_keys(table, {"every", "offset"}, "")
            return Every(table["every"], table.get("offset", 0))
        if kind == "at":
            _check_keys(table, {"at"}, "")
            return At(tuple(_list(table["at"], "at", "a list of steps")))
        _check_keys(table, {"random", "offset"}, "")
        bounds = table["random"]
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise ScenarioError("random: must be [a, b], the bounds of the interval")
        return Random(bounds[0], bounds[1], table.get("offset", 0))


def _entries(value: Any, key: str, allowed: set[str], required: tuple[str, ...]) \
        -> list[dict[str, Any]]:
    """An array of tables ([[key]]), each checked for unknown and missing keys."""
    out = []
    for c, entry in enumerate(_list(value, key, f"an array of tables ([[{key}]])")):
        t = _table(entry, f"{key}[{c}]")
        _check_keys(t, allowed, f"{key}[{c}]")
        for name in required:
            if name not in t:
                raise ScenarioError(f"{key}[{c}].{name}: missing")
        out.append(t)
    return out


def _faults(value: Any) -> Faults:
    table = _table(value, "faults")
    _check_keys(table, {"loss", "crash", "latency", "jitter", "channel_restart"}, "faults")
    crashes = []
    for c, t in enumerate(_entries(table.get("crash", []), "faults.crash",
                                   {"agent", "step", "restart"}, ("agent", "step"))):
        with within(f"faults.crash[{c}]"):
            crashes.append(Crash(t["agent"], t["step"], t.get("restart")))
    restarts = [t["step"] for t in _entries(table.get("channel_restart", []),
                                             "faults.channel_restart", {"step"}, ("step",))]
    with within("faults"):
        return Faults(loss=table.get("loss", 0.0), crashes=tuple(crashes),
                      latency=table.get("latency", 0.0), jitter=table.get("jitter", 0.0),
                      channel_restarts=tuple(restarts))


def _realtime(value: Any) -> Realtime:
    table = _table(value, "realtime")
    _check_keys(table, {"latency"}, "realtime")
    with within("realtime"):
        return Realtime(table.get("latency"))


def _agent(value: Any, key: str) -> AgentSpec:
    table = _table(value, key)
    _check_keys(table, {"position", "range", "send", "name", "drift", "phase"}, key)
    for required in ("position", "range"):
        if required not in table:
            raise ScenarioError(f"{key}.{required}: missing")
    send = _schedule(table.get("send", {"every": 1}), f"{key}.send")
    with within(key):
        pos = table["position"]
        return AgentSpec(position=tuple(pos) if isinstance(pos, list) else pos,
                         range=table["range"], send=send, name=table.get("name", ""),
                         drift=table.get("drift", 0.0), phase=table.get("phase", 0.0))


def parse(data: dict[str, Any], import_policy: bool = False) -> Scenario:
    """Validate a decoded TOML document and build its Scenario.

    This checks the document's structure (tables, unknown and missing keys); the values
    are checked by the dataclasses themselves, as for a scenario built in Python. A dotted
    policy path is checked for its form only, not imported (``policies.resolve`` does that
    where a run starts), so reading a run's scenario never runs a user's code;
    ``import_policy=True`` imports it here too (a ScenarioError if that fails).
    """
    _check_keys(data, _TOP_KEYS, "")
    for required in ("steps", "T", "agents"):
        if required not in data:
            raise ScenarioError(f"{required}: missing")
    energy_t = _table(data.get("energy", {}), "energy")
    _check_keys(energy_t, {"epsilon", "alpha"}, "energy")
    allow_t = _table(data.get("allow", {}), "allow")
    _check_keys(allow_t, {"any_alpha", "no_spanning_tree"}, "allow")
    policy_t = _table(data.get("policy", {}), "policy")
    _check_keys(policy_t, {"range", "send", "max_gap"}, "policy")
    agents_v = data["agents"]
    if not isinstance(agents_v, list) or not agents_v:
        raise ScenarioError("agents: must be a non-empty array of tables ([[agents]])")
    agents = tuple(_agent(a, f"agents[{i}]") for i, a in enumerate(agents_v))
    with within("energy"):
        energy = Energy(**energy_t)
    with within("allow"):
        allow = Allow(**allow_t)
    scenario = Scenario(
        name=data.get("name", "scenario"),
        steps=data["steps"],
        T=data["T"],
        gamma=data.get("gamma", 1.0),
        seed=data.get("seed", 0),
        tolerance=data.get("tolerance", 1e-6),
        policy=policy_t.get("range", "alg1"),
        send_policy=policy_t.get("send", SCHEDULE),
        max_gap=policy_t.get("max_gap", MAX_GAP),
        energy=energy,
        allow=allow,
        agents=agents,
        faults=_faults(data.get("faults", {})),
        realtime=_realtime(data.get("realtime", {})),
    )
    if import_policy:
        try:
            resolve(scenario.policy)
        except PolicyError as exc:
            raise ScenarioError(f"policy.range: {exc}") from None
        try:
            resolve_send(scenario.send_policy)
        except SendPolicyError as exc:
            raise ScenarioError(f"policy.send: {exc}") from None
    return scenario


def validate(s: Scenario) -> None:
    """The cross-field rules: T < 1/N (the paper), alpha in [2, 4], faults that fit the
    team and the run, and an initial graph with a directed spanning tree."""
    if s.n * s.T >= 1.0:
        raise ScenarioError(f"T: the paper requires T < 1/N = {1.0 / s.n:.6g}, got {s.T!r}")
    if not (2.0 <= s.energy.alpha <= 4.0) and not s.allow.any_alpha:
        raise ScenarioError(
            f"energy.alpha: must lie in [2, 4], got {s.energy.alpha!r} "
            "(set allow.any_alpha = true to override)"
        )
    for c, crash in enumerate(s.faults.crashes):
        if crash.agent >= s.n:
            raise ScenarioError(f"faults.crash[{c}].agent: no agent {crash.agent} "
                                f"(ids are 0..{s.n - 1})")
        if crash.step >= s.steps:
            raise ScenarioError(f"faults.crash[{c}].step: must be < steps = {s.steps}, "
                                f"got {crash.step}")
        if crash.restart is not None and crash.restart > s.steps:
            raise ScenarioError(f"faults.crash[{c}].restart: after the last step {s.steps}")
    for c, step in enumerate(s.faults.channel_restarts):
        if step >= s.steps:
            raise ScenarioError(f"faults.channel_restart[{c}].step: must be < steps = "
                                f"{s.steps}, got {step}")
    if not s.allow.no_spanning_tree and not initial_graph_ok(s):
        raise ScenarioError(
            "agents: the initial graph (ranges and positions) has no directed spanning tree "
            "(set allow.no_spanning_tree = true to override)"
        )


def initial_graph_ok(s: Scenario) -> bool:
    """Whether the initial communication graph has a directed spanning tree (the graph of
    ``laws.delivery``, found with the spatial index: no N x N distance matrix).

    Remembered by a digest of positions and ranges: ``replace`` of another field (policy,
    T, ...), as a stress run does for every trial and policy, checks the same graph again.
    """
    pos, ranges = s.positions(), s.initial_ranges()
    key = hashlib.blake2b(pos.tobytes() + ranges.tobytes(), digest_size=16).digest()
    ok = _GRAPH_OK.get(key)
    if ok is None:
        pairs = sparse_delivery(pos, ranges, np.ones(s.n, dtype=np.bool_))
        ok = has_spanning_tree(pairs.dense())
        if len(_GRAPH_OK) >= 4096:
            _GRAPH_OK.clear()
        _GRAPH_OK[key] = ok
    return ok


_GRAPH_OK: dict[bytes, bool] = {}


PAPER = Scenario(
    name="paper",
    steps=400,
    T=0.1,
    gamma=1.0,
    seed=0,
    agents=(
        AgentSpec((2.0, 2.0), 3.5),
        AgentSpec((1.4, 3.2), 2.5),
        AgentSpec((3.7, 5.2), 1.5),
        AgentSpec((4.5, 4.3), 1.4),
    ),
)
BUILTIN = {"paper": PAPER}


def load(source: str | Path, import_policy: bool = False) -> Scenario:
    """A built-in scenario by name, or a TOML file by path (``import_policy``: see
    ``parse``)."""
    if isinstance(source, str) and source in BUILTIN:
        return BUILTIN[source]
    path = Path(source)
    if not path.is_file():
        known = ", ".join(sorted(BUILTIN))
        raise ScenarioError(f"{source}: no such scenario file (built-in scenarios: {known})")
    return parse(read_toml(path), import_policy)


def toml_document(text: str, where: str) -> dict[str, Any]:
    """The table of a TOML text; ScenarioError naming ``where`` if it is not valid TOML,
    or nests deeper than the parser can follow (``x = [[[[...]]]]``, 5000 deep)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not valid TOML here: arrays or tables nested too "
                            "deeply") from None


def loads_bytes(raw: bytes, path: str | Path, import_policy: bool = False) -> Scenario:
    """The scenario of a TOML file's bytes (``path``: its name, for the errors)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a UTF-8 text file: {exc}") from None
    return parse(toml_document(text, str(path)), import_policy)


def read_toml(path: Path) -> dict[str, Any]:
    """The table of a TOML file (scenario or sweep file); ScenarioError naming the file if
    it cannot be read, is not UTF-8 or is not valid TOML."""
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a UTF-8 text file: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    return toml_document(text, str(path))


# ----------------------------------------------------------------------------- encoding


def _schedule_toml(s: Schedule) -> str:
    match s:
        case Every(every=p, offset=o):
            return f"{{ every = {p}, offset = {o} }}"
        case At(steps=steps):
            return f"{{ at = [{', '.join(str(k) for k in steps)}] }}"
        case Random(low=a, high=b, offset=o):
            return f"{{ random = [{a}, {b}], offset = {o} }}"
    raise TypeError(f"not a schedule: {s!r}")


def to_toml(s: Scenario) -> str:
    """The scenario as a TOML document that ``load`` reads back to an equal Scenario."""
    lines = [
        f"name = {_quote(s.name)}",
        f"steps = {s.steps}",
        f"T = {s.T!r}",
        f"gamma = {s.gamma!r}",
        f"seed = {s.seed}",
        f"tolerance = {s.tolerance!r}",
        "",
        "[energy]",
        f"epsilon = {s.energy.epsilon!r}",
        f"alpha = {s.energy.alpha!r}",
        "",
        "[policy]",
        f"range = {_quote(s.policy)}",
    ]
    if s.send_policy != SCHEDULE or s.max_gap != MAX_GAP:
        lines += [f"send = {_quote(s.send_policy)}", f"max_gap = {s.max_gap}"]
    if s.allow != Allow():
        lines += ["", "[allow]", f"any_alpha = {str(s.allow.any_alpha).lower()}",
                  f"no_spanning_tree = {str(s.allow.no_spanning_tree).lower()}"]
    if s.faults != Faults():
        lines += ["", "[faults]", f"loss = {s.faults.loss!r}"]
        if s.faults.latency or s.faults.jitter:
            lines += [f"latency = {s.faults.latency!r}", f"jitter = {s.faults.jitter!r}"]
        for c in s.faults.crashes:
            lines += ["", "[[faults.crash]]", f"agent = {c.agent}", f"step = {c.step}"]
            if c.restart is not None:
                lines.append(f"restart = {c.restart}")
        for step in s.faults.channel_restarts:
            lines += ["", "[[faults.channel_restart]]", f"step = {step}"]
    if s.realtime.latency is not None:
        lines += ["", "[realtime]", f"latency = {s.realtime.latency!r}"]
    for a in s.agents:
        lines += ["", "[[agents]]"]
        if a.name:
            lines.append(f"name = {_quote(a.name)}")
        lines += [
            f"position = [{a.position[0]!r}, {a.position[1]!r}]",
            f"range = {a.range!r}",
            f"send = {_schedule_toml(a.send)}",
        ]
        if a.drift:
            lines.append(f"drift = {a.drift!r}")
        if a.phase:
            lines.append(f"phase = {a.phase!r}")
    return "\n".join(lines) + "\n"


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
