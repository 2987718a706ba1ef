"""Sizes refused before anything is allocated: a run whose trace cannot fit in memory fails
at the edge with its size in one line, not with an allocation error deep in numpy."""

from __future__ import annotations

import os


class TooLarge(ValueError):
    """A run or a generated scenario that needs more memory than this machine has."""


def trace_bytes(agents: int, steps: int) -> int:
    """Bytes of one run's dense trace (rangeswarm.runs.trace.Trace), K steps and N agents:
    positions and controls (32 N), ranges, energy, lost, dropped (32 N), sent and up (2 N)
    per step, and the (K, N, N) bool ``delivered``."""
    return steps * (66 * agents + agents * agents) + 16 * agents


GENERATE_BYTES = 40  # per agent pair: the distance matrices of a random scenario


def require_scenario_fits(agents: int) -> None:
    """Refuse a random scenario of ``agents`` agents that cannot be generated in memory."""
    require_memory(GENERATE_BYTES * agents ** 2, f"a random scenario of {agents} agents")


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable on Linux, else the
    physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 1 << 34


def gib(nbytes: int) -> str:
    return f"{nbytes / (1 << 30):.3g} GiB"


def require_memory(nbytes: int, what: str) -> None:
    """Raise TooLarge unless ``nbytes`` fit in half the available memory."""
    budget = available_memory() // 2
    if nbytes > budget:
        raise TooLarge(f"{what} needs about {gib(nbytes)}, more than this machine can give "
                       f"({gib(budget)}, half its available memory)")


def require_trace_fits(agents: int, steps: int, what: str = "the run") -> None:
    """Refuse a run whose trace (K steps, N agents) cannot fit in memory."""
    require_memory(trace_bytes(agents, steps),
                   f"{what} ({steps} steps of {agents} agents): its trace")
