"""The README's Measured table agrees with bench/results.json, and the RMSE ratio has one floor
(issue 29: metrics.json said 7.37 with a 0.05 mm floor in the code, the README 2.52 with
0.15 mm). Machine-independent rows only: accuracy, not timings."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from palpate.app.survey_metrics import RMSE_FLOOR_MM

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
RESULTS = {r["name"]: r["value"] for r in
           json.loads((ROOT / "bench" / "results.json").read_text())["rows"]}

SURFACES = {"tilted plane": "tilted_plane", "sphere cap": "sphere_cap", "cylinder": "cylinder",
            "convex peak": "convex_peak", "curved ramp": "curved_ramp", "bumps": "many_bumps",
            "waves": "waves", "concave dip": "concave_dip"}


def row(starts: str) -> str:
    """The README table row whose first cell starts with ``starts``."""
    (line,) = [ln for ln in README.splitlines() if ln.startswith("| " + starts)]
    return line


def agrees(quoted: str, value: float) -> bool:
    """A figure as quoted (its digits) is the value rounded to them."""
    decimals = len(quoted.split(".")[1]) if "." in quoted else 0
    return abs(float(quoted) - value) <= 0.5 * 10 ** -decimals + 1e-12


def test_ratio_floor_is_the_one_constant():
    text = row("5x5 survey, GP on the recorded contacts")
    (floor,) = re.findall(r"floored ([0-9.]+) mm", text)
    assert float(floor) == RMSE_FLOOR_MM
    # bench/results.json's ratios are RMSE / max(reference, the floor): never above RMSE/floor.
    for name in SURFACES.values():
        ratio = RESULTS[f"survey 5x5 {name}: RMSE / RMSE(true contacts)"]
        rmse = RESULTS[f"survey 5x5 {name}: surface RMSE"]
        assert ratio <= rmse / RMSE_FLOOR_MM * (1 + 1e-9), name


@pytest.mark.parametrize("label,name", SURFACES.items())
def test_readme_ratio_per_surface(label, name):
    text = row("5x5 survey, GP on the recorded contacts").split("|")[2]
    (quoted,) = re.findall(rf"([0-9.]+) \({label}\)", text)
    assert agrees(quoted, RESULTS[f"survey 5x5 {name}: RMSE / RMSE(true contacts)"]), quoted


def test_readme_normal_errors():
    text = row("5x5 survey: normal error median / max, all 200 contacts").split("|")[2]
    median, mx = re.match(r"\s*([0-9.]+) / ([0-9.]+) deg", text).groups()
    assert agrees(median, RESULTS["survey 5x5 all: normal error median"])
    assert agrees(mx, RESULTS["survey 5x5 all: normal error max"])
    for label, name in SURFACES.items():
        got = re.findall(rf"{label} \(([0-9.]+)\)", text)
        if got:
            assert agrees(got[0], RESULTS[f"survey 5x5 {name}: normal error median"]), label
    lo, hi = re.search(r"cylinder \(([0-9.]+)-([0-9.]+)\)", text).groups()
    meets = [RESULTS[f"survey 5x5 {n}: normal error median"]
             for n in ("curved_ramp", "tilted_plane", "sphere_cap", "cylinder")]
    assert agrees(lo, min(meets)) and agrees(hi, max(meets))


def test_readme_max_force():
    text = row("5x5 survey: max contact force").split("|")[2]
    force, low = re.findall(r"([0-9.]+) N", text)
    assert agrees(force, RESULTS["survey 5x5 all: max contact force"])
    assert agrees(low, RESULTS["survey 5x5 convex_peak, prediction 5 mm low: max contact force"])
