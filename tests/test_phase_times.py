"""Where a probe cycle's time goes (issue 37): survey_metrics.phase_times on a known phase log."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.app.survey_metrics import phase_times
from palpate.systems.probe_state import Phase


def test_each_cycle_sums_the_time_each_phase_held():
    # two cycles between contacts at 1.0, 3.0 and 4.5 s, a phase sample every 0.25 s
    dt = 0.25
    t = np.arange(0.0, 5.0 + dt / 2, dt)
    phases = []
    for ti in t:
        c = (ti - 1.0) % 2.0 if ti < 3.0 else (ti - 3.0)
        name = ("RETRACT" if c < 0.5 else "MOVE" if c < 1.25 else "DESCEND" if c < 1.5 else
                "DWELL")
        phases.append(Phase(name).code)
    out = phase_times(t, np.array(phases, float), [1.0, 3.0, 4.5])
    # cycle 1 [1, 3): RETRACT 0.5, MOVE 0.75, DESCEND 0.25, DWELL 0.5;
    # cycle 2 [3, 4.5): RETRACT 0.5, MOVE 0.75, DESCEND 0.25
    assert out["RETRACT"] == {"median": pytest.approx(0.5), "max": pytest.approx(0.5)}
    assert out["MOVE"]["median"] == pytest.approx(0.75)
    assert out["DESCEND"]["max"] == pytest.approx(0.25)
    assert out["DWELL"] == {"median": pytest.approx(0.25), "max": pytest.approx(0.5)}
    total = sum(v["median"] for v in out.values())
    assert "PRESS" not in out and total == pytest.approx(1.75)
