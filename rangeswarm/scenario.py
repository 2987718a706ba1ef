"""Scenario files (DESIGN §4): TOML decoded into frozen dataclasses, validated once, here.

Errors name the key and the reason (``agents[2].range: must be > 0, got -1.0``). The
paper's example of Section V is built in as ``paper``.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rangeswarm.laws import has_spanning_tree
from rangeswarm.policies import PolicyError, check_name, resolve
from rangeswarm.schedules import At, Every, Random, Schedule
from rangeswarm.spatial import sparse_delivery


class ScenarioError(ValueError):
    """An invalid scenario; the message names the offending key."""


@dataclass(frozen=True)
class Energy:
    epsilon: float = 1.0
    alpha: float = 2.0


@dataclass(frozen=True)
class Allow:
    """Explicit overrides of two checks, for experiments outside the paper's assumptions."""

    any_alpha: bool = False  # alpha outside [2, 4]
    no_spanning_tree: bool = False  # initial graph without a directed spanning tree


@dataclass(frozen=True)
class Crash:
    """Agent ``agent`` (0-based id) is down from ``step`` until ``restart`` (or for good)."""

    agent: int
    step: int
    restart: int | None = None


@dataclass(frozen=True)
class Faults:
    """Injected faults (rangeswarm.faults): delivery loss probability and agent crashes;
    real-time clock only (rangeswarm.rtfaults): delivery latency and jitter (model
    seconds, the unit of T) and channel (router) restarts at nominal steps."""

    loss: float = 0.0
    crashes: tuple[Crash, ...] = ()
    latency: float = 0.0
    jitter: float = 0.0
    channel_restarts: tuple[int, ...] = ()

    def crash_triples(self) -> tuple[tuple[int, int, int | None], ...]:
        return tuple((c.agent, c.step, c.restart) for c in self.crashes)


@dataclass(frozen=True)
class AgentSpec:
    position: tuple[float, float]
    range: float
    send: Schedule = field(default_factory=Every)
    name: str = ""
    drift: float = 0.0  # relative clock drift (real-time clock only), in (-0.5, 0.5)


@dataclass(frozen=True)
class Scenario:
    name: str
    steps: int
    T: float
    gamma: float
    agents: tuple[AgentSpec, ...]
    seed: int = 0
    tolerance: float = 1e-6
    policy: str = "alg1"
    energy: Energy = field(default_factory=Energy)
    allow: Allow = field(default_factory=Allow)
    faults: Faults = field(default_factory=Faults)

    @property
    def n(self) -> int:
        return len(self.agents)

    def names(self) -> list[str]:
        """Display names: the agent's own, else 1-based as in the paper."""
        return [a.name or str(i + 1) for i, a in enumerate(self.agents)]

    def positions(self) -> np.ndarray:
        return np.array([a.position for a in self.agents], dtype=np.float64)

    def initial_ranges(self) -> np.ndarray:
        return np.array([a.range for a in self.agents], dtype=np.float64)

    def with_policy(self, policy: str) -> Scenario:
        return replace(self, policy=policy)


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

# ----------------------------------------------------------------------------- decoding

_TOP_KEYS = {"name", "steps", "T", "gamma", "seed", "tolerance", "energy", "policy", "agents",
             "allow", "faults"}


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        prefix = f"{where}." if where else ""
        raise ScenarioError(
            f"{prefix}{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})"
        )


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{key}: must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    return float(value)


MAX_INT = 2**62  # larger step numbers, periods, seeds overflow the int64 arithmetic


