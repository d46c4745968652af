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

The generated relief families (issue 32; :data:`FAMILIES`, :func:`family_relief`): 6 instances
each of grooves, ripples, steps, bumps, domes, rims and box edges (sizes relative to the 24 mm
pad, random orientation and placement across the reach), 3x3; rows per family with the press
thresholds calibrated on the other families (:func:`leave_family_out`) and pooled. Against
the simulator's truth each contact is bad (> 5 deg or its point > 1 mm off the surface at its
x, y) or good (< 2 deg and within 0.3 mm).

``quick``: one instance per family, the box edge and many_bumps at 3x3 only.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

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


# ---- the generated family of reliefs (issue 32) ---------------------------------------------

#: The relief families, in the order of the bench's table; sizes are relative to the pad's side
#: (PAD_SIZE[0], 24 mm).
FAMILIES = ("groove", "ripple", "step", "bump", "dome", "rim", "box_edge")
#: Instances per family (seeds 0..FAMILY_INSTANCES - 1 of each family's generator).
FAMILY_INSTANCES = 6
#: Cell of the generated relief meshes [m]: fine enough for a 0.5 mm-wide edge rounding to
#: stay within a facet of the analytic relief, coarse enough that the pad's contact surface has
#: a few hundred polygons (each costs the simulator about 5-7 us per step).
FAMILY_CELL_M = 1.25e-3


class Relief:
    """One generated relief: z = base + f(u, v) over the survey region (W, metres), the feature
    turned by ``yaw`` and centred at ``at`` (W). ``kind`` one of :data:`FAMILIES`; ``size`` the
    feature's width (groove, ripple wavelength, bump sigma, dome/rim radius) [m], ``height`` its
    height or depth [m]."""

    def __init__(self, kind, *, size, height, yaw, at, region, base=0.02, edge=0.6e-3):
        self.kind, self.size, self.h, self.yaw = kind, float(size), float(height), float(yaw)
        self.at, self.region, self.base, self.edge = tuple(at), tuple(region), base, edge

    def height(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = x - self.at[0], y - self.at[1]
        u, v = c * dx + s * dy, -s * dx + c * dy
        r = np.hypot(u, v)
        w, h, k = self.size, self.h, self.kind
        if k == "groove":      # a V-groove of width w and depth h
            f = -h * np.clip(1.0 - np.abs(u) / (0.5 * w), 0.0, None)
        elif k == "ripple":    # a sinusoid of wavelength w, amplitude h / 2
            f = 0.5 * h * np.sin(2 * np.pi * u / w)
        elif k == "step":      # a step of height h rounded over self.edge
            f = h * 0.5 * (1.0 + np.tanh(u / self.edge))
        elif k == "bump":      # two Gaussian bumps of std w, height h, 2.2 w apart along u
            f = h * (np.exp(-0.5 * (((u - 1.1 * w) ** 2 + v ** 2) / w ** 2))
                     + np.exp(-0.5 * (((u + 1.1 * w) ** 2 + v ** 2) / w ** 2)))
        elif k == "dome":      # a spherical cap of radius w rising h above the plane
            f = np.clip(np.sqrt(np.clip(w * w - r * r, 0.0, None)) - (w - h), 0.0, None)
        elif k == "rim":       # a ring (a can's rim) of radius w, height h, 2 mm wide
            f = h * np.exp(-0.5 * ((r - w) / 1.0e-3) ** 2)
        elif k == "box_edge":  # a box top h high with an edge rounded over self.edge
            f = h * 0.5 * (1.0 - np.tanh(u / self.edge))
        else:
            raise ValueError(f"unknown relief kind {k!r}")
        return self.base + f

    def obj(self, path, extend=0.03) -> "Path":
        """Write the closed solid under the relief (top sampled every FAMILY_CELL_M over the
        region grown by ``extend``, sides down to the table) as OBJ in W; returns the path."""
        from palpate.models.surfaces.base import write_obj

        x0, y0, x1, y1 = self.region
        x0, y0, x1, y1 = x0 - extend, y0 - extend, x1 + extend, y1 + extend
        nx = int(np.ceil((x1 - x0) / FAMILY_CELL_M))
        ny = int(np.ceil((y1 - y0) / FAMILY_CELL_M))
        X, Y = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1),
                           indexing="ij")
        Z = self.height(X, Y)
        top = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
        idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        tris = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
        ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
        bottom = top[ring].copy()
        bottom[:, 2] = 0.0
        nb = len(top)
        verts = np.vstack([top, bottom, [[0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0]]])
        m = len(ring)
        for i in range(m):
            j = (i + 1) % m
            tris.append(np.array([[ring[j], ring[i], nb + i], [ring[j], nb + i, nb + j],
                                  [nb + j, nb + i, nb + m]]))
        return write_obj(path, verts, np.vstack(tris).astype(int),
                         comment=f"palpate bench_quality relief {self.kind}; W, metres")


