"""A sweep's progress as it runs (:class:`SweepProgress`) and its printer: a tqdm bar on a
terminal (the finished cases' lines scroll above it), plain lines otherwise."""

from __future__ import annotations

import dataclasses

from tqdm import tqdm


RESULTS_CSV = "results.csv"
CASES_DIR = "cases"




@dataclasses.dataclass(frozen=True)
class SweepProgress:
    """Where a running sweep is: cases finished of those to run, surveys running on a worker
    and waiting for one, wall time since the start and the estimated time to the end."""

    to_run: int              # cases this run
    done: int                # finished (ok or error)
    failed: int
    running: int             # surveys executing on a worker now
    queued: int              # surveys not started yet
    elapsed_s: float
    eta_s: float | None      # None until a survey has finished
    workers: int             # workers in the cluster now

    def line(self) -> str:
        eta = "--" if self.eta_s is None else clock_text(self.eta_s)
        return (f"{self.done}/{self.to_run} cases done ({self.failed} failed); surveys: "
                f"{self.running} running, {self.queued} queued; {self.workers} worker"
                f"{'s' if self.workers != 1 else ''}; elapsed {clock_text(self.elapsed_s)}, "
                f"ETA {eta}")


def clock_text(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else \
        f"{s // 60}:{s % 60:02d}"


class ProgressPrinter:
    """Prints a sweep's progress to ``stream``: on a terminal one live tqdm bar of the cases
    done, with the surveys running and queued, the workers and the sweep's own ETA (from the
    surveys still to run, :class:`SweepProgress`) after it, the finished cases' lines written
    above it; otherwise plain lines (each finished case's, and the counts when they change, at
    most every ``every_s`` seconds)."""

    def __init__(self, stream, *, tty: bool | None = None, every_s: float = 30.0,
                 cases: bool = True):
        self.stream = stream
        self.tty = stream.isatty() if tty is None else bool(tty)
        self.every_s = every_s
        self.cases = cases
        self._bar = None
        self._shown = ""
        self._last_plain = (None, -1e9)

    def message(self, text: str) -> None:
        """A line of its own (a finished case, a note)."""
        if not self.cases and text.startswith("["):
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)      # above the bar, which is redrawn
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def status(self, p: SweepProgress) -> None:
        if self.tty:
            text = p.line()
            if text == self._shown:
                return
            self._shown = text
            eta = "--" if p.eta_s is None else clock_text(p.eta_s)
            # The bar's times are the sweep's (elapsed_s, eta_s), not tqdm's rate estimate:
            # cases finish in bursts, one survey's methods at once.
            form = ("{n_fmt}/{total_fmt} cases |{bar}| "
                    f"{p.failed} failed; surveys: {p.running} running, {p.queued} queued; "
                    f"{p.workers} worker{'s' if p.workers != 1 else ''}; elapsed "
                    f"{clock_text(p.elapsed_s)}, ETA {eta}")
            if self._bar is None:
                self._bar = tqdm(total=p.to_run, initial=p.done, file=self.stream,
                                 dynamic_ncols=True, bar_format=form)
                return
            self._bar.bar_format = form
            self._bar.total, self._bar.n = p.to_run, p.done
            self._bar.refresh()
            return
        text = p.line()
        counts = (p.done, p.running, p.queued, p.workers)
        last, t = self._last_plain
        first = last is None
        if first or p.done != last[0] or (counts != last and p.elapsed_s - t >= self.every_s):
            self.stream.write("progress: " + text + "\n")
            self.stream.flush()
            self._last_plain = (counts, p.elapsed_s)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._shown = ""
