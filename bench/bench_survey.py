"""Benchmark of the whole simulated survey (issue 5 targets).

For each benchmark surface, a full survey (5x5; ``quick``: 3x3 of the default surface), run as
a sweep (``palpate.app.sweep.run``: one case per surface, in this process) against the simulated
station, then the report's metrics:
normal error against the truth normal at the true contact [deg], the largest contact force on
the pad [N], the surface RMSE against the same estimator given the survey's *true* contacts
(ratio), and simulated over wall time.

Targets: median normal error <= 1.5 deg and max <= 4 deg across the surfaces; force <= 3 N;
RMSE ratio <= 1.5; a 5x5 survey >= 5x faster than real time.  Issue 15: the median probe cycle
(arm time between two recorded contacts) <= 1.5 s with the force <= 3 N and the normal error and
surface RMSE within 10 % of the figures before it (``BEFORE``, main at d6df4a2 on the same
machine); the simulation >= 8x real time as simulated time over the run's process CPU time (the
load-robust figure: the machine is shared); and a survey whose prediction is 5 mm below the real
surface still under 3 N.  Run: ``python -m bench --only survey`` (minutes: one survey per
surface).
"""

from __future__ import annotations

import numpy as np

SURFACES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp", "tilted_plane",
            "sphere_cap", "cylinder")


def _sweep(names, grid: int, seed: int = 0) -> list[dict]:
    """The surveys through the sweep library (palpate.app.sweep.run): one case per surface, default
    scenario and estimator, run one by one in this process (the real-time factors stay those of
    a lone survey); the report's metrics of each, in order."""
    import tempfile

    from palpate.app.sweep.run import run_sweep
    from palpate.app.sweep.spec import SurfaceSpec, SweepSpec, validate_spec
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    spec = validate_spec(SweepSpec(surfaces=[SurfaceSpec(name=n) for n in names],
                                   grids=[f"{grid}x{grid}"], seeds=[seed],
                                   methods=[DEFAULT_METHOD]))
    with tempfile.TemporaryDirectory(prefix="bench-survey-") as out:
        summary = run_sweep(spec, out, workers=0)
    bad = [r for r in summary.records if r["status"] != "ok"]
    if bad:
        raise RuntimeError(f"survey {bad[0]['row']['surface']}: {bad[0]['error']}")
    return [r["metrics"] for r in summary.records]


BEFORE = {
    # 5x5, seed 0, before issue 15 (main d6df4a2, 2026-12-14 22:05, load 8-16 on 2 cores):
    # (normal error median, max [deg], max force [N], surface RMSE [mm], median cycle [s]).
    "convex_peak": (2.026, 3.611, 2.626, 0.3785, 3.37),
    "concave_dip": (4.449, 9.843, 2.567, 3.478, 3.46),
    "waves": (9.599, 15.67, 2.666, 1.586, 3.28),
    "many_bumps": (4.173, 10.11, 2.562, 0.8712, 3.19),
    "curved_ramp": (0.8907, 1.353, 2.483, 0.4242, 2.98),
    "tilted_plane": (0.5073, 0.9239, 2.516, 0.1717, 3.00),
    "sphere_cap": (0.2439, 1.432, 2.568, 0.2041, 3.05),
    "cylinder": (0.4357, 1.839, 2.533, 0.2521, 3.13),
}


def _within(now: float, before: float, rel: float = 0.10, floor: float = 0.0) -> bool:
    """Within ``rel`` of the figure before or better (lower), with an absolute floor."""
    return bool(now <= before * (1.0 + rel) + floor)


def _one(name: str, grid: int, seed: int = 0, overrides: dict | None = None) -> dict:
    from palpate.app.survey_metrics import survey_metrics
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    scenario = Scenario()
    scenario.surface.name = name
    scenario.survey.lines = scenario.survey.points = grid
    scenario.seed = seed
    result = run_survey(scenario, controller_overrides=overrides)
    metrics, _ = survey_metrics(result, scenario, method=DEFAULT_METHOD)
    return metrics


