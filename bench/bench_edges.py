"""Edge benchmark (issue 34): surveys over objects' edges, where parts of the arm other than the
pad can reach the object, through the sweep library (``palpate.app.sweep.run``, in this
process) as ``bench_workspace.py`` does.

Cases (frame W, metres): a scanned cracker box (data/ycb) laid by palpate (its long edge, its
short edge, turned 30 deg), a scanned potted-meat can standing (its rim), a dome near the front
of the reach (convex_peak, the region its whole extent: its walls are edges too), a step (a
generated two-level block: a 12 mm wall across the region) and the corner step at the far
end of the reach (x 0.19..0.23 m, where the IK branch check refuses probes); 3x3 and 5x5.
Every region is given explicitly (the table beside the object is asked for too), so the plan
check (palpate.app.preflight.check_survey_plan) moves or drops probes rather than the region.

Per case (the issue's targets; a case's row passes on the first four): ``collisions`` of
metrics.json (geometry pairs other than the pad's: target empty);
dry run = run (the dry run's verdict, computed here by the same function ``palpate simulate
--dry-run`` calls, names the same probes as the sweep worker's and the run records every probe
it kept, with no safety stop and no miss); the largest pad force (target <= 3 N); every planned
probe recorded or dropped before motion with a sentence; and, reported, the contacts more than
5 deg off the truth's normal that are labelled ``ok`` (the labels are issue 32's).

``quick``: the box's long edge and the dome, 3x3 (15 s of the surveys' CPU). Run:
``python -m bench --only edges`` (full: 11 surveys, 97 s of the surveys' CPU, 10 minutes of
wall clock at load average 11-15 on 2 shared cores, 2026-12-25).
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "data" / "ycb"
BOX = DATA / "003_cracker_box.obj"
CAN = DATA / "010_potted_meat_can.obj"
FORCE_LIMIT_N = 3.0
BAD_NORMAL_DEG = 5.0
"""A contact whose normal is this far from the truth's [deg] is bad (issue 34's target: none
of them labelled ``ok``; the labels are issue 32's, measured here)."""

# (key, grid) of every survey; quick runs the first two.
QUICK = [("box_long", "3x3"), ("dome_front", "3x3")]
FULL = QUICK + [("box_long", "5x5"), ("box_short", "3x3"), ("box_turned", "3x3"),
                ("box_turned", "5x5"), ("can_rim", "3x3"), ("can_rim", "5x5"),
                ("step", "3x3"), ("step", "5x5"), ("corner_step_far", "3x3")]


def _placed(mesh: Path, place, rpy=None) -> dict:
    """Scenario overrides laying ``mesh`` on the table at ``place`` (x, y, yaw) as
    ``palpate simulate --place`` does, and the footprint's half sides before the yaw."""
    from palpate.app.placement import place_object

    p = place_object(str(mesh), rpy_deg=rpy, place=place)
    return {"surface.mesh_xyz": list(p.xyz), "surface.mesh_rpy_deg": list(p.rpy_deg),
            "survey.safe_height_m": p.safe_height_m, "servo.q0": list(p.q0),
            "_centre": p.centre, "_top": p.top_z}


def _bounds(overrides: dict, mesh: Path):
    from palpate.models.surfaces.mesh import MeshSurface

    s = MeshSurface.from_file(str(mesh), xyz=tuple(overrides["surface.mesh_xyz"]),
                              rpy_deg=tuple(overrides["surface.mesh_rpy_deg"]))
    return s.bounds


def _square(cx: float, cy: float, half: float = 0.02) -> list[float]:
    return [round(cx - half, 4), round(cy - half, 4), round(cx + half, 4), round(cy + half, 4)]


def _step_mesh(folder: Path) -> Path:
    """A two-level block: 60 x 60 x 15 mm with a 60 x 30 x 12 mm block on its far half (a 12 mm
    wall across the middle), as an OBJ in metres with its footprint at the origin."""
    import trimesh

    low = trimesh.creation.box(extents=(0.06, 0.06, 0.015))
    low.apply_translation((0.0, 0.0, 0.0075))
    high = trimesh.creation.box(extents=(0.03, 0.06, 0.012))
    high.apply_translation((0.015, 0.0, 0.015 + 0.006))
    path = folder / "step_block.obj"
    trimesh.util.concatenate([low, high]).export(path)
    return path


