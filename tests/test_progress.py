"""The progress bars of palpate/app/progress.py (tqdm on a terminal, plain lines or nothing
otherwise)."""

from __future__ import annotations

import io

from palpate.app.progress import ProgressBar, SurveyProgressBar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_survey_bar_shows_probes_and_simulated_time_on_a_terminal_only():
    tty = Terminal()
    bar = SurveyProgressBar(stream=tty)
    for done in range(5):
        bar(done, 4, 0.5 * done)
    bar.close()
    text = tty.getvalue()
    last = text.rstrip("\n").split("\r")[-1]
    assert last.startswith("100%") and "4/4" in last and "sim    2.0 s" in last
    assert text.endswith("\n") and text.count("\n") == 1
    log = io.StringIO()
    bar = SurveyProgressBar(stream=log)
    bar(1, 4, 0.5)
    bar.close()
    assert log.getvalue() == ""                # no carriage returns in a log


def test_stage_bar_draws_per_stage_on_a_terminal_and_prints_tenths_otherwise():
    tty = Terminal()
    bar = ProgressBar(tty)
    for stage, total in (("features", 10), ("fit", 3)):
        for done in range(total + 1):
            bar(stage, done, total)
    lines = [x.split("\r")[-1] for x in tty.getvalue().split("\n") if x]
    assert len(lines) == 2 and lines[0].startswith("features: 100%") and "10/10" in lines[0]
    assert lines[1].startswith("fit: 100%") and "3/3" in lines[1]
    log = io.StringIO()
    bar = ProgressBar(log)
    for done in range(21):
        bar("features", done, 20)
    assert log.getvalue().splitlines() == [f"features: {2 * k}/20 ({10 * k} %)"
                                           for k in range(11)]
