"""Parameter grids of `swarm stress` (docs/stress.md, "Sweeps"): ``--param NAME=V1,V2``,
``--zip A=... B=...`` and sweep TOML files, decoded and validated once, here, into the points
of a stress run (for the command line and rangeswarm.api alike).

A grid is a list of groups: a ``--param`` (or a ``[grid]`` key) is a group of one axis, a
``--zip`` (or a ``[[zip]]`` table) a group of axes that advance together; the points are the
product of the groups. A point is labelled by the first axis of each group (the others
follow it), and a group of one value is a setting, not an axis.

Every point is checked before any work: its first trial's scenario goes through the
scenario file validator (``scenario.parse`` of its TOML), so a grid point that makes an
invalid scenario (``T >= 1/N``, alpha outside [2, 4], loss outside [0, 1)) is a one-line
error naming the point.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rangeswarm.model.policies import COMPARED
from rangeswarm.model.policies import resolve as resolve_policy
from rangeswarm.model.sendpolicies import MAX_GAP, SCHEDULE
from rangeswarm.model.sendpolicies import resolve as resolve_send
from rangeswarm.spec.limits import require_scenario_fits
from rangeswarm.spec.scenario import ScenarioError, parse, read_toml, to_toml
from rangeswarm.study.generate import parse_kind
from rangeswarm.study.relative import FORMS, Relative, parse_relative, resolve
from rangeswarm.study.stress import Grid, StressConfig, trial_scenario

# name -> type of the values; "policy" is the list of policies every point runs
PARAMS: dict[str, type] = {
    "agents": int, "steps": int, "schedule": str, "T": float, "gamma": float,
    "alpha": float, "epsilon": float, "loss": float, "crashes": int, "down": int,
    "spacing": float, "policy": str, "send": str, "max_gap": int,
}
ALIASES = {"policy.send": "send", "policy.max_gap": "max_gap"}  # the scenario keys' names
SETTINGS: dict[str, type] = {"trials": int, "seed": int}  # one value per run, not an axis
DEFAULTS: dict[str, Any] = {"schedule": "random:1-5", "steps": 300, "seed": 0,
                            "policy": COMPARED, "send": SCHEDULE, "max_gap": MAX_GAP}


Group = list[tuple[str, list[Any]]]  # axes that advance together, each with its values


class SweepError(ValueError):
    """A bad grid, sweep file or point: the message names the parameter or the point."""


@dataclass(frozen=True)
class Sweep:
    points: tuple[StressConfig, ...]
    axes: tuple[str, ...]  # swept parameter names, in grid order (policy excluded)
    grid: Grid = field(default_factory=Grid)  # axes, zipped groups, labels, relative settings


def _value(name: str, text: Any, where: str, cli: bool = False) -> Any:
    """One value of parameter ``name`` from CLI text (``cli``: also any str of the API) or
    TOML (typed); T and steps also take a relative form (rangeswarm.study.relative)."""
    kind = PARAMS.get(name) or SETTINGS[name]
    if name in FORMS and isinstance(text, str):
        relative = parse_relative(name, text)
        if relative is not None:
            return relative
        if not cli:
            raise SweepError(f"{where}: {name} must be a number or {FORMS[name]}, got {text!r}")
    if cli and kind is not str and isinstance(text, str):
        try:
            text = int(text) if kind is int else float(text)
        except ValueError:
            word = "integers" if kind is int else "numbers"
            also = f" or {FORMS[name]}" if name in FORMS else ""
            raise SweepError(f"{where}: {name} takes {word}{also}, got {text!r}") from None
    if kind is float and isinstance(text, int) and not isinstance(text, bool):
        text = float(text)
    if not isinstance(text, kind) or isinstance(text, bool):
        raise SweepError(f"{where}: {name} must be {kind.__name__}, got "
                         f"{type(text).__name__} {text!r}")
    if isinstance(text, float) and not math.isfinite(text):
        raise SweepError(f"{where}: {name} must be finite, got {text!r}")
    return text


def parse_param(text: str, flag: str = "--param") -> tuple[str, list[Any]]:
    """``"gamma=0.5,1,2"`` -> ("gamma", [0.5, 1.0, 2.0])."""
    name, eq, values = text.partition("=")
    name = ALIASES.get(name.strip(), name.strip())
    if not eq or not values.strip():
        raise SweepError(f"{flag} {text!r}: expected NAME=V1,V2,...")
    if name not in PARAMS:
        raise SweepError(f"{flag} {name}: unknown parameter (known: {', '.join(PARAMS)})")
    return name, [_value(name, v.strip(), f"{flag} {name}", cli=True) for v in values.split(",")]


def parse_zip(texts: Sequence[str]) -> Group:
    """``["agents=4,16", "steps=400,800"]`` (one ``--zip``) -> a group of zipped axes."""
    return [parse_param(t, "--zip") for t in texts]


def _zip_group(where: str, group: Group) -> Group:
    """A group of zipped axes checked: known names, each once, equal numbers of values."""
    names = [n for n, _ in group]
    if len(set(names)) != len(names):
        raise SweepError(f"{where}: a parameter is listed twice in {', '.join(names)}")
    if "policy" in names and len(names) > 1:
        raise SweepError(f"{where}: policy cannot be zipped (every point runs every policy)")
    lengths = {len(v) for _, v in group}
    if len(lengths) > 1:
        counts = ", ".join(f"{n} {len(v)}" for n, v in group)
        raise SweepError(f"{where}: zipped axes need equal numbers of values, got {counts}")
    return group


def load_sweep(path: Path) -> tuple[dict[str, Any], list[Group]]:
    """A sweep file: top-level settings and base values, ``[grid]`` axes (lists) and
    ``[[zip]]`` tables (each a group of zipped axes), in the file's order."""
    if not path.is_file():
        raise SweepError(f"{path}: no such sweep file")
    try:
        data = read_toml(path)
    except ScenarioError as exc:  # not readable, not UTF-8, not TOML
        raise SweepError(str(exc)) from None
    base: dict[str, Any] = {}
    groups: list[Group] = []
    allowed = sorted({*SETTINGS, *PARAMS, "policies", "grid", "zip"} - {"policy"})
    for key, value in data.items():
        if key == "grid":
            if not isinstance(value, dict):
                raise SweepError(f"{path}: grid: must be a table ([grid])")
            groups += [[axis] for axis in _axes(path, "grid", value)]
        elif key == "zip":
            if not isinstance(value, list) or not all(isinstance(t, dict) and t for t in value):
                raise SweepError(f"{path}: zip: must be tables of axes ([[zip]])")
            groups += [_zip_group(f"{path}: zip[{i}]", _axes(path, f"zip[{i}]", t))
                       for i, t in enumerate(value)]
        elif key == "policies":
            if not isinstance(value, list) or not value:
                raise SweepError(f"{path}: policies: must be a non-empty array of names")
            base["policy"] = tuple(_value("policy", v, f"{path}: policies") for v in value)
        elif key in SETTINGS or (key in PARAMS and key != "policy"):
            base[key] = _value(key, value, f"{path}: {key}")
        else:
            raise SweepError(f"{path}: {key}: unknown key (allowed: {', '.join(allowed)})")
    return base, groups