def case_specs(todo, folder: Path):
    """(label, SurfaceSpec kwargs) of every survey in ``todo``."""
    from palpate.app.preflight import CLEARANCE_M, surface_top
    from palpate.models.surfaces import get_surface

    out = []
    for key, grid in todo:
        if key.startswith("box"):
            # Laid flat (its 213 x 164 mm face down), long sides along x, at x 0.160 (0.170
            # turned 15 deg, clear of the arm's base).
            yaw = 15.0 if key == "box_turned" else 0.0
            over = _placed(BOX, (0.17, 0.0, yaw) if yaw else (0.16, 0.0, 0.0))
            x0, y0, _, x1, y1, _ = _bounds(over, BOX)
            cx, cy = over["_centre"]
            if key == "box_long":       # the long side at -y
                region = [round(cx - 0.03, 4), round(y0 - 0.006, 4), round(cx + 0.01, 4),
                          round(y0 + 0.03, 4)]
            elif key == "box_short":    # the short side nearest the arm (x = x0; the reach
                # ends 1 mm beyond it: the probes nearest it straddle it)
                region = [round(x0 + 0.002, 4), round(cy - 0.02, 4), round(x0 + 0.03, 4),
                          round(cy + 0.02, 4)]
            else:   # the turned box's long side at -y, 50 mm from its midpoint toward the arm
                half_depth = 0.082      # half the box's 164 mm
                c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
                region = _square(cx + s * half_depth - 0.05 * c, cy - c * half_depth - 0.05 * s,
                                 0.018)
            spec = dict(mesh=str(BOX))
        elif key == "can_rim":
            over = _placed(CAN, (0.14, 0.0, 0.0), rpy=(0.0, 0.0, 0.0))
            x0, y0, _, x1, y1, _ = _bounds(over, CAN)
            cx, cy = over["_centre"]
            region = [round(cx - 0.02, 4), round(y0 - 0.004, 4), round(cx + 0.02, 4),
                      round(y0 + 0.032, 4)]
            spec = dict(mesh=str(CAN))
        elif key == "step":
            path = _step_mesh(folder)
            over = {"surface.mesh_xyz": [0.15, 0.0, 0.0], "surface.mesh_rpy_deg": [0, 0, 0],
                    "survey.safe_height_m": 0.027 + CLEARANCE_M + 0.01}
            region = _square(0.15, 0.0, 0.025)
            spec = dict(mesh=str(path))
        elif key == "dome_front":
            centre, size = [0.19, 0.0], [0.05, 0.05]
            params = {"base": 0.015}
            s = get_surface("convex_peak", centre=tuple(centre), size=tuple(size), **params)
            over = {"surface.centre": centre, "surface.size": size, "surface.params": params,
                    "survey.safe_height_m": round(surface_top(s, s.region) + CLEARANCE_M +
                                                  0.01, 3)}
            region = list(s.region)
            spec = dict(name="convex_peak")
        elif key == "corner_step_far":
            centre, size = [0.21, 0.0], [0.04, 0.04]
            params = {"base": 0.01}
            s = get_surface("corner_step", centre=tuple(centre), size=tuple(size), **params)
            over = {"surface.centre": centre, "surface.size": size, "surface.params": params,
                    "survey.safe_height_m": round(surface_top(s, s.region) + CLEARANCE_M +
                                                  0.01, 3)}
            region = list(s.region)
            spec = dict(name="corner_step")
        else:
            raise KeyError(key)
        over = {k: v for k, v in over.items() if not k.startswith("_")}
        over["survey.region"] = [float(v) for v in region]
        out.append((f"{key}/{grid}", grid, spec, over))
    return out


def _spec(specs):
    from palpate.app.sweep.spec import SurfaceSpec, SweepSpec, validate_spec
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    surfaces = [SurfaceSpec(label=label, overrides={k: json.dumps(v) for k, v in over.items()},
                            **spec) for label, grid, spec, over in specs]
    grids = sorted({grid for _, grid, _, _ in specs})
    return validate_spec(SweepSpec(surfaces=surfaces, grids=grids, seeds=[0],
                                   methods=[DEFAULT_METHOD]))


def dry_run(spec_surface, over: dict, grid: str):
    """The dry run's verdict of one case: its scenario as the sweep builds it and the plan
    check ``palpate simulate --dry-run`` runs (palpate.app.preflight.check_survey_plan)."""
    import copy

    from palpate.app.preflight import check_clearance, check_reach, check_survey_plan
    from palpate.app.sweep.cases import apply_overrides
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import make_plan
    from palpate.systems.survey_plan import parse_grid

    scenario = copy.deepcopy(Scenario())
    if spec_surface.get("mesh"):
        scenario.surface.mesh = spec_surface["mesh"]
    else:
        scenario.surface.name = spec_surface["name"]
    scenario.survey.lines, scenario.survey.points = parse_grid(grid)
    scenario = apply_overrides(scenario, dict(over),
                               where="bench edges")
    plan = make_plan(scenario)
    check_clearance(scenario, where="bench edges")
    check_reach(scenario, plan, where="bench edges")
    return len(plan), check_survey_plan(scenario, plan)


