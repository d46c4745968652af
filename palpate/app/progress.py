"""Progress bars for long library calls, drawn by tqdm on a terminal: :class:`ProgressBar` for a
``progress(stage, done, total)`` callback, :class:`SurveyProgressBar` for the survey's
``progress(done, total, sim_t)``. Off a terminal (a log file, CI) ProgressBar prints plain lines
every 10 % and SurveyProgressBar nothing: no carriage returns in a log."""

from __future__ import annotations

import sys

from tqdm import tqdm


class ProgressBar:
    """A progress bar on stderr: a tqdm bar per stage on a terminal (done/total, rate, elapsed
    and time left), plain lines (every 10 %) otherwise."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = None
        self._bar = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.tty:
            bar = self._bar
            if bar is None or bar.desc != stage or bar.total != total:
                self.close()
                bar = self._bar = tqdm(total=total, desc=stage, file=self.stream, leave=True,
                                       dynamic_ncols=True)
            bar.update(done - bar.n)
            if done >= total:
                self.close()
            return
        pct = int(100 * done / max(total, 1))
        if (stage, pct // 10) != self.last and (pct % 10 == 0 or done >= total
                                                or self.last is None
                                                or self.last[0] != stage):
            self.last = (stage, pct // 10)
            self.stream.write(f"{stage}: {done}/{total} ({pct} %)\n")
            self.stream.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class SurveyProgressBar:
    """The survey's bar on stderr (a terminal only): probes done of total, the simulated time,
    the wall time and tqdm's estimate of the time left."""

    def __init__(self, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = bool(enabled) and bool(getattr(self.stream, "isatty", lambda: False)())
        self._bar = None

    def __call__(self, done: int, total: int, sim_t: float) -> None:
        if not self.enabled:
            return
        bar = self._bar
        if bar is None:
            bar = self._bar = tqdm(total=total, unit="probe", file=self.stream, leave=True,
                                   dynamic_ncols=True)
        bar.total, bar.n = total, done
        bar.set_postfix_str(f"sim {sim_t:6.1f} s")      # redraws (tqdm keeps the time)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
