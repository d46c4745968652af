"""Surface estimation benchmark (issue 3): accuracy on the truth surfaces and speed.

Truth: :mod:`palpate.models.surfaces` (analogues of thesis surfaces 1-5, a lying cylinder, a
sphere cap, the peanut ball and windows of YCB scans). For each surface, grid (lines x points)
and noise level, contacts are the exact survey points and normals (``Surface.probe_grid``) plus,
for the noisy level, position noise N(0, 0.5 mm) per axis and a normal tilt of N(0, 3 deg) about
a uniformly random tangent axis, over 10 seeds. Errors are vertical (z_W) over a 40 x 40 grid of
the probed region inset by 2 % of its size, on the points where the truth and every method
except the literal thesis variants are defined (the literal variants on their part of it).

Methods: the thesis patches (mid rules m1..m4 and highest; guarded and literal control points),
the GP with slope observations, and point-only baselines (scipy griddata linear,
CloughTocher2DInterpolator, RBFInterpolator thin-plate spline, and the 3D-printer bed mesh:
the bicubic cardinal spline with tension 0.2 of :mod:`palpate.systems.bed_mesh`).

Usage: ``python -m bench --only surface [--quick]`` or ``python bench/bench_surface.py [--quick]``
(prints the full table; ``--markdown`` prints it as markdown for docs/surface.md;
``--thesis-vs-linear`` checks only that target, without the GP, in a few minutes;
``--conservative [--fit]`` calibrates / checks the GP's conservative mode on held-out surfaces
and seeds).
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

import numpy as np
from scipy import interpolate

from palpate.models import surfaces as truth_surfaces
from palpate.systems.bed_mesh import BedMesh
from palpate.systems.bezier import fit_bezier_surface
from palpate.io.contacts import COLUMNS, write_contacts
from palpate.systems.gp_surface import GPState, GPTracker, fit_gp_surface, plane_mean

SURFACE_NAMES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp", "cylinder",
                 "sphere_cap", "peanut", "ycb_cracker_box", "ycb_soup_can", "ycb_mustard_bottle")
GRIDS = ((3, 3), (5, 5), (9, 9), (9, 14))
NOISE_P_M = 0.5e-3
NOISE_N_RAD = np.radians(3.0)
SEEDS = 10
THESIS = tuple(f"thesis-{r}" for r in ("m1", "m2", "m3", "m4", "highest")) + tuple(
    f"thesis-literal-{r}" for r in ("m1", "m2", "m3", "m4", "highest"))
BASELINES = ("linear", "clough_tocher", "rbf_tps", "bed_mesh")
METHODS = ("gp",) + THESIS + BASELINES
UPPER = ("gp-upper", "thesis-highest-upper")


def noisy_contacts(p, n, rng):
    """Add position noise (per axis) and a random-axis normal tilt to exact contacts (W)."""
    p = p + rng.normal(0.0, NOISE_P_M, p.shape)
    a = np.cross(n, rng.normal(size=n.shape))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    ang = rng.normal(0.0, NOISE_N_RAD, len(n))[:, None]
    # Rodrigues about a (perpendicular to n): n cos + (a x n) sin.
    n = n * np.cos(ang) + np.cross(a, n) * np.sin(ang)
    return p, n / np.linalg.norm(n, axis=1, keepdims=True)


def estimate_all(p, n, lines, idx, qx, qy, methods=METHODS):
    """Heights of every method on the query points (NaN where undefined)."""
    out = {}
    if "gp" in methods:
        gp = fit_gp_surface(p, n)
        z, s = gp.height_and_std(qx, qy)
        out["gp"] = z
        out["gp_std"] = s
        out["gp-upper"] = gp.upper_from(z, s)
    for m in methods:
        if m.startswith("thesis"):
            guard = "literal" not in m
            surf = fit_bezier_surface(p, n, lines, idx, middle=m.split("-")[-1], guard=guard)
            out[m] = surf.height(qx, qy)
            if m == "thesis-highest":
                out["thesis-highest-upper"] = out[m] + surf.conservative_offset_m
    xy = p[:, :2]
    q = np.stack([qx.ravel(), qy.ravel()], -1)
    if "linear" in methods:
        out["linear"] = interpolate.griddata(xy, p[:, 2], q, method="linear").reshape(qx.shape)
    if "clough_tocher" in methods:
        out["clough_tocher"] = interpolate.CloughTocher2DInterpolator(xy, p[:, 2])(
            qx, qy).reshape(qx.shape)
    if "rbf_tps" in methods:
        out["rbf_tps"] = interpolate.RBFInterpolator(xy, p[:, 2], kernel="thin_plate_spline")(
            q).reshape(qx.shape)
    if "bed_mesh" in methods:
        out["bed_mesh"] = BedMesh(p, lines, idx).height(qx, qy)
    return out


def _surface_names(quick: bool) -> list[str]:
    """The scored surfaces (three of them when ``quick``)."""
    names = [s for s in SURFACE_NAMES if s in truth_surfaces.SURFACES]
    if quick:
        names = [s for s in ("convex_peak", "waves", "ycb_mustard_bottle") if s in names]
    return names


def _scoring_grid(surf):
    """(qx, qy, truth z) on the 40 x 40 scoring grid of ``surf``'s region less 2 % at each
    edge (W, metres)."""
    x0, y0, x1, y1 = surf.region
    mx, my = 0.02 * (x1 - x0), 0.02 * (y1 - y0)
    qx, qy = np.meshgrid(np.linspace(x0 + mx, x1 - mx, 40), np.linspace(y0 + my, y1 - my, 40))
    return qx, qy, surf.height(qx, qy)


def _exact_contacts(surf, lines: int, points: int):
    """(p (N, 3), n (N, 3), line, index) of a lines x points survey's exact contacts."""
    P, N = surf.probe_grid(lines, points)
    L, I = np.meshgrid(np.arange(lines), np.arange(points), indexing="ij")
    return P.reshape(-1, 3), N.reshape(-1, 3), L.ravel(), I.ravel()


