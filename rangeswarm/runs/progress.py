"""A small progress display for long work, on stderr, redrawn in place on a terminal, and
``Weighted``: the progress of work made of parts of unequal cost (a stress grid's batches).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import TextIO

EVERY = 5.0  # seconds: off a terminal, a line at least this often while work goes on


def eta(work: float, since: tuple[float, float], now: float) -> float | None:
    """Seconds left when the fraction ``work`` (0 to 1) of the whole is done at time ``now``,
    at the rate measured since ``since`` = (time, fraction done then); None before any
    work is measured."""
    t0, w0 = since
    if work <= w0 or now <= t0:
        return None
    return (now - t0) / (work - w0) * max(0.0, 1.0 - work)


class ProgressBar:
    """Call with (done, total[, note[, work]]); draws ``label [#####.....] done/total unit
    note  elapsed, eta``.

    ``work`` is the fraction of the whole done (0 to 1) when units differ in cost (the
    trials of a stress grid); the bar and the eta follow it (default: done / total). On a
    terminal it redraws one line at most 10 times a second; elsewhere (logs, CI) it prints
    a line at every tenth of the work, and at least every ``every`` seconds, once it has run
    for a second. The eta is measured from the first call on (start-up before the first unit
    of work, e.g. the emulator's processes, is elapsed time, not a rate), so the first line
    shows none. ``enabled=False`` keeps it silent; ``clock`` is for tests.
    """

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True,
                 unit: str = "", clock: Callable[[], float] = time.monotonic,
                 every: float = EVERY) -> None:
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self.clock = clock
        self.every = every
        self.start = clock()
        self.first: tuple[float, float] | None = None  # (time, work) of the first call
        self.last_draw = 0.0
        self.last_decile = -1

    def __call__(self, done: int, total: int, note: str = "",
                 work: float | None = None) -> None:
        if not self.enabled or total <= 0:
            return
        now = self.clock()
        work = 1.0 if done >= total else done / total if work is None \
            else min(max(work, 0.0), 1.0)
        if self.first is None:
            self.first = (now, work)
        if self.tty:
            if done < total and now - self.last_draw < 0.1:
                return
            self.last_draw = now
            self.stream.write("\r" + self._line(done, total, now, note, work) + "\033[K")
            if done >= total:
                self.stream.write("\n")
        else:
            decile = int(10 * work) if done < total else 10
            if done < total and (now - self.start < 1.0 or (
                    decile == self.last_decile and now - self.last_draw < self.every)):
                return
            if decile == self.last_decile == 10:
                return
            self.last_decile, self.last_draw = decile, now
            self.stream.write(self._line(done, total, now, note, work) + "\n")
        self.stream.flush()

    def _line(self, done: int, total: int, now: float, note: str, work: float) -> str:
        width = 30
        filled = int(width * work)
        assert self.first is not None
        left = eta(work, self.first, now)
        text = "eta   --" if left is None else f"eta {left:5.1f}s"
        unit = f" {self.unit}" if self.unit else ""
        return (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}{unit}"
                f"{'  ' + note if note else ''}  {now - self.start:5.1f}s elapsed, {text}")


class Weighted:
    """Progress of work cut into parts of ``sizes`` units (trials) with a cost per unit
    ``costs``: reports (units done, total units, note) and, to a ProgressBar, the fraction
    of the cost done. ``done_units`` and ``done_cost`` are done before the first part
    (a resumed run); ``total_units`` and ``total_cost`` include them."""

    def __init__(self, sizes: Sequence[int], costs: Sequence[float],
                 report: Callable[..., None] | None, done_units: int = 0,
                 done_cost: float = 0.0) -> None:
        self.sizes, self.costs, self.report = list(sizes), list(costs), report
        self.part = [0.0] * len(self.sizes)  # units done in each part
        self.units, self.cost = float(done_units), float(done_cost)
        self.total_units = done_units + sum(self.sizes)
        self.total_cost = done_cost + sum(s * c for s, c in zip(self.sizes, self.costs,
                                                                   strict=True))
        self.note = ""

    @property
    def work(self) -> float:
        """The fraction of the cost done (0 to 1)."""
        if self.units >= self.total_units or self.total_cost <= 0:
            return 1.0
        return min(self.cost / self.total_cost, 1.0)

    def advance(self, part: int, units: float, note: str | None = None) -> None:
        """``units`` of part ``part`` are done now (a count, not an increment)."""
        units = min(max(units, 0.0), self.sizes[part])
        delta, self.part[part] = units - self.part[part], units
        self.units += delta
        self.cost += delta * self.costs[part]
        self.refresh(note)

    def refresh(self, note: str | None = None) -> None:
        """Report again (a heartbeat while a long part runs: elapsed time moves on)."""
        if note is not None:
            self.note = note
        if self.report is None:
            return
        done = min(int(self.units + 1e-9), self.total_units)
        if isinstance(self.report, ProgressBar):
            self.report(done, self.total_units, self.note, self.work)
        else:
            self.report(done, self.total_units, self.note)
