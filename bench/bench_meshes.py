"""Benchmark: 3x3 surveys of user meshes in base-frame metres (issue 11 targets).

Meshes (``palpate.models.surfaces.shapes`` and ``data/ycb/``): a bowl (concave top), a saddle,
a cap overhanging its stem, an open sheet, the bowl written in millimetres as PLY (read with
``mesh_scale`` 0.001), and the YCB 010 potted meat can standing upright (8 cm; its start pose
comes from the travel height). Each is surveyed 3x3 through ``palpate.app.survey``'s
``simulate_survey`` path (run_survey, then the metrics).

Targets: every probe recorded; contact height within 2 mm of the true surface (ray cast at
the recorded x, y); normal error median <= 1.5 deg, max <= 4 deg (against the mesh's normal
where the pad touched, smoothed over 6 mm; the report's raw facet figure is in the note);
real-time factor >= 5x,
measured as simulated time over the *process CPU time* of the survey run (on a shared machine
the wall clock counts the other processes' time). ``quick``: the bowl only.

Also (full run only) the cost of the compliant arm geometry: the default 3x3 survey with and
without hydroelastic properties on the arm (CPU seconds).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _cases():
    from palpate.models.surfaces import read_mesh, shapes, ycb_dir

    def ycb010():
        V, T = read_mesh(ycb_dir() / "010_potted_meat_can.obj")
        lo, hi = V.min(axis=0), V.max(axis=0)
        return V + [0.12 - (lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]], T

    square = (0.125, -0.025, 0.175, 0.025)
    return {
        # name: (builder, region, suffix, scale, safe height)
        "bowl": (shapes.bowl, square, ".obj", 1.0, None),
        "saddle": (shapes.saddle, square, ".obj", 1.0, None),
        "overhang": (shapes.mushroom, square, ".obj", 1.0, None),
        "open sheet": (shapes.open_sheet, square, ".obj", 1.0, None),
        "bowl in mm (PLY)": (lambda: (lambda V, T: (V * 1000.0, T))(*shapes.bowl()), square,
                             ".ply", 0.001, None),
        "YCB 010 potted meat can": (ycb010, (0.091, -0.010, 0.115, 0.010), ".obj", 1.0, 0.095),
    }


def _one(name, builder, region, suffix, scale, safe, folder: Path) -> dict:
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.station import station_surface
    from palpate.diagrams.survey import make_plan, run_survey
    from palpate.models.surfaces import write_mesh
    from palpate.app.preflight import start_pose
    from palpate.app.survey_metrics import survey_metrics

    V, T = builder()
    path = write_mesh(folder / f"mesh{suffix}", V, T)
    sc = load_scenario(None)
    sc.surface.mesh, sc.surface.mesh_scale = str(path), scale
    sc.survey.lines = sc.survey.points = 3
    sc.survey.region = list(region)
    if safe is not None:
        sc.survey.safe_height_m = safe
    q0, _ = start_pose(sc, make_plan(sc))
    sc.servo.q0 = [float(v) for v in q0]
    cpu0 = time.process_time()
    result = run_survey(sc)
    cpu = time.process_time() - cpu0
    metrics, _ = survey_metrics(result, sc, method="gp")
    surface = station_surface(sc)
    p = np.array([c.p_W for c in result.contacts]).reshape(-1, 3)
    dz = p[:, 2] - np.asarray(surface.height(p[:, 0], p[:, 1]), float) if len(p) else [np.nan]
    # Truth normal: the mesh's own where the pad touched, its facets smoothed by a 6 mm plane
    # fit (a 2 mm facet of a curved mesh is itself up to curvature x cell / 2 off).
    from palpate.app.report import angle_between_deg
    from palpate.app.survey_metrics import truth_of_contacts

    p_true, _, _ = truth_of_contacts(result, surface)
    n_true = np.asarray(surface.pad_normal(p_true[:, 0], p_true[:, 1]), float).reshape(-1, 3)
    err = angle_between_deg(np.array([c.n_W for c in result.contacts]).reshape(-1, 3), n_true)
    ok = np.isfinite(err)
    return {"contacts": len(result.contacts), "planned": len(result.plan),
            "dz_max_mm": float(np.max(np.abs(dz)) * 1e3),
            "median": float(np.median(err[ok])) if ok.any() else float("nan"),
            "max": float(np.max(err[ok])) if ok.any() else float("nan"),
            "facet_median": metrics["contacts"]["normal_error_deg"]["median"],
            "rtf_cpu": result.sim_time_s / cpu, "rtf_wall": result.sim_time_s / result.wall_time_s}


def _arm_cost() -> list[dict]:
    import palpate.diagrams.station as station
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey

    original = station._make_arm_compliant
    cpu = {}
    try:
        for label, fn in (("rigid arm boxes", lambda *a, **k: []), ("compliant arm boxes",
                                                                   original)):
            station._make_arm_compliant = fn
            sc = Scenario()
            sc.survey.lines = sc.survey.points = 3
            t0 = time.process_time()
            run_survey(sc)
            cpu[label] = time.process_time() - t0
    finally:
        station._make_arm_compliant = original
    return [{"name": f"meshes: default 3x3 survey CPU time, {k}", "value": v, "unit": "s"}
            for k, v in cpu.items()]


def run(quick: bool) -> list[dict]:
    cases = _cases()
    names = ["bowl"] if quick else list(cases)
    rows = []
    with tempfile.TemporaryDirectory(prefix="palpate_bench_meshes_") as tmp:
        for name in names:
            folder = Path(tmp) / name.replace(" ", "_")
            folder.mkdir()
            r = _one(name, *cases[name], folder)
            tag = f"meshes 3x3 {name}"
            rows += [
                {"name": f"{tag}: probes recorded", "value": r["contacts"], "unit": "",
                 "target": f"= {r['planned']}", "passed": r["contacts"] == r["planned"]},
                {"name": f"{tag}: contact height error max", "value": r["dz_max_mm"],
                 "unit": "mm", "target": "<= 2", "passed": bool(r["dz_max_mm"] <= 2.0)},
                {"name": f"{tag}: normal error median", "value": r["median"], "unit": "deg",
                 "target": "<= 1.5", "passed": bool(r["median"] <= 1.5),
                 "note": f"against raw facets {r['facet_median']:.2f}"},
                {"name": f"{tag}: normal error max", "value": r["max"], "unit": "deg",
                 "target": "<= 4", "passed": bool(r["max"] <= 4.0)},
                {"name": f"{tag}: real-time factor (CPU)", "value": r["rtf_cpu"], "unit": "x",
                 "target": ">= 5", "passed": bool(r["rtf_cpu"] >= 5.0),
                 "note": f"wall {r['rtf_wall']:.2f}x"},
            ]
    if not quick:
        rows += _arm_cost()
    return rows
