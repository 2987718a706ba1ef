"""Parameter grids of `swarm stress` (docs/stress.md, "Sweeps"): ``--param NAME=V1,V2`` and
sweep TOML files, decoded and validated once, here, into the points of a stress run.

Every point is checked before any work: its first trial's scenario goes through the
scenario file validator (``scenario.parse`` of its TOML), so a grid point that makes an
invalid scenario (``T >= 1/N``, alpha outside [2, 4], loss outside [0, 1)) is a one-line
error naming the point.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rangeswarm.model.policies import COMPARED, resolve
from rangeswarm.spec.limits import require_scenario_fits
from rangeswarm.spec.scenario import ScenarioError, parse, read_toml, to_toml
from rangeswarm.study.generate import parse_kind
from rangeswarm.study.stress import StressConfig, trial_scenario

# name -> type of the values; "policy" is the list of policies every point runs
PARAMS: dict[str, type] = {
    "agents": int, "steps": int, "schedule": str, "T": float, "gamma": float,
    "alpha": float, "epsilon": float, "loss": float, "crashes": int, "down": int,
    "spacing": float, "policy": str,
}
SETTINGS: dict[str, type] = {"trials": int, "seed": int}  # one value per run, not an axis
DEFAULTS: dict[str, Any] = {"schedule": "random:1-5", "steps": 300, "seed": 0,
                            "policy": COMPARED}


class SweepError(ValueError):
    """A bad grid, sweep file or point: the message names the parameter or the point."""


@dataclass(frozen=True)
class Sweep:
    points: tuple[StressConfig, ...]
    axes: tuple[str, ...]  # swept parameter names, in grid order (policy excluded)


def _value(name: str, text: Any, where: str, cli: bool = False) -> Any:
    """One value of parameter ``name`` from CLI text (``cli``) or TOML (typed)."""
    kind = PARAMS.get(name) or SETTINGS[name]
    if cli and kind is not str:
        try:
            text = int(text) if kind is int else float(text)
        except ValueError:
            word = "integers" if kind is int else "numbers"
            raise SweepError(f"{where}: {name} takes {word}, got {text!r}") from None
    if kind is float and isinstance(text, int) and not isinstance(text, bool):
        text = float(text)
    if not isinstance(text, kind) or isinstance(text, bool):
        raise SweepError(f"{where}: {name} must be {kind.__name__}, got "
                         f"{type(text).__name__} {text!r}")
    if isinstance(text, float) and not math.isfinite(text):
        raise SweepError(f"{where}: {name} must be finite, got {text!r}")
    return text


def parse_param(text: str) -> tuple[str, list[Any]]:
    """``"gamma=0.5,1,2"`` -> ("gamma", [0.5, 1.0, 2.0])."""
    name, eq, values = text.partition("=")
    name = name.strip()
    if not eq or not values.strip():
        raise SweepError(f"--param {text!r}: expected NAME=V1,V2,...")
    if name not in PARAMS:
        raise SweepError(f"--param {name}: unknown parameter (known: {', '.join(PARAMS)})")
    return name, [_value(name, v.strip(), f"--param {name}", cli=True) for v in values.split(",")]


def load_sweep(path: Path) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """A sweep file: top-level settings and base values, ``[grid]`` axes (lists)."""
    if not path.is_file():
        raise SweepError(f"{path}: no such sweep file")
    try:
        data = read_toml(path)
    except ScenarioError as exc:  # not readable, not UTF-8, not TOML
        raise SweepError(str(exc)) from None
    base: dict[str, Any] = {}
    grid: dict[str, list[Any]] = {}
    allowed = sorted({*SETTINGS, *PARAMS, "policies", "grid"} - {"policy"})
    for key, value in data.items():
        if key == "grid":
            if not isinstance(value, dict):
                raise SweepError(f"{path}: grid: must be a table ([grid])")
            for name, values in value.items():
                if name not in PARAMS:
                    raise SweepError(f"{path}: grid.{name}: unknown parameter "
                                     f"(known: {', '.join(PARAMS)})")
                if not isinstance(values, list) or not values:
                    raise SweepError(f"{path}: grid.{name}: must be a non-empty array")
                grid[name] = [_value(name, v, f"{path}: grid.{name}") for v in values]
        elif key == "policies":
            if not isinstance(value, list) or not value:
                raise SweepError(f"{path}: policies: must be a non-empty array of names")
            base["policy"] = tuple(_value("policy", v, f"{path}: policies") for v in value)
        elif key in SETTINGS or (key in PARAMS and key != "policy"):
            base[key] = _value(key, value, f"{path}: {key}")
        else:
            raise SweepError(f"{path}: {key}: unknown key (allowed: {', '.join(allowed)})")
    return base, grid


def build_sweep(base: dict[str, Any], grid: dict[str, list[Any]]) -> Sweep:
    """The points of the grid (the product of its axes, in order) over the base values."""
    values, grid = DEFAULTS | base, dict(grid)
    for key in ("agents", "trials"):
        if key not in values and key not in grid:
            raise SweepError(f"--{key}: required (or give it in the sweep file"
                             + (", or --param agents=..." if key == "agents" else "") + ")")
    policies = tuple(grid.pop("policy", values.pop("policy")))
    for p in policies:
        resolve(p)
    if len(set(policies)) != len(policies):
        raise SweepError(f"policy: listed twice in {', '.join(policies)}")
    axes = tuple(grid)
    for name, vals in grid.items():
        if len(set(vals)) != len(vals):
            raise SweepError(f"{name}: a value is listed twice in {vals}")
    points = []
    combos = list(itertools.product(*grid.values()))
    for i, combo in enumerate(combos):
        v = values | dict(zip(axes, combo, strict=True))
        where = ", ".join(f"{a}={_show(x)}" for a, x in zip(axes, combo, strict=True))
        prefix = f"point {i} ({where})" if axes else "stress"
        cfg = StressConfig(
            agents=v["agents"], trials=v["trials"], schedule=v["schedule"], policies=policies,
            steps=v["steps"], seed=v["seed"], T=v.get("T"),
            **{k: v[k] for k in ("gamma", "alpha", "epsilon", "loss", "crashes", "down",
                                 "spacing") if k in v},
            name=f"stress-s{v['seed']}-p{i}" if len(combos) > 1 else "",
        )
        check_point(cfg, prefix)
        points.append(cfg)
    return Sweep(tuple(points), axes)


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
        parse_kind(cfg.schedule)
        require_scenario_fits(cfg.agents)
        parse(tomllib.loads(to_toml(trial_scenario(replace(cfg, trials=1), 0))))
    except (ScenarioError, ValueError) as exc:
        raise SweepError(f"{prefix}: {exc}") from None


def _show(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def from_options(options: dict[str, Any], policies: str | None, params: list[str],
                 sweep_file: str | None = None) -> Sweep:
    """The points of `swarm stress`: the sweep file, then the options given (None: not
    given), then the ``--param`` axes (a parameter is an option or an axis, not both)."""
    base, grid = load_sweep(Path(sweep_file)) if sweep_file else ({}, {})
    options = {k: v for k, v in options.items() if v is not None}
    if policies is not None:
        options["policy"] = tuple(p.strip() for p in policies.split(",") if p.strip())
        if not options["policy"]:
            raise SweepError("--policies: give at least one policy")
    base |= options
    given: set[str] = set()
    for text in params:
        name, values = parse_param(text)
        if name in given:
            raise SweepError(f"--param {name}: given twice (list every value in one --param)")
        if name in options:
            flag = "--policies" if name == "policy" else f"--{name}"
            raise SweepError(f"--param {name}: also given as {flag}; give one of them")
        given.add(name)
        base.pop(name, None)
        grid[name] = values
    return build_sweep(base, grid)
