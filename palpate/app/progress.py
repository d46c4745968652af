"""Progress bars for long library calls: :class:`ProgressBar` for a ``progress(stage, done,
total)`` callback, :class:`SurveyProgressBar` for the survey's ``progress(done, total, sim_t)``."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A progress bar on stderr: redrawn in place on a terminal, plain lines (every 10 %)
    otherwise."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        pct = int(100 * done / max(total, 1))
        if self.tty:
            bar = "#" * (pct // 4)
            end = "\n" if done >= total else ""
            self.stream.write(f"\r{stage:>16} [{bar:<25}] {done}/{total}{end}")
            self.stream.flush()
        elif (stage, pct // 10) != self.last and (pct % 10 == 0 or done >= total
                                                  or self.last is None
                                                  or self.last[0] != stage):
            self.last = (stage, pct // 10)
            self.stream.write(f"{stage}: {done}/{total} ({pct} %)\n")
            self.stream.flush()


class SurveyProgressBar:
    """A one-line text progress bar on stderr (probes done of total, simulated time)."""

    def __init__(self, enabled: bool = True, width: int = 30):
        self.enabled = bool(enabled) and sys.stderr.isatty()
        self.width = width
        self.t0 = time.perf_counter()
        self._last = ""

    def __call__(self, done: int, total: int, sim_t: float) -> None:
        if not self.enabled:
            return
        n = int(self.width * done / max(total, 1))
        wall = time.perf_counter() - self.t0
        line = (f"\r[{'#' * n}{'.' * (self.width - n)}] {done}/{total} probes  "
                f"sim {sim_t:6.1f} s  wall {wall:6.1f} s")
        if line != self._last:
            sys.stderr.write(line)
            sys.stderr.flush()
            self._last = line

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
