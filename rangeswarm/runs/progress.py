"""A small progress display for long work, on stderr, redrawn in place on a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


class ProgressBar:
    """Call with (done, total[, note]); draws ``label [#####.....] done/total unit  note
    elapsed, eta``.

    On a terminal it redraws one line at most 10 times a second; elsewhere (logs, CI) it
    prints a line at every tenth of the work once it has run for a second. The eta is
    measured from the first call on (start-up before the first unit of work, e.g. the
    emulator's processes, is elapsed time, not a rate), so the first line shows none.
    ``enabled=False`` keeps it silent; ``clock`` is for tests.
    """

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True,
                 unit: str = "", clock: Callable[[], float] = time.monotonic) -> None:
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self.clock = clock
        self.start = clock()
        self.first: tuple[float, int] | None = None  # (time, done) of the first call
        self.last_draw = 0.0
        self.last_decile = -1

    def __call__(self, done: int, total: int, note: str = "") -> None:
        if not self.enabled or total <= 0:
            return
        now = self.clock()
        if self.first is None:
            self.first = (now, done)
        if self.tty:
            if done < total and now - self.last_draw < 0.1:
                return
            self.last_draw = now
            self.stream.write("\r" + self._line(done, total, now, note) + "\033[K")
            if done >= total:
                self.stream.write("\n")
        else:
            decile = 10 * done // total
            if decile == self.last_decile or (done < total and now - self.start < 1.0):
                return
            self.last_decile = decile
            self.stream.write(self._line(done, total, now, note) + "\n")
        self.stream.flush()

    def _line(self, done: int, total: int, now: float, note: str = "") -> str:
        width = 30
        filled = width * min(done, total) // total
        assert self.first is not None
        since, base = self.first
        eta = "eta   --" if done <= base or now <= since else \
            f"eta {(now - since) / (done - base) * (total - done):5.1f}s"
        unit = f" {self.unit}" if self.unit else ""
        return (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}{unit}"
                f"{'  ' + note if note else ''}  {now - self.start:5.1f}s elapsed, {eta}")
