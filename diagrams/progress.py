"""One progress line per finished step of long work (``sweep``, ``montecarlo``), on stderr.

    progress = Progress(16, "sweep")
    progress.step("run_0003")   # → "sweep 1/16 run_0003 done, 4.1 s elapsed, ~62 s left"
    progress.done()             # → "sweep: 16/16 done in 66 s"

The estimate of the rest is the mean time per finished step times the steps left (steps that
run in parallel finish in bursts, so it is rough early on). ``quiet=True`` prints nothing;
``write`` replaces the printing (it receives each line, without a newline).
"""

from __future__ import annotations

import sys
import time
from typing import Callable


def duration(seconds: float) -> str:
    """``4.1 s``, ``17 s``, ``3.2 min``: one or two significant digits, enough for an estimate."""
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min"


class Progress:
    """Counts ``total`` steps of ``label``; ``step(what)`` prints one line (module doc)."""

    def __init__(self, total: int, label: str, quiet: bool = False,
                 write: Callable[[str], None] | None = None, clock: Callable[[], float] = time.perf_counter):
        if isinstance(total, bool) or not isinstance(total, int) or total < 0:
            raise ValueError(f"Progress total {total!r}: must be a whole number >= 0")
        self.total, self.label, self.quiet = total, label, quiet
        self._write, self._clock = write, clock
        self.count = 0
        self.start = clock()

    def elapsed(self) -> float:
        return self._clock() - self.start

    def remaining(self) -> float:
        """Mean time per finished step × steps left (0 before the first and after the last)."""
        if self.count == 0:
            return 0.0
        return self.elapsed() / self.count * max(self.total - self.count, 0)

    def step(self, what: str, note: str = "") -> str:
        """One more step finished: ``LABEL i/total WHAT done[, NOTE], E elapsed, ~R left``."""
        self.count += 1
        line = (f"{self.label} {self.count}/{self.total} {what} done" + (f", {note}" if note else "")
                + f", {duration(self.elapsed())} elapsed, ~{duration(self.remaining())} left")
        self._emit(line)
        return line

    def done(self, note: str = "") -> str:
        """The closing line: ``LABEL: i/total done in E[, NOTE]``."""
        line = f"{self.label}: {self.count}/{self.total} done in {duration(self.elapsed())}" + (
            f", {note}" if note else "")
        self._emit(line)
        return line

    def _emit(self, line: str) -> None:
        if self.quiet:
            return
        if self._write is not None:
            self._write(line)
            return
        print(line, file=sys.stderr, flush=True)