def _contacts(p0, n0, seed):
    """The exact contacts (``seed`` None) or their noisy copy of that seed."""
    return (p0, n0) if seed is None else noisy_contacts(p0, n0,
                                                        np.random.default_rng(1000 * seed + 7))


def _common_region(zt, est) -> np.ndarray:
    """Where the truth and every estimate but the literal thesis variants are defined (a
    literal patch with a wild control point covers a distorted xy area; it is scored on its
    part of the common region)."""
    common = np.isfinite(zt)
    for m, z in est.items():
        if not m.startswith("thesis-literal"):
            common &= np.isfinite(z)
    return common


def accuracy(quick: bool):
    """Per (surface, grid, noise, method): mean RMSE, max |error| and fraction below truth."""
    names = _surface_names(quick)
    grids = ((5, 5), (9, 9)) if quick else GRIDS
    seeds = 2 if quick else SEEDS
    table = {}
    # thesis-highest truth-minus-estimate, noisy, for the offset
    raw_below = defaultdict(list)
    for name in names:
        surf = truth_surfaces.get_surface(name)
        qx, qy, zt = _scoring_grid(surf)
        for lines, points in grids:
            p0, n0, L, I = _exact_contacts(surf, lines, points)
            for noise in ("none", "0.5mm/3deg"):
                runs = [None] if noise == "none" else list(range(seeds))
                acc = defaultdict(list)
                for seed in runs:
                    p, n = _contacts(p0, n0, seed)
                    est = estimate_all(p, n, L, I, qx, qy)
                    common = _common_region(zt, est)
                    for m, z in est.items():
                        if m == "gp_std":
                            continue
                        ok = common & np.isfinite(z)
                        e = z[ok] - zt[ok]
                        acc[m].append((np.sqrt(np.mean(e ** 2)), np.abs(e).max(),
                                       np.mean(e < 0), ok.sum() / common.size, np.mean(e)))
                    ok = common
                    if noise != "none":
                        raw_below["thesis-highest"].append(zt[ok] - est["thesis-highest"][ok])
                        raw_below["gp_z"].append((zt[ok] - est["gp"][ok]) / est["gp_std"][ok])
                for m, vals in acc.items():
                    v = np.array(vals)
                    table[(name, f"{lines}x{points}", noise, m)] = {
                        "rmse_mm": 1e3 * v[:, 0].mean(), "max_mm": 1e3 * v[:, 1].max(),
                        "below": v[:, 2].mean(), "coverage": v[:, 3].mean(),
                        "bias_mm": 1e3 * v[:, 4].mean()}
        print(f"# bench_surface: {name} done", file=sys.stderr, flush=True)
    calib = {}
    if raw_below["thesis-highest"]:
        calib["thesis_offset_p95"] = float(np.percentile(
            np.concatenate(raw_below["thesis-highest"]), 95))
        calib["gp_k_p95"] = float(np.percentile(np.concatenate(raw_below["gp_z"]), 95))
    return table, names, grids, calib


