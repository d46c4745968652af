"""The default survey's outputs against their pin (tests/data/default_survey_pin.json).

A change of the survey's behaviour on purpose regenerates the pin:
``python -m tests.pin_default_survey --update`` (from the repository root); the tolerances and
why they are what they are: ``tests/pin_default_survey.py``."""

from __future__ import annotations

import json

import pytest

from pin_default_survey import PIN, TOLERANCES, differences, run_default_survey


@pytest.mark.slow
def test_default_survey_matches_its_pin():
    pin = json.loads(PIN.read_text(encoding="utf-8"))
    diff = differences(pin, run_default_survey())
    assert not diff, ("the default survey's outputs moved (regenerate the pin with "
                      "`python -m tests.pin_default_survey --update` if on purpose):\n"
                      + "\n".join(diff[:40]))


def test_the_pin_detects_a_change_beyond_its_tolerance():
    """The comparison fails on a shift of 10x a tolerance and passes on a tenth of one."""
    pin = json.loads(PIN.read_text(encoding="utf-8"))
    assert pin["contacts"], "the pin holds contacts"
    assert differences(pin, pin) == []
    moved = json.loads(json.dumps(pin))
    moved["contacts"][0]["p_W"][2] += 10 * TOLERANCES["p_W"]
    assert any("p_W[2]" in d for d in differences(pin, moved))
    near = json.loads(json.dumps(pin))
    near["contacts"][0]["p_W"][2] += 0.1 * TOLERANCES["p_W"]
    near["metrics"]["surface.rmse_mm"] += 0.1 * TOLERANCES["mm"]
    assert differences(pin, near) == []
    moved["contacts"][1]["quality"] = "tainted" if pin["contacts"][1]["quality"] != "tainted" \
        else "ok"
    assert any("quality" in d for d in differences(pin, moved))
