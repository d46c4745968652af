"""Workspace benchmark (issue 23): surveys placed all over the arm's reach, not only where the
survey was tuned.

Each placement is a 40 x 40 mm survey region (3x3 probes, 20 mm apart) with the object (a 60 x
60 mm truth surface) centred under it, at one of two object heights (relief base 15 mm or 40 mm
above the table, travel height 45 mm above the base), placed from the nearest to the farthest
reachable x and off-axis out to |y| = 0.085 m; the surfaces are a plane tilted 10 deg towards
the arm and one tilted away, the concave dip and the convex peak.  Every case runs through the
sweep library (``palpate.app.sweep.run``, one case per placement and surface, in this process).

Per placement: probes recorded of those planned, false stops (a safety stop or a blocked miss
while the simulation saw nothing but the pad touch the object), the median probe cycle [s], the
largest pad force [N] and the median normal error [deg]; a PNG of the workspace coloured by the
result (``docs/workspace.png``).  Targets: every planned probe recorded on every placement and
zero false stops; median cycle <= 1.5 s (reported, issue 23's target).

``quick``: the low object, the tilted plane at three placements (near, far, off-axis).  Run:
``python -m bench --only workspace`` (full: 34 surveys, about 10 minutes of CPU).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

SIZE_M = 0.06                 # side of the object [m]
HALF_REGION_M = 0.02          # half side of the survey region [m]
HEIGHTS = {"low": 0.015, "high": 0.040}        # relief base above the table [m]
TRAVEL_ABOVE_BASE_M = 0.045
SURFACES = {
    "tilted_towards": ("tilted_plane", {"slope_deg": 10.0, "azimuth_deg": 0.0}),
    "tilted_away": ("tilted_plane", {"slope_deg": 10.0, "azimuth_deg": 180.0}),
    "concave_dip": ("concave_dip", {}),
    "convex_peak": ("convex_peak", {}),
}
# Region centres (x, y) [m] per object height: nearest to farthest reachable x, off-axis.
PLACEMENTS = {
    "low": [(0.10, 0.0), (0.15, 0.0), (0.19, 0.0), (0.12, 0.065), (0.16, -0.06),
            (0.09, -0.065)],
    "high": [(0.10, 0.0), (0.15, 0.0), (0.165, 0.0), (0.12, 0.06), (0.14, -0.05)],
}
FULL = {"low": tuple(SURFACES), "high": ("tilted_towards", "concave_dip")}
QUICK = [("low", "tilted_towards", (0.10, 0.0)), ("low", "tilted_towards", (0.19, 0.0)),
         ("low", "tilted_towards", (0.12, 0.065))]
PNG = Path(__file__).resolve().parent.parent / "docs" / "workspace.png"


def cases(quick: bool) -> list[tuple[str, str, tuple[float, float]]]:
    """(height, surface key, region centre) of every survey."""
    if quick:
        return list(QUICK)
    return [(h, s, c) for h in PLACEMENTS for s in FULL[h] for c in PLACEMENTS[h]]


def label(height: str, surface: str, centre) -> str:
    return f"{surface}@{centre[0]:.3f},{centre[1]:+.3f}/{height}"


def _spec(todo):
    from palpate.app.sweep.spec import SurfaceSpec, SweepSpec, validate_spec
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    surfaces = []
    for height, key, (cx, cy) in todo:
        name, params = SURFACES[key]
        base = HEIGHTS[height]
        over = {
            "surface.centre": [cx, cy], "surface.size": [SIZE_M, SIZE_M],
            "surface.params": dict(params, base=base),
            "survey.region": [cx - HALF_REGION_M, cy - HALF_REGION_M, cx + HALF_REGION_M,
                              cy + HALF_REGION_M],
            "survey.safe_height_m": round(base + TRAVEL_ABOVE_BASE_M, 4),
        }
        surfaces.append(SurfaceSpec(name=name, label=label(height, key, (cx, cy)),
                                    overrides={k: json.dumps(v) for k, v in over.items()}))
    return validate_spec(SweepSpec(surfaces=surfaces, grids=["3x3"], seeds=[0],
                                   methods=[DEFAULT_METHOD]))


def classify(metrics: dict) -> dict:
    """The placement's result from a survey's report metrics: probes planned / recorded, false
    stops (a stop or a blocked miss with no collision of anything but the pad), cycle, force,
    normal error."""
    probes = metrics["probes"]
    collided = bool(metrics.get("collisions"))
    stopped = metrics.get("final_phase") == "STOPPED"
    blocked = sum(1 for m in probes.get("miss_list", []) if m.get("kind") == "blocked")
    false_stops = 0 if collided else int(stopped) + blocked
    cycle = metrics["probe_timing"]["cycle_s"]
    return {"planned": probes["planned"], "recorded": probes["contacts"],
            "misses": probes["misses"], "false_stops": false_stops, "collided": collided,
            "stop_reason": metrics.get("stop_reason", ""),
            "cycle_s": cycle.get("median", math.nan) if cycle.get("n", 0) else math.nan,
            "force_N": metrics["max_contact_force_N"],
            "normal_error_deg": metrics["contacts"]["normal_error_deg"].get("median", math.nan)}


def run_cases(todo) -> list[dict]:
    import tempfile

    from palpate.app.sweep.run import run_sweep

    with tempfile.TemporaryDirectory(prefix="bench-workspace-") as out:
        summary = run_sweep(_spec(todo), out, workers=0)
    results = []
    for (height, key, centre), rec in zip(todo, summary.records):
        row = {"height": height, "surface": key, "x": centre[0], "y": centre[1]}
        if rec["status"] != "ok":
            row.update(error=str(rec.get("error", "")), planned=9, recorded=0, misses=9,
                       false_stops=0, collided=False, cycle_s=math.nan, force_N=math.nan,
                       normal_error_deg=math.nan, stop_reason="")
        else:
            row.update(classify(rec["metrics"]))
        results.append(row)
    return results


def reach_outline(travel_z: float, floor_z: float, xs, ys) -> np.ndarray:
    """Reachable (1) or not (0) for the pad face at (x, y) from ``travel_z`` down to
    ``floor_z`` [m, W], pointing down (the survey's own reachability test)."""
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.errors import UnreachableError

    kin = ArmProbeKinematics()
    grid = np.zeros((len(ys), len(xs)))
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            q = np.zeros(4)
            try:
                for z in np.linspace(travel_z, floor_z, 4):
                    q = kin.solve(np.array([x, y, z]), q)
                grid[i, j] = 1.0
            except UnreachableError:
                pass
    return grid


def plot(results: list[dict], path: Path = PNG) -> None:
    """The workspace seen from above, one panel per object height: the reachable area, each
    placement's survey region coloured by its worst result over the surfaces (green: all
    probes recorded, no false stop; orange: probes missing; red: a false stop), with the
    median cycle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    heights = sorted({r["height"] for r in results}, key=list(HEIGHTS).index)
    fig, axes = plt.subplots(1, len(heights), figsize=(5.2 * len(heights), 5.0), squeeze=False)
    xs, ys = np.linspace(0.04, 0.26, 89), np.linspace(-0.12, 0.12, 97)
    for ax, h in zip(axes[0], heights):
        base = HEIGHTS[h]
        reach = reach_outline(base + TRAVEL_ABOVE_BASE_M, 0.003, xs, ys)
        ax.contourf(xs, ys, reach, levels=[0.5, 1.5], colors=["#e8eef7"])
        ax.contour(xs, ys, reach, levels=[0.5], colors=["#7a8fb0"], linewidths=1)
        ax.plot([0], [0], marker="s", color="k", ms=8)
        ax.annotate("arm base", (0.0, 0.0), (0.005, -0.012), fontsize=8)
        here = [r for r in results if r["height"] == h]
        for (x, y) in sorted({(r["x"], r["y"]) for r in here}):
            rs = [r for r in here if (r["x"], r["y"]) == (x, y)]
            bad = any(r["false_stops"] for r in rs)
            missing = any(r["recorded"] < r["planned"] for r in rs)
            colour = "#d62728" if bad else ("#ff9f1c" if missing else "#2ca02c")
            ax.add_patch(Rectangle((x - HALF_REGION_M, y - HALF_REGION_M), 2 * HALF_REGION_M,
                                   2 * HALF_REGION_M, facecolor=colour, alpha=0.55,
                                   edgecolor="k", lw=0.8))
            cyc = np.nanmedian([r["cycle_s"] for r in rs]) if rs else math.nan
            rec = sum(r["recorded"] for r in rs)
            plan = sum(r["planned"] for r in rs)
            # Overlapping regions (near the edge of the reach): the farther one's label below.
            crowded = any(abs(x - ox) < 2 * HALF_REGION_M and abs(y - oy) < 2 * HALF_REGION_M
                          and ox < x for (ox, oy) in {(r["x"], r["y"]) for r in here})
            ty = y - 1.6 * HALF_REGION_M if crowded else y
            ax.text(x, ty, f"{rec}/{plan}\n{cyc:.2f} s", ha="center", va="center", fontsize=7)
        ax.set_title(f"{h} object: relief base {base * 1000:.0f} mm, travel "
                     f"{(base + TRAVEL_ABOVE_BASE_M) * 1000:.0f} mm", fontsize=9)
        ax.set_xlabel("x_W [m]")
        ax.set_ylabel("y_W [m]")
        ax.set_aspect("equal")
        ax.set_xlim(xs[0], xs[-1])
        ax.set_ylim(ys[0], ys[-1])
    fig.suptitle("workspace benchmark: probes recorded / planned over the surfaces, median "
                 "cycle\n(green: all recorded, no false stop; orange: probes missing; red: a "
                 "false stop; shaded: reachable)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(quick: bool) -> list[dict]:
    results = run_cases(cases(quick))
    if not quick:
        plot(results)
    rows = []
    for r in results:
        tag = f"workspace {label(r['height'], r['surface'], (r['x'], r['y']))}"
        rows.append({"name": f"{tag}: probes recorded", "value": r["recorded"], "unit": "",
                     "target": f">= {r['planned']}", "passed": r["recorded"] >= r["planned"],
                     "note": (f"false stops {r['false_stops']}; cycle {r['cycle_s']:.2f} s; "
                              f"force {r['force_N']:.2f} N; normal error "
                              f"{r['normal_error_deg']:.2f} deg"
                              + (f"; stop: {r['stop_reason']}" if r["stop_reason"] else "")
                              + (f"; error: {r['error']}" if r.get("error") else ""))})
    planned = sum(r["planned"] for r in results)
    recorded = sum(r["recorded"] for r in results)
    false_stops = sum(r["false_stops"] for r in results)
    cycles = [r["cycle_s"] for r in results if math.isfinite(r["cycle_s"])]
    forces = [r["force_N"] for r in results if math.isfinite(r["force_N"])]
    rows += [
        {"name": "workspace all: probes recorded / planned", "value": recorded / planned,
         "unit": "", "target": ">= 1", "passed": recorded >= planned,
         "note": f"{recorded} of {planned} over {len(results)} surveys"},
        {"name": "workspace all: false stops", "value": false_stops, "unit": "",
         "target": "0", "passed": false_stops == 0},
        {"name": "workspace all: median probe cycle", "value": float(np.median(cycles)),
         "unit": "s", "target": "<= 1.5", "passed": bool(np.median(cycles) <= 1.5),
         "note": f"slowest placement {max(cycles):.2f} s"},
        {"name": "workspace all: max contact force", "value": max(forces), "unit": "N",
         "target": "<= 3", "passed": max(forces) <= 3.0},
    ]
    return rows