def family_relief(kind: str, instance: int) -> tuple["Relief", tuple, float]:
    """(relief, survey region (W, m), safe height [m]) of one generated instance: sizes relative
    to the pad, a random orientation, the feature at a random place in the region, the region
    at a random place across the reach (seeded by the family and instance)."""
    from palpate.models.tactile_module import PAD_SIZE

    pad = PAD_SIZE[0]
    rng = np.random.default_rng([FAMILIES.index(kind), instance, 32])
    cx, cy = rng.uniform(0.135, 0.16), rng.uniform(-0.04, 0.04)
    region = (cx - 0.025, cy - 0.025, cx + 0.025, cy + 0.025)
    yaw = rng.uniform(0, np.pi)
    at = (cx + rng.uniform(-0.012, 0.012), cy + rng.uniform(-0.012, 0.012))
    size, height = {
        "groove": (pad * rng.uniform(0.5, 1.5), rng.uniform(2e-3, 5e-3)),
        "ripple": (pad * rng.uniform(0.6, 2.0), rng.uniform(1.5e-3, 4e-3)),
        "step": (pad, rng.uniform(2e-3, 6e-3)),
        "bump": (pad * rng.uniform(0.2, 0.5), rng.uniform(3e-3, 8e-3)),
        "dome": (pad * rng.uniform(1.0, 2.5), rng.uniform(4e-3, 12e-3)),
        "rim": (pad * rng.uniform(0.8, 1.6), rng.uniform(2e-3, 4e-3)),
        "box_edge": (pad, rng.uniform(12e-3, 25e-3)),
    }[kind]
    base = 0.008 if kind == "box_edge" else 0.02
    relief = Relief(kind, size=size, height=height, yaw=yaw, at=at, region=region, base=base)
    return relief, region, 0.075


def family_cases() -> list[tuple[str, int]]:
    """Every generated (family, instance) case, named ``family:instance``."""
    return [(f"{k}:{i}", 0) for k in FAMILIES for i in range(FAMILY_INSTANCES)]


def family_mesh_dir() -> "Path":
    """Where the generated relief meshes are written (PALPATE_FAMILY_DIR, else a folder of the
    system's temporary directory): they are derived data, regenerated from the seeds."""
    return Path(os.environ.get("PALPATE_FAMILY_DIR",
                               Path(tempfile.gettempdir()) / "palpate_relief_family"))


def scenario(name: str, grid: int, seed: int):
    """The scenario of one case: a benchmark surface by name or an object of :data:`OBJECTS`."""
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.survey import make_plan
    from palpate.models.surfaces import ycb_dir
    from palpate.app.preflight import start_pose

    sc = load_scenario(None)
    sc.seed = seed
    sc.survey.lines = sc.survey.points = grid
    if ":" in name:            # a generated relief "family:instance"
        kind, instance = name.split(":")
        relief, region, safe = family_relief(kind, int(instance))
        path = family_mesh_dir() / f"{kind}_{instance}.obj"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            relief.obj(path)
        sc.surface.mesh = str(path)
        sc.surface.mesh_xyz = [0.0, 0.0, 0.0]
        sc.survey.region, sc.survey.safe_height_m = list(region), safe
        q0, _ = start_pose(sc, make_plan(sc))
        sc.servo.q0 = [float(v) for v in q0]
    elif name in OBJECTS:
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


