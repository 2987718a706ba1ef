"""What the commands of ``swarm`` share: the one-line error and the argument types."""

from __future__ import annotations

import argparse

from rangeswarm.model.checks import MAX_INT
from rangeswarm.model.policies import BUILTIN as POLICIES

POLICY_HELP = f"{', '.join(POLICIES)} or package.module:function"  # the registry's names


class CommandError(Exception):
    """A user-facing failure of a command: printed as one line, exit status 2."""


def positive_int(text: str) -> int:
    return bounded_int(text, 1)


def seed_int(text: str) -> int:
    return bounded_int(text, 0)


def bounded_int(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
    if value > MAX_INT:
        raise argparse.ArgumentTypeError(f"must be <= 2**62, got {value}")
    return value