def _axes(path: Path, table: str, value: dict[str, Any]) -> Group:
    out: Group = []
    for name, values in value.items():
        if name not in PARAMS:
            raise SweepError(f"{path}: {table}.{name}: unknown parameter "
                             f"(known: {', '.join(PARAMS)})")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{path}: {table}.{name}: must be a non-empty array")
        out.append((name, [_value(name, v, f"{path}: {table}.{name}") for v in values]))
    return out


def build_sweep(base: dict[str, Any], grid: dict[str, list[Any]] | Sequence[Group]) -> Sweep:
    """The points of the grid (the product of its groups, in order; a dict: one group per
    axis) over the base values."""
    groups = [[(k, list(v))] for k, v in grid.items()] if isinstance(grid, dict) else \
        [list(g) for g in grid]
    values = DEFAULTS | base
    policy = [g for g in groups if g[0][0] == "policy"]  # the policies, not an axis
    policies = tuple(policy[0][0][1] if policy else values.pop("policy"))
    values.pop("policy", None)
    groups = [g for g in groups if g[0][0] != "policy"]
    for g in [g for g in groups if len(g[0][1]) == 1]:  # one value: a setting, not an axis
        values |= {name: vals[0] for name, vals in g}
        groups.remove(g)
    for key in ("agents", "trials"):
        if key not in values and not any(key == n for g in groups for n, _ in g):
            raise SweepError(f"--{key}: required (or give it in the sweep file"
                             + (", or --param agents=..." if key == "agents" else "") + ")")
    for p in policies:
        resolve_policy(p)
    if len(set(policies)) != len(policies):
        raise SweepError(f"policy: listed twice in {', '.join(policies)}")
    for g in groups:  # the first axis of a group labels its points: its values must differ
        name, vals = g[0]
        if len(set(vals)) != len(vals):
            raise SweepError(f"{name}: a value is listed twice in {[_show(x) for x in vals]}")
    axes = tuple(n for g in groups for n, _ in g)
    if len(set(axes)) != len(axes):
        raise SweepError(f"a parameter is swept twice in {', '.join(axes)}")
    points, labels = [], []
    combos = list(itertools.product(*(range(len(g[0][1])) for g in groups)))
    for i, combo in enumerate(combos):
        given = {n: vals[j] for g, j in zip(groups, combo, strict=True) for n, vals in g}
        label = ", ".join(f"{g[0][0]}={_show(g[0][1][j])}"
                          for g, j in zip(groups, combo, strict=True))
        prefix = f"point {i} ({label})" if groups else "stress"
        try:
            v = resolve(values | given)
        except ValueError as exc:
            raise SweepError(f"{prefix}: {exc}") from None
        cfg = StressConfig(
            agents=v["agents"], trials=v["trials"], schedule=v["schedule"], policies=policies,
            steps=v["steps"], seed=v["seed"], T=v.get("T"),
            **{k: v[k] for k in ("gamma", "alpha", "epsilon", "loss", "crashes", "down",
                                 "spacing", "send", "max_gap") if k in v},
            name=f"stress-s{v['seed']}-p{i}" if len(combos) > 1 else "",
        )
        check_point(cfg, prefix)
        points.append(cfg)
        labels.append(label)
    relative = tuple((k, str(v)) for k, v in values.items() if isinstance(v, Relative))
    zipped = tuple(tuple(n for n, _ in g) for g in groups if len(g) > 1)
    return Sweep(tuple(points), axes, Grid(axes, tuple(labels), zipped, relative))