def aggregate(table, names, grids):
    """Mean over surfaces per (grid, noise, method)."""
    agg = {}
    for g in grids:
        gname = f"{g[0]}x{g[1]}"
        for noise in ("none", "0.5mm/3deg"):
            for m in METHODS + UPPER:
                vals = [table[(s, gname, noise, m)] for s in names if (s, gname, noise, m) in table]
                if vals:
                    agg[(gname, noise, m)] = {k: float(np.mean([v[k] for v in vals]))
                                              for k in vals[0]}
                    agg[(gname, noise, m)]["max_mm"] = float(np.max([v["max_mm"] for v in vals]))
    return agg


def speed(quick: bool):
    """Build + evaluate 104 patches at 50 x 50 samples: ours vs geomdl; whole 9x14 estimates."""
    surf = truth_surfaces.get_surface("convex_peak")
    P, N = surf.probe_grid(9, 14)
    p, n = P.reshape(-1, 3), N.reshape(-1, 3)
    L, I = np.meshgrid(np.arange(9), np.arange(14), indexing="ij")
    L, I = L.ravel(), I.ravel()
    reps = 5 if quick else 20

    def ours():
        s = fit_bezier_surface(p, n, L, I)
        return s, s.sample(50)

    ours()
    t = time.perf_counter()
    for _ in range(reps):
        s, pts = ours()
    t_ours = (time.perf_counter() - t) / reps
    rows = []
    try:
        from geomdl import BSpline
        from geomdl import utilities as gu
    except ImportError:                      # geomdl is a test dependency
        t_geomdl = float("nan")
        max_diff = float("nan")
    else:
        count = 8 if quick else len(s)
        t = time.perf_counter()
        max_diff = 0.0
        for k in range(count):
            g = BSpline.Surface()
            g.degree_u = g.degree_v = 2
            g.ctrlpts2d = s.nets[k].tolist()
            g.knotvector_u = gu.generate_knot_vector(2, 3)
            g.knotvector_v = gu.generate_knot_vector(2, 3)
            g.sample_size = 50
            g.evaluate()
            ev = np.array(g.evalpts).reshape(50, 50, 3)
            max_diff = max(max_diff, float(np.abs(ev - pts[k]).max()))
        t_geomdl = (time.perf_counter() - t) * len(s) / count
    # Whole 9x14 estimates: thesis patches (build + 9x9-per-patch mesh) and the GP.
    t = time.perf_counter()
    for _ in range(reps):
        fit_bezier_surface(p, n, L, I).mesh(9)
    t_thesis = (time.perf_counter() - t) / reps
    gp_reps = 2 if quick else 5
    t = time.process_time()
    for _ in range(gp_reps):
        gp = fit_gp_surface(p, n)
    t_gp = (time.process_time() - t) / gp_reps
    t = time.perf_counter()
    for _ in range(gp_reps):
        fit_gp_surface(p, n, hyper=gp.hyper)
    t_gp_fixed = (time.perf_counter() - t) / gp_reps
    rows += incremental_speed(p, n, quick)
    rows.append(dict(name="surface.speed.104_patches_50x50_ours", value=1e3 * t_ours, unit="ms",
                     note="build 104 patches from 9x14 contacts and evaluate 50x50 each"))
    rows.append(dict(name="surface.speed.104_patches_50x50_geomdl", value=1e3 * t_geomdl,
                     unit="ms", note=f"geomdl 5.4 BSpline.Surface, same nets; max |diff| "
                     f"{max_diff:.2g} m" + (" (8 patches timed, scaled)" if quick else "")))
    ratio = t_geomdl / t_ours
    rows.append(dict(name="surface.speed.ratio_vs_geomdl", value=ratio, unit="x", target=">= 50",
                     passed=bool(ratio >= 50)))
    rows.append(dict(name="surface.speed.9x14_thesis_estimate", value=1e3 * t_thesis, unit="ms",
                     target="<= 20", passed=bool(t_thesis <= 0.020),
                     note="fit_bezier_surface + 9x9-per-patch welded mesh"))
    rows.append(dict(name="surface.speed.9x14_gp_estimate", value=1e3 * t_gp, unit="ms",
                     target="<= 20", passed=bool(t_gp <= 0.020),
                     note="CPU; fit_gp_surface with the hyperparameter search (64-contact subset)"))
    rows.append(dict(name="surface.speed.9x14_gp_fixed_hyper", value=1e3 * t_gp_fixed, unit="ms",
                     target="<= 20", passed=bool(t_gp_fixed <= 0.020),
                     note="fit_gp_surface with given hyperparameters (a refit per new contact)"))
    return rows