def classify(rec: dict, planned: int, verdict) -> dict:
    """One survey's result against the targets (see the module docstring)."""
    if rec["status"] != "ok":
        return {"error": str(rec.get("error", ""))[:300], "collisions": ["(not run)"],
                "dry_equals_run": False, "force_N": math.nan, "accounted": False,
                "planned": planned, "recorded": 0, "dropped": len(verdict.dropped),
                "moved": sum(1 for n in verdict.notes if " moved " in n), "stop_reason": "",
                "bad_ok": 0, "contacts": 0}
    m = rec["metrics"]
    check = rec.get("plan_check", {})
    collisions = [f"{c['geometry_a']} / {c['geometry_b']} at {c['t']:.2f} s"
                  for c in m.get("collisions") or []]
    recorded, misses = m["probes"]["contacts"], m["probes"]["misses"]
    stop = m.get("stop_reason", "") or ""
    same_verdict = (check.get("dropped") == [why for _, why in verdict.dropped]
                    and check.get("run") == len(verdict.plan))
    dry_equals_run = bool(same_verdict and not stop and misses == 0
                          and recorded == len(verdict.plan))
    q = m["contacts"].get("quality") or {}
    labels = q.get("per_contact") or []
    errors = m["contacts"]["normal_error_deg"].get("per_contact") or []
    bad_ok = sum(1 for lab, e in zip(labels, errors)
                 if lab == "ok" and e is not None and math.isfinite(e) and e > BAD_NORMAL_DEG)
    return {"collisions": collisions, "dry_equals_run": dry_equals_run, "bad_ok": bad_ok,
            "contacts": len(labels),
            "force_N": float(m["max_contact_force_N"]),
            "accounted": recorded + len(verdict.dropped) == planned and misses == 0,
            "planned": planned, "recorded": recorded, "dropped": len(verdict.dropped),
            "moved": sum(1 for n in verdict.notes if " moved " in n), "stop_reason": stop,
            "misses": [f"({x['line']}, {x['index']}) {x['reason']}"
                       for x in m["probes"]["miss_list"]]}


def run_cases(todo) -> list[dict]:
    """Every survey of ``todo`` (one sweep per grid: a sweep runs each surface on each of its
    grids), with its dry run's verdict, classified."""
    from palpate.app.sweep.run import run_sweep

    results = []
    with tempfile.TemporaryDirectory(prefix="bench-edges-") as tmp:
        specs = case_specs(todo, Path(tmp))
        for grid in dict.fromkeys(g for _, g, _, _ in specs):
            group = [c for c in specs if c[1] == grid]
            summary = run_sweep(_spec(group), Path(tmp) / f"out-{grid}", workers=0)
            for (label, _, spec, over), rec in zip(group, summary.records):
                planned, verdict = dry_run(spec, over, grid)
                row = {"case": label, "region": over["survey.region"]}
                row.update(classify(rec, planned, verdict))
                results.append(row)
    return results


def run(quick: bool) -> list[dict]:
    results = run_cases(QUICK if quick else FULL)
    rows = []
    for r in results:
        ok = (not r["collisions"] and r["dry_equals_run"] and r["force_N"] <= FORCE_LIMIT_N
              and r["accounted"])
        rows.append({
            "name": f"edges {r['case']}: targets met", "value": float(ok), "unit": "",
            "target": "1", "passed": ok,
            "note": (f"recorded {r['recorded']} + dropped {r['dropped']} of {r['planned']} "
                     f"(moved {r['moved']}); collisions {r['collisions'] or 'none'}; dry run = "
                     f"run {r['dry_equals_run']}; force {r['force_N']:.2f} N; > "
                     f"{BAD_NORMAL_DEG:g} deg labelled ok {r['bad_ok']}"
                     + (f"; stop: {r['stop_reason']}" if r["stop_reason"] else "")
                     + (f"; misses: {r['misses']}" if r.get("misses") else "")
                     + (f"; error: {r['error']}" if r.get("error") else ""))})
    forces = [r["force_N"] for r in results if np.isfinite(r["force_N"])]
    rows += [
        {"name": "edges all: surveys with a collision", "unit": "", "target": "0",
         "value": sum(1 for r in results if r["collisions"]),
         "passed": not any(r["collisions"] for r in results)},
        {"name": "edges all: dry run = run", "unit": "", "target": f"{len(results)}",
         "value": sum(1 for r in results if r["dry_equals_run"]),
         "passed": all(r["dry_equals_run"] for r in results)},
        {"name": "edges all: max pad force", "unit": "N", "target": f"<= {FORCE_LIMIT_N:g}",
         "value": max(forces) if forces else math.nan,
         "passed": bool(forces) and max(forces) <= FORCE_LIMIT_N},
        {"name": "edges all: probes recorded or dropped with a sentence", "unit": "",
         "target": f"{sum(r['planned'] for r in results)}",
         "value": sum(r["recorded"] + r["dropped"] for r in results),
         "passed": all(r["accounted"] for r in results)},
        {"name": f"edges all: contacts > {BAD_NORMAL_DEG:g} deg off labelled ok", "unit": "",
         "target": "0", "value": sum(r["bad_ok"] for r in results),
         "passed": not any(r["bad_ok"] for r in results),
         "note": (f"of {sum(r['contacts'] for r in results)} contacts (the labels are issue "
                  f"32's; metrics.json holds no per-contact distance, so the 1 mm criterion is "
                  f"not measured here)")},
    ]
    return rows