def check_point(cfg: StressConfig, prefix: str) -> None:
    """Reject a point whose scenarios would be invalid (before any work is done)."""
    for key, low in (("agents", 1), ("trials", 1), ("steps", 1), ("seed", 0), ("crashes", 0),
                     ("down", 0)):
        if getattr(cfg, key) < low:
            raise SweepError(f"{prefix}: {key}: must be >= {low}, got {getattr(cfg, key)}")
    if cfg.crashes > cfg.agents:
        raise SweepError(f"{prefix}: crashes: at most N = {cfg.agents} agents, got "
                         f"{cfg.crashes}")
    if cfg.spacing <= 0.0:
        raise SweepError(f"{prefix}: spacing: must be > 0, got {cfg.spacing!r}")
    if not 2.0 <= cfg.alpha <= 4.0:  # trial scenarios have no [allow] table to override it
        raise SweepError(f"{prefix}: alpha: must lie in [2, 4] (path-loss exponents), got "
                         f"{cfg.alpha!r}")
    try:
        resolve_send(cfg.send)  # a send policy that cannot be imported fails here
        parse_kind(cfg.schedule)
        require_scenario_fits(cfg.agents)
        parse(tomllib.loads(to_toml(trial_scenario(replace(cfg, trials=1), 0))))
    except (ScenarioError, ValueError) as exc:
        raise SweepError(f"{prefix}: {exc}") from None


def _show(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)  # a Relative: "0.5/N", "3tc"


Given = str | Sequence[str] | Mapping[str, Sequence[Any]]


def _given(item: Given) -> tuple[str, Group]:
    """A group from the command line (``--param`` text, ``--zip`` texts) or the API (a
    mapping of names to values: one name an axis, several zipped), with its flag."""
    if isinstance(item, str):
        return "--param", [parse_param(item)]
    if isinstance(item, Mapping):
        flag = "--zip" if len(item) > 1 else "--param"
        group: Group = []
        for given, vals in item.items():
            name = ALIASES.get(given, given)
            if name not in PARAMS:
                raise SweepError(f"{flag} {name}: unknown parameter (known: {', '.join(PARAMS)})")
            if isinstance(vals, str) or not isinstance(vals, Sequence) or not vals:
                raise SweepError(f"{flag} {name}: give a non-empty list of values")
            group.append((name, [_value(name, v, f"{flag} {name}", cli=True) for v in vals]))
        return flag, _zip_group(flag, group)
    return "--zip", _zip_group("--zip", parse_zip(item))


def from_options(options: dict[str, Any], policies: str | Sequence[str] | None,
                 params: Sequence[Given], sweep_file: str | Path | None = None) -> Sweep:
    """The points of `swarm stress` (and ``rs.stress_trials``): the sweep file, then the
    options given (None: not given; text or values), then the ``--param`` and ``--zip``
    groups in order (a parameter is an option or an axis, not both; it replaces the file's
    value or axis, not a member of the file's zipped group)."""
    base, groups = load_sweep(Path(sweep_file)) if sweep_file else ({}, [])
    options = {k: _value(k, v, f"--{k}", cli=True) for k, v in options.items() if v is not None}
    if policies is not None:
        names = policies.split(",") if isinstance(policies, str) else list(policies)
        options["policy"] = tuple(p.strip() for p in names if p.strip())
        if not options["policy"]:
            raise SweepError("--policies: give at least one policy")
    given: set[str] = set()
    mine: list[Group] = []
    for item in params:
        flag, group = _given(item)
        for name, _ in group:
            if name in given:
                raise SweepError(f"{flag} {name}: given twice (list every value in one {flag})")
            if name in options:
                option = "--policies" if name == "policy" else f"--{name}"
                raise SweepError(f"{flag} {name}: also given as {option}; give one of them")
            given.add(name)
        mine.append(group)
    for name in {*given, *options}:
        for g in groups:
            if len(g) > 1 and any(n == name for n, _ in g):
                raise SweepError(f"{name}: the sweep file zips it with "
                                 f"{', '.join(n for n, _ in g if n != name)}; change the "
                                 "whole group in the file")
        groups = [g for g in groups if g[0][0] != name]
        base.pop(name, None)
    return build_sweep(base | options, groups + mine)