def incremental_speed(p, n, quick: bool) -> list[dict]:
    """The incremental GP: one contact's update at 126 contacts (extend the factor + the new
    posterior's weights), a whole 9x14 survey through GPTracker, and ``palpate estimate``'s
    library call on a 20x20 survey (400 noisy contacts) against ``thesis-highest``. CPU time
    (``time.process_time``) besides wall time: the machine is shared."""
    import tempfile
    from pathlib import Path

    from palpate.app.estimate import estimate_file

    rows = []
    reps = 20 if quick else 100
    gp = fit_gp_surface(p, n)
    cpu = wall = 0.0
    for _ in range(reps):
        state = GPState(gp.hyper, plane_mean(p[:-1], n[:-1]), capacity=len(p))
        state.add(p[:-1], n[:-1])
        t, c = time.perf_counter(), time.process_time()
        state.add(p[-1], n[-1])
        state.surface()
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
    rows.append(dict(name="surface.speed.gp_update_one_contact_at_126", value=1e3 * cpu / reps,
                     unit="ms", target="<= 2", passed=bool(cpu / reps <= 0.002),
                     note=f"CPU; wall {1e3 * wall / reps:.2f} ms; GPState.add + surface()"))
    t, c = time.perf_counter(), time.process_time()
    tracker = GPTracker()
    for k in range(len(p)):
        tracker.extend(p[k], n[k])
    rows.append(dict(name="surface.speed.gp_tracker_9x14_survey", value=time.process_time() - c,
                     unit="s", note=f"CPU for all 126 updates; wall {time.perf_counter() - t:.2f} "
                     f"s; {tracker.searches} hyperparameter searches"))
    surf = truth_surfaces.get_surface("convex_peak")
    P, N = surf.probe_grid(20, 20)
    p20, n20 = noisy_contacts(P.reshape(-1, 3), N.reshape(-1, 3), np.random.default_rng(7))
    L, I = np.meshgrid(np.arange(20), np.arange(20), indexing="ij")
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "contacts.csv"
        write_contacts(path, COLUMNS, ([int(a), int(b), *q, *m] for a, b, q, m in
                                       zip(L.ravel(), I.ravel(), p20, n20)))
        for method in ("thesis-highest", "gp"):
            t, c = time.perf_counter(), time.process_time()
            estimate_file(contacts=path, out=Path(tmp) / method, method=method)
            times[method] = (time.process_time() - c, time.perf_counter() - t)
    ratio = times["gp"][0] / times["thesis-highest"][0]
    rows.append(dict(name="surface.speed.20x20_estimate_gp_over_thesis", value=ratio, unit="x",
                     target="<= 2", passed=bool(ratio <= 2.0),
                     note=f"estimate_file CPU gp {times['gp'][0]:.2f} s / thesis-highest "
                     f"{times['thesis-highest'][0]:.2f} s (wall {times['gp'][1]:.2f} / "
                     f"{times['thesis-highest'][1]:.2f} s)"))
    return rows