def score(result, sc) -> dict:
    """The quality and uncertainty figures of one simulated survey ``result`` of scenario
    ``sc`` against the simulator's truth, with what the LOFO calibration needs per contact
    (press depth [m], pad tilt over its limit, bad, good)."""
    from palpate.app.survey_metrics import (bad_good, survey_metrics, survey_press_evidence)
    from palpate.models.tactile_module import TILT_LIMIT
    from palpate.systems.contact_quality import pad_tilts

    metrics, a = survey_metrics(result, sc, method="gp")
    out = _figures(metrics)
    truth = a.get("truth")
    if truth is not None and len(a["p"]):
        press = survey_press_evidence(result.contacts, result.status.probe_log, result.logs)
        bad, good = bad_good(a["p"], a["n"], a["n_true"], truth["z_surface"])
        out.update(depth_m=None if press is None else press.depth_m.tolist(),
                   tilt_fraction=(np.abs(pad_tilts(a["p"], a["n"])).max(axis=1)
                                  / TILT_LIMIT).tolist(),
                   bad=bad.tolist(), good=good.tolist(), truth=list(truth["truth"]),
                   quality=list(a["quality"]))
    return out


def one(name: str, grid: int = 3, seed: int = 2) -> dict:
    """The quality and uncertainty figures of one simulated survey."""
    from palpate.diagrams.survey import run_survey

    sc = scenario(name, grid, seed)
    return score(run_survey(sc), sc)


def _figures(metrics) -> dict:
    q = metrics["contacts"]["quality"]
    err = np.asarray(metrics["contacts"]["normal_error_deg"].get("per_contact", []), float)
    cls = np.asarray(q["per_contact"])
    return {"counts": q["counts"], "above5": int(np.sum(err > 5)),
            "above5_flagged": int(np.sum((err > 5) & (cls != "ok"))),
            "below2": int(np.sum(err < 2)), "below2_ok": int(np.sum((err < 2) & (cls == "ok"))),
            "uncertainty": metrics["uncertainty"],
            "rmse_mm": metrics["surface"]["rmse_mm"],
            "truth_summary": metrics["contacts"].get("truth")}


#: What the leave-one-family-out calibration chooses among: the tilt gain of the expected
#: press depth [m/deg^2] and the ratio over it beyond which a press is soft
#: (palpate.systems.contact_quality.QualityConfig.press_tilt_gain_m_per_deg2,
#: press_soft_ratio; the untilted depth press_depth_m is the good contacts' median).
TILT_GAINS = (0.004e-3, 0.006e-3, 0.01e-3, 0.014e-3)
SOFT_RATIOS = (1.3, 1.45, 1.6, 1.8)


def _flags(runs, gain, ratio):
    from palpate.models.tactile_module import TILT_LIMIT
    from palpate.systems.contact_quality import QualityConfig

    c = QualityConfig()
    d = np.concatenate([np.nan_to_num(np.asarray(r["depth_m"], float)) for r in runs])
    t = np.concatenate([np.asarray(r["tilt_fraction"], float) for r in runs])
    bad = np.concatenate([np.asarray(r["bad"], bool) for r in runs])
    good = np.concatenate([np.asarray(r["good"], bool) for r in runs])
    deg = np.degrees(t * TILT_LIMIT)
    flag = ((d > ratio * (c.press_depth_m + gain * deg ** 2))
            | (t * TILT_LIMIT >= TILT_LIMIT - c.tilt_margin_rad))
    return flag, bad, good


