"""Benchmark: contact quality classes and honest uncertainty against the simulator's truth
(issue 25).

Surveys at 3x3 and 5x5 of two sets kept apart:

- **tuning** (what the thresholds of :mod:`palpate.systems.contact_quality` were looked at on):
  the 8 benchmark surfaces at seed 1, the YCB cracker box lying on its side with the region
  over its rounded near edge, and the soup can on its side with the region over its far rim;
- **held-out** (never looked at while setting them): the 8 surfaces at seeds 2 and 3, three
  surfaces outside the benchmark (``peanut``, ``corner_bump``, ``corner_step``: a step edge),
  the cracker box turned 30 deg about z (placed by :func:`palpate.app.placement.place_object`) with
  the region over its turned edge, the soup can's near rim and the potted-meat can's edge.

Per survey, from ``report/metrics.json``'s ``contacts.quality`` and ``uncertainty``
(palpate.app.survey_metrics): the contacts whose normal error (against the true normal where the
pad touched) is over 5 deg and flagged not ``ok``, those under 2 deg flagged ``ok`` (targets
>= 90 % over all contacts of a set and grid); over the supported part of the region, the share
of a 41 x 41 lattice where the truth lies within mean +- 2 std (target >= 90 %) and +- 3 std
(>= 98 %) of the honest std (palpate.systems.contact_quality.honest_std). Coverage rows are
per case (surface or object) over its seeds.

``quick``: the box edge and many_bumps at 3x3 only.
"""

from __future__ import annotations

import numpy as np

SURFACES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp", "tilted_plane",
            "sphere_cap", "cylinder")
HELD_OUT_SURFACES = ("peanut", "corner_bump", "corner_step")
#: Objects: mesh, rpy [deg], either ``xyz`` (mesh origin in W) or ``place`` (x, y, yaw) for
#: palpate.app.placement, the region straddling an edge or rim (W, m) and the travel height.
OBJECTS = {
    "box edge": {"mesh": "003_cracker_box.obj", "rpy": (0.0, 90.0, 0.0),
                 "xyz": (0.15, 0.0, 0.023), "region": (0.125, -0.02, 0.165, 0.02),
                 "safe": 0.09},
    "can far rim": {"mesh": "005_tomato_soup_can.obj", "rpy": (90.0, 0.0, -90.0),
                    "xyz": (0.17793, -0.00917, -0.05014),
                    "region": (0.155, -0.015, 0.19, 0.015), "safe": 0.085},
    "box 30 deg edge": {"mesh": "003_cracker_box.obj", "rpy": (0.0, 90.0, 0.0),
                        "place": (0.17, 0.0, 30.0), "region": (0.055, -0.055, 0.095, -0.015),
                        "safe": 0.09},
    "can near rim": {"mesh": "005_tomato_soup_can.obj", "rpy": (90.0, 0.0, -90.0),
                     "xyz": (0.17793, -0.00917, -0.05014),
                     "region": (0.06, -0.015, 0.095, 0.015), "safe": 0.085},
    "meat can edge": {"mesh": "010_potted_meat_can.obj", "rpy": (87.86, 2.74, 149.37),
                      "xyz": (0.0682, -0.01761, 0.0506),
                      "region": (0.13, -0.02, 0.17, 0.02), "safe": 0.075},
}
TUNING = [(s, 1) for s in SURFACES] + [("box edge", 1), ("can far rim", 1)]
HELD_OUT = ([(s, seed) for seed in (2, 3) for s in SURFACES]
            + [(s, 2) for s in HELD_OUT_SURFACES]
            + [("box 30 deg edge", 2), ("can near rim", 2), ("meat can edge", 2),
               ("box edge", 2)])
GRIDS = (3, 5)