def targets(table, agg, names, grids, calib):
    rows = []
    # 1. Guarded thesis (each mid rule) never worse than linear interpolation, per case.
    for rule in ("highest", "m1", "m2", "m3", "m4"):
        worst, where = 0.0, ""
        for (s, g, noise, m), v in table.items():
            if m != f"thesis-{rule}":
                continue
            r = v["rmse_mm"] / max(table[(s, g, noise, "linear")]["rmse_mm"], 1e-12)
            if r > worst:
                worst, where = r, f"{s} {g} {noise}"
        rows.append(dict(name=f"surface.thesis-{rule}_over_linear_worst", value=worst, unit="ratio",
                         target="<= 1", passed=bool(worst <= 1.0), note=f"worst case: {where}"))
    # 2. GP beats every baseline at every grid and noise level (mean RMSE over the set).
    worst, where = 0.0, ""
    for g in grids:
        gname = f"{g[0]}x{g[1]}"
        for noise in ("none", "0.5mm/3deg"):
            best = min(agg[(gname, noise, b)]["rmse_mm"] for b in BASELINES + THESIS)
            r = agg[(gname, noise, "gp")]["rmse_mm"] / best
            if r > worst:
                worst, where = r, f"{gname} {noise}"
    rows.append(dict(name="surface.gp_over_best_other_worst", value=worst, unit="ratio",
                     target="< 1", passed=bool(worst < 1.0),
                     note=f"mean RMSE over the set, worst grid/noise: {where}"))
    wins = total = 0
    for (s, g, noise, m), v in table.items():
        if m == "gp":
            total += 1
            wins += all(v["rmse_mm"] < table[(s, g, noise, b)]["rmse_mm"] for b in BASELINES)
    rows.append(dict(name="surface.gp_beats_point_baselines_cases", value=wins / max(total, 1),
                     unit="fraction", target="1", passed=bool(wins == total),
                     note=f"{wins} of {total} (surface, grid, noise) cases"))
    # 3. GP at 5x5 vs the best point-only baseline at 9x9.
    if (5, 5) in grids and (9, 9) in grids:
        for noise in ("none", "0.5mm/3deg"):
            gp5 = agg[("5x5", noise, "gp")]["rmse_mm"]
            base9 = min(agg[("9x9", noise, b)]["rmse_mm"] for b in BASELINES)
            rows.append(dict(name=f"surface.gp5x5_over_baseline9x9[{noise}]", value=gp5 / base9,
                             unit="ratio", target="<= 1", passed=bool(gp5 <= base9),
                             note=f"gp 5x5 {gp5:.3f} mm vs best point-only 9x9 {base9:.3f} mm"))
    # Headline RMSE figures.
    for g in grids:
        gname = f"{g[0]}x{g[1]}"
        for noise in ("none", "0.5mm/3deg"):
            for m in ("gp", "thesis-highest", "thesis-literal-highest", "linear", "rbf_tps",
                      "bed_mesh"):
                rows.append(dict(name=f"surface.rmse.{gname}.{noise}.{m}",
                                 value=agg[(gname, noise, m)]["rmse_mm"], unit="mm"))
    # Conservative modes.
    for m in UPPER:
        below = max(agg[(f"{g[0]}x{g[1]}", "0.5mm/3deg", m)]["below"] for g in grids)
        rows.append(dict(name=f"surface.conservative.{m}.below_truth_worst", value=below,
                         unit="fraction", target="<= 0.05", passed=bool(below <= 0.05),
                         note="noisy contacts, worst grid, mean over the set"))
    for m in UPPER:
        margin = max(agg[(f"{g[0]}x{g[1]}", "0.5mm/3deg", m)]["bias_mm"] for g in grids)
        rows.append(dict(name=f"surface.conservative.{m}.mean_margin_worst", value=margin,
                         unit="mm", note="mean height above the truth, noisy contacts, worst grid"))
    if calib:
        rows.append(dict(name="surface.conservative.thesis_offset_p95",
                         value=1e3 * calib["thesis_offset_p95"], unit="mm",
                         note="95th percentile of truth - thesis-highest, noisy contacts "
                         "(calibrates BezierSurface.CONSERVATIVE_OFFSET_M)"))
        rows.append(dict(name="surface.conservative.gp_k_p95", value=calib["gp_k_p95"],
                         unit="sigma", note="95th percentile of (truth - mean) / std, noisy "
                         "contacts (calibrates GPSurface.CONSERVATIVE_K)"))
    return rows