def calibrate(runs) -> tuple[float, float]:
    """The (tilt gain, soft ratio) of the press that flag the most bad contacts of ``runs``
    (scored surveys) while keeping at least 90 % of the good ones ok (the good share first
    when no pair keeps 90 %)."""
    best = None
    for gain in TILT_GAINS:
        for ratio in SOFT_RATIOS:
            flag, bad, good = _flags(runs, gain, ratio)
            rb = float(np.mean(flag[bad])) if bad.any() else 1.0
            rg = float(np.mean(~flag[good])) if good.any() else 1.0
            key = (rg >= 0.90, rb if rg >= 0.90 else rg)
            if best is None or key > best[0]:
                best = (key, gain, ratio)
    return best[1], best[2]


def leave_family_out(scored: dict) -> list[dict]:
    """Per family of ``scored`` ({family: [scored surveys]}): the thresholds calibrated on the
    other families and, on this one, the bad contacts flagged and the good ones ok, with the
    shipped classifier's labels (QualityConfig) beside them."""
    from palpate.systems.contact_quality import QualityConfig

    rows = []
    for fam, runs in scored.items():
        others = [r for f, rs in scored.items() if f != fam for r in rs]
        dm, tf = calibrate(others)
        flag, bad, good = _flags(runs, dm, tf)
        shipped, _, _ = _flags(runs, QualityConfig().press_tilt_gain_m_per_deg2,
                               QualityConfig().press_soft_ratio)
        q = np.where(shipped, "not ok", "ok")     # the shipped press rule on these contacts
        rows.append({"family": fam, "surveys": len(runs), "gain_mm_per_deg2": 1e3 * dm,
                     "ratio": tf, "bad": int(bad.sum()),
                     "bad_flagged": int(np.sum(flag & bad)), "good": int(good.sum()),
                     "good_ok": int(np.sum(~flag & good)),
                     "shipped_bad_flagged": int(np.sum((q != "ok") & bad)),
                     "shipped_good_ok": int(np.sum((q == "ok") & good))})
    return rows


def family_rows(scored: dict) -> list[dict]:
    """Bench rows of the generated families: per family (left out of the calibration) and
    pooled, bad contacts flagged (>= 95 %) and good ones ok (>= 90 %)."""
    rows, tot = [], np.zeros(4, int)
    for r in leave_family_out(scored):
        tot += [r["bad_flagged"], r["bad"], r["good_ok"], r["good"]]
        for what, hit, n, target in (("bad contacts flagged not ok", r["bad_flagged"], r["bad"],
                                      0.95),
                                     ("good contacts ok", r["good_ok"], r["good"], 0.90)):
            v = hit / n if n else float("nan")
            rows.append({"name": f"quality family {r['family']} (left out): {what}",
                         "value": 100.0 * v, "unit": "%", "target": f">= {100 * target:.0f}",
                         "passed": bool(n and v >= target),
                         "note": f"{hit} of {n}; {r['surveys']} surveys; calibrated on the "
                                 f"others: gain {r['gain_mm_per_deg2']:.3f} mm/deg^2, ratio "
                                 f"{r['ratio']:.2f}"})
    for what, hit, n, target in (("bad contacts flagged not ok", tot[0], tot[1], 0.95),
                                 ("good contacts ok", tot[2], tot[3], 0.90)):
        v = hit / n if n else float("nan")
        rows.append({"name": f"quality families pooled (each left out): {what}",
                     "value": 100.0 * v, "unit": "%", "target": f">= {100 * target:.0f}",
                     "passed": bool(n and v >= target), "note": f"{hit} of {n}"})
    return rows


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
    scored: dict[str, list[dict]] = {}
    for name, seed in (family_cases()[::FAMILY_INSTANCES] if quick else family_cases()):
        scored.setdefault(name.split(":")[0], []).append(one(name, 3, seed))
    rows_f = family_rows(scored)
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
    return rows_f + rows