def run(quick: bool) -> list[dict]:
    from palpate.models.surfaces import SURFACES as KNOWN

    names = ("convex_peak",) if quick else tuple(s for s in SURFACES if s in KNOWN)
    grid = 3 if quick else 5
    rows, errors, forces, ratios, rtfs, misses = [], [], [], [], [], 0
    for name, m in zip(names, _sweep(names, grid)):
        per = m["contacts"]["normal_error_deg"].get("per_contact", [])
        errors += per
        ne = m["contacts"]["normal_error_deg"]
        forces.append(m["max_contact_force_N"])
        ratios.append(m["surface_rmse_ratio_to_true_contacts"])
        rtfs.append(m["real_time_factor"])
        misses += m["probes"]["misses"]
        tag = f"survey {grid}x{grid} {name}"
        pt = m["probe_timing"]
        before = BEFORE.get(name) if grid == 5 else None
        rows += [
            {"name": f"{tag}: median probe cycle", "value": pt["cycle_s"]["median"], "unit": "s",
             "target": "<= 1.5", "passed": bool(pt["cycle_s"]["median"] <= 1.5),
             "note": f"max {pt['cycle_s']['max']:.2f} s; settle median "
                     f"{pt['settle_s']['median']:.2f} s; approaches {pt['approach']}"},
            {"name": f"{tag}: contact detector latency median / max",
             "value": pt["detector_latency_s"]["median"], "unit": "s",
             "note": f"max {pt['detector_latency_s']['max']:.3f} s (true touch > 0.02 N to "
                     "detection)"},
            {"name": f"{tag}: real-time factor (CPU)", "value": m["real_time_factor_cpu"],
             "unit": "x", "target": ">= 8", "passed": bool(m["real_time_factor_cpu"] >= 8.0),
             "note": f"sim {m['sim_time_s']:.1f} s over {m['cpu_time_s']:.1f} s CPU"},
        ]
        if before is not None:
            ne_b, _, _, rmse_b, _ = before
            rows += [
                {"name": f"{tag}: normal error median vs before", "value": ne["median"],
                 "unit": "deg", "target": f"<= {1.1 * ne_b:.3f} (before {ne_b:.3f})",
                 "passed": _within(ne["median"], ne_b)},
                {"name": f"{tag}: surface RMSE vs before", "value": m["surface"]["rmse_mm"],
                 "unit": "mm", "target": f"<= {1.1 * rmse_b:.3f} (before {rmse_b:.3f})",
                 "passed": _within(m["surface"]["rmse_mm"], rmse_b)},
            ]
        rows += [
            {"name": f"{tag}: normal error median", "value": ne["median"], "unit": "deg",
             "target": "<= 1.5", "passed": bool(ne["median"] <= 1.5)},
            {"name": f"{tag}: normal error max", "value": ne["max"], "unit": "deg",
             "target": "<= 4", "passed": bool(ne["max"] <= 4.0)},
            {"name": f"{tag}: max contact force", "value": m["max_contact_force_N"], "unit": "N",
             "target": "<= 3", "passed": bool(m["max_contact_force_N"] <= 3.0)},
            {"name": f"{tag}: surface RMSE", "value": m["surface"]["rmse_mm"], "unit": "mm",
             "note": f"true contacts give {m['surface_from_true_contacts']['rmse_mm']:.3f} mm"},
            {"name": f"{tag}: RMSE / RMSE(true contacts)",
             "value": m["surface_rmse_ratio_to_true_contacts"], "unit": "x", "target": "<= 1.5",
             "passed": bool(m["surface_rmse_ratio_to_true_contacts"] <= 1.5)},
            {"name": f"{tag}: real-time factor", "value": m["real_time_factor"], "unit": "x",
             "target": ">= 5", "passed": bool(m["real_time_factor"] >= 5.0),
             "note": f"sim {m['sim_time_s']:.1f} s, wall {m['wall_time_s']:.1f} s, "
                     f"{m['probes']['contacts']} contacts, {m['probes']['misses']} misses"},
        ]
    # The estimate's prediction 5 mm below the real surface (issue 15): the force limit holds.
    m = _one("convex_peak", grid, overrides={"prediction_offset_m": -0.005})
    rows.append({"name": f"survey {grid}x{grid} convex_peak, prediction 5 mm low: max contact "
                         "force", "value": m["max_contact_force_N"], "unit": "N",
                 "target": "<= 3", "passed": bool(m["max_contact_force_N"] <= 3.0),
                 "note": f"{m['probes']['contacts']} contacts, {m['probes']['misses']} misses, "
                         f"stop: {m['stop_reason'] or 'none'}, median cycle "
                         f"{m['probe_timing']['cycle_s']['median']:.2f} s"})
    e = np.asarray(errors, float)
    rows += [
        {"name": f"survey {grid}x{grid} all: normal error median", "value": float(np.median(e)),
         "unit": "deg", "target": "<= 1.5", "passed": bool(np.median(e) <= 1.5),
         "note": f"{len(e)} contacts over {len(names)} surfaces, {misses} misses"},
        {"name": f"survey {grid}x{grid} all: normal error max", "value": float(np.max(e)),
         "unit": "deg", "target": "<= 4", "passed": bool(np.max(e) <= 4.0)},
        {"name": f"survey {grid}x{grid} all: max contact force", "value": float(np.max(forces)),
         "unit": "N", "target": "<= 3", "passed": bool(np.max(forces) <= 3.0)},
        {"name": f"survey {grid}x{grid} all: worst RMSE ratio", "value": float(np.nanmax(ratios)),
         "unit": "x", "target": "<= 1.5", "passed": bool(np.nanmax(ratios) <= 1.5)},
        {"name": f"survey {grid}x{grid} all: slowest real-time factor",
         "value": float(np.min(rtfs)), "unit": "x", "target": ">= 5",
         "passed": bool(np.min(rtfs) >= 5.0), "note": "noisy on a shared machine"},
    ]
    return rows