def format_table(agg, grids, markdown=False):
    cols = METHODS + UPPER
    lines = []
    for noise in ("none", "0.5mm/3deg"):
        head = ["grid"] + list(cols)
        if markdown:
            lines.append(f"\nRMSE / max error [mm] / fraction below truth, noise {noise}, mean "
                         "over the surfaces (max: worst surface):\n")
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "---|" * len(head))
        else:
            lines.append(f"noise {noise}: RMSE mm / max mm / below")
            lines.append("  ".join(f"{h:>22}" for h in head))
        for g in grids:
            gname = f"{g[0]}x{g[1]}"
            cells = [gname] + [
                "{:.3f} / {:.2f} / {:.2f}".format(agg[(gname, noise, m)]["rmse_mm"],
                                                  agg[(gname, noise, m)]["max_mm"],
                                                  agg[(gname, noise, m)]["below"])
                if (gname, noise, m) in agg else "" for m in cols]
            lines.append(("| " + " | ".join(cells) + " |") if markdown
                         else "  ".join(f"{c:>22}" for c in cells))
    return "\n".join(lines)


def format_per_surface(table, names, grids, markdown=True):
    out = ["\n| surface | grid | noise | gp | thesis-highest | thesis-literal-highest | linear | "
           "clough_tocher | rbf_tps | bed_mesh |", "|" + "---|" * 10]
    for s in names:
        for g in grids:
            gname = f"{g[0]}x{g[1]}"
            for noise in ("none", "0.5mm/3deg"):
                vals = [table[(s, gname, noise, m)]["rmse_mm"] for m in
                        ("gp", "thesis-highest", "thesis-literal-highest", "linear",
                         "clough_tocher", "rbf_tps", "bed_mesh")]
                out.append(f"| {s} | {gname} | {noise} | " + " | ".join(f"{v:.3f}" for v in vals)
                           + " |")
    return "\n".join(out)


def thesis_vs_linear(quick: bool) -> list[tuple]:
    """Target 1 alone (no GP, minutes instead of the full run): per guarded mid rule, the worst
    RMSE ratio to griddata linear over (surface, grid, noise), scored like :func:`accuracy`."""
    names = _surface_names(quick)
    seeds = 2 if quick else SEEDS
    guarded = [m for m in THESIS if "literal" not in m]
    worst = {m: (0.0, "") for m in guarded}
    for name in names:
        surf = truth_surfaces.get_surface(name)
        qx, qy, zt = _scoring_grid(surf)
        for lines, points in (((5, 5), (9, 9)) if quick else GRIDS):
            p0, n0, L, I = _exact_contacts(surf, lines, points)
            for noise in ("none", "0.5mm/3deg"):
                acc = defaultdict(list)
                for seed in ([None] if noise == "none" else range(seeds)):
                    p, n = _contacts(p0, n0, seed)
                    est = estimate_all(p, n, L, I, qx, qy, methods=THESIS + BASELINES)
                    common = _common_region(zt, est)
                    for m, z in est.items():
                        ok = common & np.isfinite(z)
                        acc[m].append(np.sqrt(np.mean((z[ok] - zt[ok]) ** 2)))
                for m in guarded:
                    r = np.mean(acc[m]) / np.mean(acc["linear"])
                    if r > worst[m][0]:
                        worst[m] = (r, f"{name} {lines}x{points} {noise}: "
                                       f"{1e3 * np.mean(acc[m]):.3f} vs "
                                       f"{1e3 * np.mean(acc['linear']):.3f} mm")
    return [(m, *worst[m]) for m in guarded]


