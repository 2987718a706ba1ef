"""The value rules of a scenario, shared by the TOML loader and scenarios built in Python.

Each check returns the value in its canonical type (``float``, ``int``) or raises
ScenarioError naming the key. ``within(prefix)`` puts the place of a nested table in front
of the key (``agents[2].`` + ``range: must be > 0``), so a scenario built in Python and
one read from TOML fail with the same words.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class ScenarioError(ValueError):
    """An invalid scenario; the message names the offending key."""


def number(value: Any, key: str) -> float:
    """A finite real number (bool is not a number here)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ScenarioError(f"{key}: must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    return x


MAX_INT = 2**62  # larger step numbers, periods, seeds overflow the int64 arithmetic


def integer(value: Any, key: str, minimum: int | None = None) -> int:
    """An integer (Python or numpy; not bool), at least ``minimum`` if given, at most
    MAX_INT."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ScenarioError(f"{key}: must be an integer, got {type(value).__name__} {value!r}")
    n = int(value)
    if minimum is not None and n < minimum:
        raise ScenarioError(f"{key}: must be >= {minimum}, got {n}")
    if n > MAX_INT:
        raise ScenarioError(f"{key}: must be <= 2**62, got {n}")
    return n


def positive(value: Any, key: str) -> float:
    x = number(value, key)
    if x <= 0.0:
        raise ScenarioError(f"{key}: must be > 0, got {x!r}")
    return x


def boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{key}: must be true or false, got {value!r}")
    return value


def string(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{key}: must be a string, got {type(value).__name__} {value!r}")
    return value


@contextmanager
def within(prefix: str) -> Iterator[None]:
    """Re-raise a ScenarioError of a nested value with ``prefix.`` before its key."""
    try:
        yield
    except ScenarioError as exc:
        raise ScenarioError(f"{prefix}.{exc}") from None
