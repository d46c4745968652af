"""Benchmark: contact quality classes and honest uncertainty against the simulator's truth
(issue 25).

Surveys (3x3, seed 2: held out from the seed-1 5x5 surveys the thresholds and the systematic
model were set on): the 8 benchmark surfaces, and the YCB cracker box (``data/ycb``) lying on
its side with the region over its rounded edge. Per survey, from ``report/metrics.json``'s
``contacts.quality`` and ``uncertainty`` (palpate.app.survey):

- the share of contacts with a normal error over 5 deg (against the true normal where the pad
  touched) flagged not ``ok``, and of those under 2 deg flagged ``ok`` (targets >= 90 % over
  all contacts of the set);
- over the supported part of the region, the share of a 41 x 41 lattice where the truth lies
  within mean +- 2 std (target >= 90 %) and +- 3 std (>= 98 %) of the honest std
  (palpate.systems.contact_quality.honest_std), beside the GP's own std.

``quick``: the box edge and many_bumps only.
"""

from __future__ import annotations

import numpy as np

SURFACES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp", "tilted_plane",
            "sphere_cap", "cylinder")
BOX_EDGE = {"mesh": "003_cracker_box.obj", "rpy": (0.0, 90.0, 0.0), "xyz": (0.15, 0.0, 0.023),
            "region": (0.125, -0.02, 0.165, 0.02), "safe": 0.09}


def _scenario(name: str, grid: int, seed: int):
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.survey import make_plan
    from palpate.models.surfaces import ycb_dir
    from palpate.app.preflight import start_pose

    sc = load_scenario(None)
    sc.seed = seed
    sc.survey.lines = sc.survey.points = grid
    if name == "box edge":
        c = BOX_EDGE
        sc.surface.mesh = str(ycb_dir() / c["mesh"])
        sc.surface.mesh_rpy_deg, sc.surface.mesh_xyz = list(c["rpy"]), list(c["xyz"])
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

    sc = _scenario(name, grid, seed)
    metrics, _ = survey_metrics(run_survey(sc), sc, method="gp")
    q = metrics["contacts"]["quality"]
    err = np.asarray(metrics["contacts"]["normal_error_deg"].get("per_contact", []), float)
    cls = np.asarray(q["per_contact"])
    return {"counts": q["counts"], "above5": int(np.sum(err > 5)),
            "above5_flagged": int(np.sum((err > 5) & (cls != "ok"))),
            "below2": int(np.sum(err < 2)), "below2_ok": int(np.sum((err < 2) & (cls == "ok"))),
            "uncertainty": metrics["uncertainty"],
            "rmse_mm": metrics["surface"]["rmse_mm"]}


def run(quick: bool) -> list[dict]:
    names = ["box edge", "many_bumps"] if quick else ["box edge", *SURFACES]
    rows, tot = [], np.zeros(4, int)
    for name in names:
        r = one(name)
        u = r["uncertainty"] or {}
        tot += [r["above5"], r["above5_flagged"], r["below2"], r["below2_ok"]]
        counts = ", ".join(f"{k} {v}" for k, v in r["counts"].items() if v)
        for key, label, target in (("within_2std", "+-2 std", 0.90),
                                   ("within_3std", "+-3 std", 0.98)):
            v = u.get(key)
            rows.append({"name": f"quality 3x3 {name}: truth within {label} (supported area)",
                         "value": float("nan") if v is None else 100.0 * v, "unit": "%",
                         "target": f">= {100 * target:.0f}",
                         "passed": bool(v is not None and v >= target),
                         "note": f"supported {100 * u.get('supported_fraction', 0):.0f} %, "
                                 f"RMSE {u.get('supported_rmse_mm', float('nan')):.2f} mm, "
                                 f"mean std {u.get('mean_std_mm', float('nan')):.2f} mm, GP "
                                 f"std alone {100 * (u.get('gp_std_within_2std') or 0):.0f} % "
                                 f"within 2 std; contacts: {counts}"})
    for (n_all, n_hit), label, target in (((tot[0], tot[1]), "> 5 deg flagged not ok", 0.9),
                                          ((tot[2], tot[3]), "< 2 deg flagged ok", 0.9)):
        v = n_hit / n_all if n_all else float("nan")
        rows.append({"name": f"quality 3x3, {len(names)} surveys: contacts {label}",
                     "value": 100.0 * v, "unit": "%", "target": f">= {100 * target:.0f}",
                     "passed": bool(n_all and v >= target), "note": f"{n_hit} of {n_all}"})
    return rows