def _integer(value: Any, key: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{key}: must be an integer, got {type(value).__name__} {value!r}")
    if minimum is not None and value < minimum:
        raise ScenarioError(f"{key}: must be >= {minimum}, got {value}")
    if value > MAX_INT:
        raise ScenarioError(f"{key}: must be <= 2**62, got {value}")
    return value


def _positive(value: Any, key: str) -> float:
    x = _number(value, key)
    if x <= 0.0:
        raise ScenarioError(f"{key}: must be > 0, got {x!r}")
    return x


def _table(value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: must be a table, got {type(value).__name__}")
    return value


def _schedule(value: Any, key: str) -> Schedule:
    table = _table(value, key)
    kinds = [k for k in ("every", "at", "random") if k in table]
    if len(kinds) != 1:
        raise ScenarioError(f"{key}: give exactly one of every, at, random")
    kind = kinds[0]
    if kind == "every":
        _check_keys(table, {"every", "offset"}, key)
        return Every(_integer(table["every"], f"{key}.every", 1),
                     _integer(table.get("offset", 0), f"{key}.offset", 0))
    if kind == "at":
        _check_keys(table, {"at"}, key)
        steps = table["at"]
        if not isinstance(steps, list):
            raise ScenarioError(f"{key}.at: must be a list of steps")
        ints = [_integer(s, f"{key}.at[{j}]", 0) for j, s in enumerate(steps)]
        if any(b <= a for a, b in itertools.pairwise(ints)):
            raise ScenarioError(f"{key}.at: steps must be strictly increasing")
        return At(tuple(ints))
    _check_keys(table, {"random", "offset"}, key)
    bounds = table["random"]
    if not isinstance(bounds, list) or len(bounds) != 2:
        raise ScenarioError(f"{key}.random: must be [a, b], the bounds of the interval")
    low = _integer(bounds[0], f"{key}.random[0]", 1)
    high = _integer(bounds[1], f"{key}.random[1]", 1)
    if high < low:
        raise ScenarioError(f"{key}.random: need a <= b, got [{low}, {high}]")
    return Random(low, high, _integer(table.get("offset", 0), f"{key}.offset", 0))


def _faults(value: Any, n: int, steps: int) -> Faults:
    table = _table(value, "faults")
    _check_keys(table, {"loss", "crash", "latency", "jitter", "channel_restart"}, "faults")
    loss = _number(table.get("loss", 0.0), "faults.loss")
    if not 0.0 <= loss < 1.0:
        raise ScenarioError(f"faults.loss: must lie in [0, 1), got {loss!r}")
    latency, jitter = (_number(table.get(k, 0.0), f"faults.{k}") for k in ("latency", "jitter"))
    for k, v in (("latency", latency), ("jitter", jitter)):
        if v < 0.0:
            raise ScenarioError(f"faults.{k}: must be >= 0 (model seconds), got {v!r}")
    crashes_v = table.get("crash", [])
    if not isinstance(crashes_v, list):
        raise ScenarioError("faults.crash: must be an array of tables ([[faults.crash]])")
    crashes = []
    for c, entry in enumerate(crashes_v):
        key = f"faults.crash[{c}]"
        t = _table(entry, key)
        _check_keys(t, {"agent", "step", "restart"}, key)
        for required in ("agent", "step"):
            if required not in t:
                raise ScenarioError(f"{key}.{required}: missing")
        agent = _integer(t["agent"], f"{key}.agent", 0)
        if agent >= n:
            raise ScenarioError(f"{key}.agent: no agent {agent} (ids are 0..{n - 1})")
        step = _integer(t["step"], f"{key}.step", 0)
        if step >= steps:
            raise ScenarioError(f"{key}.step: must be < steps = {steps}, got {step}")
        restart = t.get("restart")
        if restart is not None and _integer(restart, f"{key}.restart", step + 1) > steps:
            raise ScenarioError(f"{key}.restart: after the last step {steps}")
        crashes.append(Crash(agent, step, restart))
    by_agent = sorted(crashes, key=lambda c: (c.agent, c.step))
    for a, b in itertools.pairwise(by_agent):
        if a.agent == b.agent and (a.restart is None or b.step < a.restart):
            raise ScenarioError(f"faults.crash: crashes of agent {a.agent} overlap")
    return Faults(loss=loss, crashes=tuple(crashes), latency=latency, jitter=jitter,
                  channel_restarts=_channel_restarts(table.get("channel_restart", []), steps))


def _channel_restarts(value: Any, steps: int) -> tuple[int, ...]:
    """[[faults.channel_restart]] tables with ``step``: strictly increasing, in 1..K-1."""
    if not isinstance(value, list):
        raise ScenarioError("faults.channel_restart: must be an array of tables "
                            "([[faults.channel_restart]])")
    out: list[int] = []
    for c, entry in enumerate(value):
        key = f"faults.channel_restart[{c}]"
        t = _table(entry, key)
        _check_keys(t, {"step"}, key)
        if "step" not in t:
            raise ScenarioError(f"{key}.step: missing")
        step = _integer(t["step"], f"{key}.step", 1)
        if step >= steps:
            raise ScenarioError(f"{key}.step: must be < steps = {steps}, got {step}")
        if out and step <= out[-1]:
            raise ScenarioError(f"{key}.step: steps must be strictly increasing")
        out.append(step)
    return tuple(out)


def _agent(value: Any, key: str) -> AgentSpec:
    table = _table(value, key)
    _check_keys(table, {"position", "range", "send", "name", "drift"}, key)
    for required in ("position", "range"):
        if required not in table:
            raise ScenarioError(f"{key}.{required}: missing")
    pos = table["position"]
    if not isinstance(pos, list) or len(pos) != 2:
        raise ScenarioError(f"{key}.position: must be [x, y]")
    name = table.get("name", "")
    if not isinstance(name, str):
        raise ScenarioError(f"{key}.name: must be a string")
    drift = _number(table.get("drift", 0.0), f"{key}.drift")
    if not -0.5 < drift < 0.5:
        raise ScenarioError(f"{key}.drift: must lie in (-0.5, 0.5), got {drift!r}")
    return AgentSpec(
        position=(_number(pos[0], f"{key}.position[0]"), _number(pos[1], f"{key}.position[1]")),
        range=_positive(table["range"], f"{key}.range"),
        send=_schedule(table.get("send", {"every": 1}), f"{key}.send"),
        name=name,
        drift=drift,
    )


def parse(data: dict[str, Any], import_policy: bool = True) -> Scenario:
    """Validate a decoded TOML document and build its Scenario. ``import_policy=False``
    checks a dotted policy path ``package.module:function`` for its form only, without
    importing (running) it: for scenarios that are only shown or reviewed."""
    _check_keys(data, _TOP_KEYS, "")
    for required in ("steps", "T", "agents"):
        if required not in data:
            raise ScenarioError(f"{required}: missing")
    name = data.get("name", "scenario")
    if not isinstance(name, str):
        raise ScenarioError("name: must be a string")
    energy_t = _table(data.get("energy", {}), "energy")
    _check_keys(energy_t, {"epsilon", "alpha"}, "energy")
    allow_t = _table(data.get("allow", {}), "allow")
    _check_keys(allow_t, {"any_alpha", "no_spanning_tree"}, "allow")
    for k, v in allow_t.items():
        if not isinstance(v, bool):
            raise ScenarioError(f"allow.{k}: must be true or false")
    allow = Allow(**allow_t)
    policy_t = _table(data.get("policy", {}), "policy")
    _check_keys(policy_t, {"range"}, "policy")
    policy = policy_t.get("range", "alg1")
    if not isinstance(policy, str):
        raise ScenarioError("policy.range: must be a string")
    try:
        resolve(policy) if import_policy else check_name(policy)
    except PolicyError as exc:
        raise ScenarioError(f"policy.range: {exc}") from exc
    agents_v = data["agents"]
    if not isinstance(agents_v, list) or not agents_v:
        raise ScenarioError("agents: must be a non-empty array of tables ([[agents]])")
    agents = tuple(_agent(a, f"agents[{i}]") for i, a in enumerate(agents_v))
    steps = _integer(data["steps"], "steps", 1)
    energy = Energy(
        epsilon=_positive(energy_t.get("epsilon", 1.0), "energy.epsilon"),
        alpha=_positive(energy_t.get("alpha", 2.0), "energy.alpha"),
    )
    scenario = Scenario(
        name=name,
        steps=steps,
        T=_positive(data["T"], "T"),
        gamma=_positive(data.get("gamma", 1.0), "gamma"),
        seed=_integer(data.get("seed", 0), "seed", 0),
        tolerance=_positive(data.get("tolerance", 1e-6), "tolerance"),
        policy=policy,
        energy=energy,
        allow=allow,
        agents=agents,
        faults=_faults(data.get("faults", {}), len(agents), steps),
    )
    validate(scenario)
    return scenario


def validate(s: Scenario) -> None:
    """The cross-field rules of the paper: T < 1/N, alpha in [2, 4], a spanning tree."""
    if s.n * s.T >= 1.0:
        raise ScenarioError(f"T: the paper requires T < 1/N = {1.0 / s.n:.6g}, got {s.T!r}")
    if not (2.0 <= s.energy.alpha <= 4.0) and not s.allow.any_alpha:
        raise ScenarioError(
            f"energy.alpha: must lie in [2, 4], got {s.energy.alpha!r} "
            "(set allow.any_alpha = true to override)"
        )
    if not s.allow.no_spanning_tree and not initial_graph_ok(s):
        raise ScenarioError(
            "agents: the initial graph (ranges and positions) has no directed spanning tree "
            "(set allow.no_spanning_tree = true to override)"
        )


def initial_graph_ok(s: Scenario) -> bool:
    """Whether the initial communication graph has a directed spanning tree (the graph of
    ``laws.delivery``, found with the spatial index: no N x N distance matrix)."""
    pairs = sparse_delivery(s.positions(), s.initial_ranges(), np.ones(s.n, dtype=np.bool_))
    return has_spanning_tree(pairs.dense())


def load(source: str | Path, import_policy: bool = True) -> Scenario:
    """A built-in scenario by name, or a TOML file by path (``import_policy``: see
    ``parse``)."""
    if isinstance(source, str) and source in BUILTIN:
        return BUILTIN[source]
    path = Path(source)
    if not path.is_file():
        known = ", ".join(sorted(BUILTIN))
        raise ScenarioError(f"{source}: no such scenario file (built-in scenarios: {known})")
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not a UTF-8 text file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    return parse(data, import_policy)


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
    return "\n".join(lines) + "\n"


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
