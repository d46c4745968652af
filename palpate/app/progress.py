"""A progress bar for long library calls (their ``progress(stage, done, total)`` callback)."""

from __future__ import annotations

import sys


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