def scenario(name: str, grid: int, seed: int):
    """The scenario of one case: a benchmark surface by name or an object of :data:`OBJECTS`."""
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.survey import make_plan
    from palpate.models.surfaces import ycb_dir
    from palpate.app.preflight import start_pose

    sc = load_scenario(None)
    sc.seed = seed
    sc.survey.lines = sc.survey.points = grid
    if name in OBJECTS:
        c = OBJECTS[name]
        mesh = str(ycb_dir() / c["mesh"])
        rpy, xyz = c["rpy"], c.get("xyz")
        if xyz is None:
            from palpate.app.placement import place_object

            p = place_object(mesh, rpy_deg=rpy, place=c["place"], lines=grid, points=grid)
            rpy, xyz = p.rpy_deg, p.xyz
        sc.surface.mesh = mesh
        sc.surface.mesh_rpy_deg, sc.surface.mesh_xyz = [float(v) for v in rpy], [
            float(v) for v in xyz]
        sc.survey.region, sc.survey.safe_height_m = list(c["region"]), c["safe"]
        q0, _ = start_pose(sc, make_plan(sc))
        sc.servo.q0 = [float(v) for v in q0]
    else:
        sc.surface.name = name
    return sc


def one(name: str, grid: int = 3, seed: int = 2) -> dict:
    """The quality and uncertainty figures of one simulated survey."""
    from palpate.diagrams.survey import run_survey
    from palpate.app.survey_metrics import survey_metrics

    sc = scenario(name, grid, seed)
    metrics, _ = survey_metrics(run_survey(sc), sc, method="gp")
    q = metrics["contacts"]["quality"]
    err = np.asarray(metrics["contacts"]["normal_error_deg"].get("per_contact", []), float)
    cls = np.asarray(q["per_contact"])
    return {"counts": q["counts"], "above5": int(np.sum(err > 5)),
            "above5_flagged": int(np.sum((err > 5) & (cls != "ok"))),
            "below2": int(np.sum(err < 2)), "below2_ok": int(np.sum((err < 2) & (cls == "ok"))),
            "uncertainty": metrics["uncertainty"],
            "rmse_mm": metrics["surface"]["rmse_mm"]}


def _coverage_rows(label: str, runs: list[dict]) -> list[dict]:
    rows = []
    for key, what, target in (("within_2std", "+-2 std", 0.90), ("within_3std", "+-3 std", 0.98)):
        vals = [(r["uncertainty"] or {}).get(key) for r in runs]
        vals = [v for v in vals if v is not None]
        v = min(vals) if vals else None
        sup = [100 * (r["uncertainty"] or {}).get("supported_fraction", 0) for r in runs]
        rmse = [(r["uncertainty"] or {}).get("supported_rmse_mm", float("nan")) for r in runs]
        std = [(r["uncertainty"] or {}).get("mean_std_mm", float("nan")) for r in runs]
        rows.append({"name": f"quality {label}: truth within {what} (supported area, worst seed)",
                     "value": float("nan") if v is None else 100.0 * v, "unit": "%",
                     "target": f">= {100 * target:.0f}",
                     "passed": bool(v is not None and v >= target),
                     "note": f"{len(vals)} survey(s); supported {min(sup):.0f}-{max(sup):.0f} %, "
                             f"RMSE up to {np.nanmax(rmse):.2f} mm, mean std up to "
                             f"{np.nanmax(std):.2f} mm"})
    return rows


def run(quick: bool) -> list[dict]:
    if quick:
        sets = {"quick": [("box edge", 1), ("many_bumps", 1)]}
        grids = (3,)
    else:
        sets = {"tuning": TUNING, "held-out": HELD_OUT}
        grids = GRIDS
    rows = []
    for set_name, cases in sets.items():
        for grid in grids:
            tot = np.zeros(4, int)
            by_case: dict[str, list[dict]] = {}
            for name, seed in cases:
                r = one(name, grid, seed)
                by_case.setdefault(name, []).append(r)
                tot += [r["above5"], r["above5_flagged"], r["below2"], r["below2_ok"]]
            for name, runs in by_case.items():
                rows += _coverage_rows(f"{set_name} {grid}x{grid} {name}", runs)
            for (n_all, n_hit), label in (((tot[0], tot[1]), "> 5 deg flagged not ok"),
                                          ((tot[2], tot[3]), "< 2 deg flagged ok")):
                v = n_hit / n_all if n_all else float("nan")
                rows.append({"name": f"quality {set_name} {grid}x{grid}, {len(cases)} surveys: "
                                     f"contacts {label}",
                             "value": 100.0 * v, "unit": "%", "target": ">= 90",
                             "passed": bool(n_all and v >= 0.9),
                             "note": f"{n_hit} of {n_all}"})
    return rows