CAL_SURFACES = ("convex_peak", "concave_dip", "many_bumps", "cylinder", "ycb_cracker_box")
HELD_OUT_SURFACES = ("waves", "curved_ramp", "sphere_cap", "peanut", "ycb_soup_can",
                     "ycb_mustard_bottle")
CAL_SEEDS = (0, 1, 2)
HELD_OUT_SEEDS = (5, 6, 7)


def _conservative_cases(names, seeds):
    """(grid, noise, truth - mean, std, sigma_p) of the GP on every case (40 x 40 scoring grid
    of :func:`accuracy`)."""
    cases = []
    for name in names:
        surf = truth_surfaces.get_surface(name)
        qx, qy, zt = _scoring_grid(surf)
        ok = np.isfinite(zt)
        for lines, points in GRIDS:
            p0, n0, _, _ = _exact_contacts(surf, lines, points)
            for seed in (None,) + tuple(seeds):
                p, n = _contacts(p0, n0, seed)
                gp = fit_gp_surface(p, n)
                z, s = gp.height_and_std(qx, qy)
                cases.append((f"{lines}x{points}", "none" if seed is None else "noisy",
                              zt[ok] - z[ok], s[ok], gp.hyper.sigma_p_m))
        print(f"# conservative: {name} done", file=sys.stderr, flush=True)
    return cases


def _below_and_margin(cases, k, beta):
    """Per (grid, noise): mean over cases of the fraction below the truth and of the margin
    (upper - truth) [mm] of mean + k sqrt(std^2 + (beta sigma_p)^2)."""
    acc = defaultdict(list)
    for grid, noise, d, s, sp in cases:
        u = k * np.sqrt(s * s + (beta * sp) ** 2)
        acc[(grid, noise)].append((np.mean(d > u), 1e3 * np.mean(u - d)))
    return {key: tuple(np.mean(v, axis=0)) for key, v in acc.items()}


def conservative_calibration(fit: bool = False) -> list[str]:
    """Calibrate (``fit``: search k, beta on the calibration set for the smallest mean margin
    with every grid and noise level at <= 5 % below) and check the GP's conservative mode on
    held-out surfaces and seeds. Returns printable lines."""
    from palpate.systems.gp_surface import GPSurface

    cal = _conservative_cases(CAL_SURFACES, CAL_SEEDS)
    k, beta = GPSurface.CONSERVATIVE_K, GPSurface.CONSERVATIVE_NOISE_FRACTION
    if fit:
        best = None
        for kk in np.arange(2.0, 6.01, 0.25):
            for bb in np.arange(0.0, 1.51, 0.1):
                r = _below_and_margin(cal, kk, bb)
                if max(v[0] for v in r.values()) <= 0.05:
                    m = float(np.mean([v[1] for v in r.values()]))
                    if best is None or m < best[0]:
                        best = (m, float(kk), float(bb))
        if best is not None:
            k, beta = best[1], best[2]
    held = _conservative_cases(HELD_OUT_SURFACES, HELD_OUT_SEEDS)
    lines = [f"k = {k:g}, beta = {beta:g}"]
    for title, cases in (("calibration set", cal), ("held-out surfaces and seeds", held)):
        r = _below_and_margin(cases, k, beta)
        lines.append(title + ": " + ", ".join(
            f"{g} {nz}: {100 * v[0]:.1f} % below, margin {v[1]:.2f} mm"
            for (g, nz), v in sorted(r.items())))
    return lines


_LAST = {}


#: Surfaces of the local-experts rows (issue 37): a smooth one and two with fine relief.
LOCAL_GP_SURFACES = ("convex_peak", "many_bumps", "waves")


