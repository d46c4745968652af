"""Follow-up probes (issue 33): the survey RMSE with the default follow-ups against the same grid
with ``--follow-up 0``, on reliefs narrower than the pad and on smooth tops, and an adaptive
survey against the 5x5 grid on local detail. Simulated station, truth from
:mod:`palpate.models.surfaces` (docs/surfaces.md), the default estimator, seed 0.

- Reliefs (``v_groove``, ``step``, ``ripple``, ``corner_step``'s edges): target RMSE(0) /
  RMSE(default) >= 2 with at most 40 % more probes.
- Tops (``tilted_plane``, ``convex_peak``, ``sphere_cap``): never worse, RMSE(default) <=
  1.05 RMSE(0).
- Adaptive (``corner_step``, ``step``): an adaptive survey with 60 % of the 5x5 grid's probes
  (budget 15, no follow-ups) reaches the 5x5 grid's RMSE (target ratio <= 1).
- Every survey: the largest pad force <= 3 N.

Each pair of surveys is two whole runs (the grid's probes of both are the same, bit for bit:
the follow-ups begin after them). Quick: 3x3 grids of ``step`` and ``tilted_plane`` only (four
surveys, a few minutes on a loaded 2-core machine). Run: ``python -m bench --only follow_up
[--quick]`` or ``python bench/bench_follow_up.py [--quick]``.
"""

from __future__ import annotations

import sys

RELIEFS = ("v_groove", "step", "ripple", "corner_step")
TOPS = ("tilted_plane", "convex_peak", "sphere_cap")
ADAPTIVE = ("corner_step", "step")
QUICK = (("step", "relief"), ("tilted_plane", "top"))


def survey(name: str, *, grid: int | None = None, follow_up: int = -1,
           adaptive_budget: int | None = None, seed: int = 0) -> dict:
    """One simulated survey's metrics (report/metrics.json's dict, without writing files)."""
    from palpate.app.survey_metrics import survey_metrics
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    scenario = Scenario()
    scenario.surface.name = name
    scenario.seed = seed
    scenario.survey.follow_up = follow_up
    if grid is not None:
        scenario.survey.lines = scenario.survey.points = grid
    if adaptive_budget is not None:
        scenario.survey.adaptive.enabled = True
        scenario.survey.adaptive.budget = adaptive_budget
    result = run_survey(scenario)
    metrics, _ = survey_metrics(result, scenario, method=DEFAULT_METHOD)
    return metrics


def _probes(m: dict) -> int:
    return int(m["probes"]["contacts"] + m["probes"]["misses"])


def compare(name: str, kind: str, grid: int) -> list[dict]:
    """Rows of one surface: the grid with --follow-up 0 against the default follow-ups."""
    off = survey(name, grid=grid, follow_up=0)
    on = survey(name, grid=grid)
    r_off, r_on = off["surface"]["rmse_mm"], on["surface"]["rmse_mm"]
    ratio = r_off / max(r_on, 1e-9)
    extra = _probes(on) / max(_probes(off), 1) - 1.0
    fu = on.get("follow_up") or {}
    tag = f"{name} {grid}x{grid}"
    note = (f"RMSE {r_off:.3f} -> {r_on:.3f} mm; probes {_probes(off)} -> {_probes(on)}; "
            f"follow-ups planned {fu.get('planned', 0)}, run {fu.get('run', 0)}, dropped "
            f"{fu.get('dropped', 0)}")
    rows = [{"name": f"follow_up {tag}: RMSE(0) / RMSE(default)", "value": ratio, "unit": "x",
             "target": ">= 2" if kind == "relief" else ">= 0.952 (never 5 % worse)",
             "passed": bool(ratio >= 2.0 if kind == "relief" else ratio >= 1 / 1.05),
             "note": note},
            {"name": f"follow_up {tag}: extra probes", "value": 100.0 * extra, "unit": "%",
             "target": "<= 40", "passed": bool(extra <= 0.40 + 1e-9)}]
    force = max(off["max_contact_force_N"], on["max_contact_force_N"])
    rows.append({"name": f"follow_up {tag}: max pad force", "value": force, "unit": "N",
                 "target": "<= 3", "passed": bool(force <= 3.0)})
    return rows


def adaptive_rows(name: str) -> list[dict]:
    """Adaptive with 60 % of the 5x5 grid's probes against the 5x5 grid (no follow-ups)."""
    grid = survey(name, grid=5, follow_up=0)
    adapt = survey(name, follow_up=0, adaptive_budget=15)
    ratio = adapt["surface"]["rmse_mm"] / max(grid["surface"]["rmse_mm"], 1e-9)
    return [{"name": f"follow_up adaptive {name}: RMSE(15 adaptive) / RMSE(5x5)", "value": ratio,
             "unit": "x", "target": "<= 1", "passed": bool(ratio <= 1.0),
             "note": f"{_probes(adapt)} adaptive probes, RMSE {adapt['surface']['rmse_mm']:.3f} "
                     f"mm; 5x5 {grid['surface']['rmse_mm']:.3f} mm; max force "
                     f"{max(adapt['max_contact_force_N'], grid['max_contact_force_N']):.2f} N"}]


def run(quick: bool) -> list[dict]:
    rows = []
    if quick:
        for name, kind in QUICK:
            rows += compare(name, kind, 3)
        return rows
    for name in RELIEFS:
        rows += compare(name, "relief", 5)
    for name in TOPS:
        rows += compare(name, "top", 5)
    for name in ADAPTIVE:
        rows += adaptive_rows(name)
    return rows


if __name__ == "__main__":
    for row in run("--quick" in sys.argv[1:]):
        print(f"{row['name']}: {row['value']:.3f} {row['unit']} (target {row.get('target')}, "
              f"{'ok' if row.get('passed') else 'MISSED'}) {row.get('note', '')}")
