"""A small progress display for long work, on stderr, redrawn in place on a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """Call with (done, total); draws ``label [#####.....] done/total  eta``.

    On a terminal it redraws one line at most 10 times a second; elsewhere (logs, CI) it
    prints a line at every tenth of the work once it has
    run for a second. ``enabled=False`` keeps it silent.
    """

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self.start = time.monotonic()
        self.last_draw = 0.0
        self.last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.monotonic()
        if self.tty:
            if done < total and now - self.last_draw < 0.1:
                return
            self.last_draw = now
            self.stream.write("\r" + self._line(done, total, now))
            if done >= total:
                self.stream.write("\n")
        else:
            decile = 10 * done // total
            if decile == self.last_decile or (done < total and now - self.start < 1.0):
                return
            self.last_decile = decile
            self.stream.write(self._line(done, total, now) + "\n")
        self.stream.flush()

    def _line(self, done: int, total: int, now: float) -> str:
        width = 30
        filled = width * done // total
        elapsed = now - self.start
        eta = elapsed / done * (total - done) if done else 0.0
        return (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}"
                f"  {elapsed:5.1f}s elapsed, eta {eta:5.1f}s")