def local_gp(quick: bool) -> list[dict]:
    """The local-experts GP (systems/gp_local.py) against the exact GP: RMSE of both at 20x20
    noisy contacts (forced local: 8 tiles), the local GP at 50x50 (2,500 contacts, where it is
    chosen automatically) against the exact at 20x20, and fit CPU times at 5x5 (exact), 20x20
    (exact) and 50x50 (local). Fit = hyperparameter search + factors; CPU by process_time."""
    from palpate.systems import gp_local
    from palpate.systems.gp_surface import fit_gp_surface

    rows = []
    names = LOCAL_GP_SURFACES[:2] if quick else LOCAL_GP_SURFACES
    seeds = (1,) if quick else (1, 2, 3)
    ratio_worst, dense_worst = 0.0, 0.0
    t_fit = {25: [], 400: [], 2500: []}
    for name in names:
        surf = truth_surfaces.get_surface(name)
        qx, qy, zt = _scoring_grid(surf)
        for seed in seeds:
            rmse = {}
            for side in (5, 20, 50):
                p0, n0, _, _ = _exact_contacts(surf, side, side)
                p, n = _contacts(p0, n0, seed)
                t0 = time.process_time()
                g = fit_gp_surface(p, n)
                t_fit[side * side].append(time.process_time() - t0)
                rmse[side] = float(np.sqrt(np.mean((g.height(qx, qy) - zt) ** 2)))
                if side == 20:
                    local = gp_local.fit_local_gp_surface(p, n)
                    rmse["local20"] = float(np.sqrt(np.mean((local.height(qx, qy) - zt) ** 2)))
            ratio_worst = max(ratio_worst, rmse["local20"] / rmse[20])
            dense_worst = max(dense_worst, rmse[50] / rmse[20])
    where = f"{', '.join(names)}, noise seeds {seeds}, 0.5 mm / 3 deg"
    rows.append(dict(name="surface.gp_local.rmse_vs_exact_400_worst", value=ratio_worst,
                     unit="x", target="<= 1.10", passed=bool(ratio_worst <= 1.10),
                     note=f"local / exact GP RMSE at 20x20, worst case; {where}"))
    rows.append(dict(name="surface.gp_local.rmse_2500_vs_exact_400_worst", value=dense_worst,
                     unit="x", target="<= 1", passed=bool(dense_worst <= 1.0),
                     note=f"50x50 (local, automatic) / 20x20 (exact) RMSE, worst case; {where}"))
    med = {k: float(np.median(v)) for k, v in t_fit.items()}
    for k, v in med.items():
        rows.append(dict(name=f"surface.gp_fit_cpu_{k}", value=v, unit="s",
                         note=f"fit_gp_surface CPU, median over {where}"
                              + (" (local experts)" if k > gp_local.EXACT_LIMIT else "")))
    rows.append(dict(name="surface.gp_fit_cpu_2500_over_25", value=med[2500] / med[25],
                     unit="x", target="<= 25", passed=bool(med[2500] / med[25] <= 25),
                     note="the fit alone (not palpate estimate end to end: its quality pass and "
                          "mesh std are issue 32's)"))
    return rows


def run(quick: bool) -> list[dict]:
    table, names, grids, calib = accuracy(quick)
    agg = aggregate(table, names, grids)
    _LAST.update(table=table, agg=agg, names=names, grids=grids)
    print(format_table(agg, grids), file=sys.stderr)
    rows = targets(table, agg, names, grids, calib)
    rows += speed(quick)
    rows += local_gp(quick)
    return rows


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    if "--conservative" in sys.argv:
        for line in conservative_calibration(fit="--fit" in sys.argv):
            print(line)
        sys.exit(0)
    if "--thesis-vs-linear" in sys.argv:
        for m, ratio, where in thesis_vs_linear(quick):
            print(f"{m:<16} worst RMSE / linear {ratio:.3f}  ({where})")
        sys.exit(0)
    rows = run(quick)
    for r in rows:
        ok = {True: "yes", False: "NO", None: ""}[r.get("passed")]
        print(f"{r['name']:<58} {r['value']:>10.4g} {r['unit']:<8} {r.get('target', ''):<8} {ok}"
              f"  {r.get('note', '')}")
    if "--markdown" in sys.argv:
        print(format_table(_LAST["agg"], _LAST["grids"], markdown=True))
        print(format_per_surface(_LAST["table"], _LAST["names"], _LAST["grids"]))
