"""Benchmark of the whole simulated survey (issue 5 targets).

For each benchmark surface, a full survey (5x5; ``quick``: 3x3 of the default surface), run as
a sweep (``palpate.sweep``: one case per surface, in this process) against the simulated
station, then the report's metrics:
normal error against the truth normal at the true contact [deg], the largest contact force on
the pad [N], the surface RMSE against the same estimator given the survey's *true* contacts
(ratio), and simulated over wall time.

Targets: median normal error <= 1.5 deg and max <= 4 deg across the surfaces; force <= 3 N;
RMSE ratio <= 1.5; a 5x5 survey >= 5x faster than real time.  Run: ``python -m bench --only
survey`` (minutes: one survey per surface).
"""

from __future__ import annotations

import numpy as np

SURFACES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp", "tilted_plane",
            "sphere_cap", "cylinder")


def _sweep(names, grid: int, seed: int = 0) -> list[dict]:
    """The surveys through the sweep library (palpate.sweep): one case per surface, default
    scenario and estimator, run one by one in this process (the real-time factors stay those of
    a lone survey); the report's metrics of each, in order."""
    import tempfile

    from palpate.sweep import SurfaceSpec, SweepSpec, run_sweep, validate_spec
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
