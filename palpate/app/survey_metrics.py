"""A simulated survey scored against the simulation truth (frame W, SI units; the metrics of
``report/metrics.json``): the contacts' true points and normals, their quality classes, the
estimate's surface errors and uncertainty, the probes' timing."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from palpate.app import report
from palpate.app.follow_up_report import follow_up_metrics
from palpate.diagrams.station import station_surface
from palpate.diagrams.survey import follow_up_budget
from palpate.models.tactile_module import R_ES, TILT_LIMIT
from palpate.systems.bezier import BezierSurface, fit_bezier_surface
from palpate.systems.contact_quality import (DROP_MISS_KINDS, QUALITIES, classify_contacts,
                                             honest_std, press_evidence, support_mask)
from palpate.systems.pad_model import face_truth, truth_classes
from palpate.systems.probe_state import PHASES, Phase
from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays


def _sample_at(t_log: np.ndarray, data: np.ndarray, t: float) -> np.ndarray:
    k = int(np.clip(np.searchsorted(t_log, t - 1e-9), 0, len(t_log) - 1))
    return data[k]


def truth_of_contacts(result, surface, window_s: float = 0.1
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The simulation truth of each contact (all W): where the pad really touched (the
    force-weighted centroid of the contact patches over the last ``window_s`` before the
    record, ``sim_contact_point_W``; the true face centre when not logged), the surface's
    normal there, and the surface's normal under the true face centre.

    A flat pad on a curved surface touches where the surface is tangent to it, which on a
    slope the pad has not fully followed is millimetres from the face centre; the normal the
    module measures is the surface's normal at that touch point.
    """
    n = len(result.contacts)
    p_touch = np.full((n, 3), np.nan)
    n_touch = np.full((n, 3), np.nan)
    n_face = np.full((n, 3), np.nan)
    if "sim_X_WF_true" not in result.logs or n == 0:
        return p_touch, n_touch, n_face
    tF, F = result.logs["sim_X_WF_true"]
    tC, C = result.logs.get("sim_contact_point_W", (None, None))
    for i, c in enumerate(result.contacts):
        face = _sample_at(tF, F, c.t)[:3]
        p_touch[i] = face
        if tC is not None:
            m = (tC > c.t - window_s) & (tC <= c.t + 1e-9) & np.all(np.isfinite(C), axis=1)
            if m.any():
                p_touch[i] = C[m].mean(axis=0)
        if surface is not None:
            n_touch[i] = np.asarray(surface.normal(p_touch[i, 0], p_touch[i, 1]),
                                    float).reshape(3)
            n_face[i] = np.asarray(surface.normal(face[0], face[1]), float).reshape(3)
    return p_touch, n_touch, n_face


def whole_truth(surface, scenario):
    """The true height z(x, y) of everything under the region (W, metres): the surface (object
    or relief) where it is, the table top beside it (a mesh's ray that misses, an analytic
    surface outside the region its solid is built over), NaN only without a table."""
    if surface is None:
        return None
    top = scenario.table.top_z if scenario.table.enabled else float("nan")
    bounded = not hasattr(surface, "placed_mesh") and hasattr(surface, "region")

    def height(x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        z = np.asarray(surface.height(x, y), float).reshape(x.shape)
        if bounded:
            x0, y0, x1, y1 = surface.region
            z = np.where((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1), z, np.nan)
        return np.where(np.isfinite(z), np.maximum(z, top) if np.isfinite(top) else z, top)

    return height


def true_tilts(R_WE, R_WF) -> np.ndarray:
    """The pad's true tilt about its gimbal [rad] (N,): the larger of the face normal's two
    angles from the untilted face (z_F = -x_E, models/tactile_module.py), in E's y and z."""
    R_WE = np.asarray(R_WE, float).reshape(-1, 3, 3)
    R_WF = np.asarray(R_WF, float).reshape(-1, 3, 3)
    zE = np.einsum("nji,nj->ni", R_WE, R_WF[:, :, 2])            # z_F in E
    zS = np.einsum("ji,nj->ni", np.asarray(R_ES, float), zE)      # and in S
    c = np.abs(zS[:, 2])          # the face's z axis is -z_S or z_S: the angle from it
    return np.maximum(np.abs(np.arctan2(zS[:, 0], c)), np.abs(np.arctan2(zS[:, 1], c)))


def contact_truth(result, surface, scenario) -> dict | None:
    """The truth of every contact of a simulated survey (W, metres): what the face touched at
    the moment it was recorded (:func:`palpate.systems.pad_model.face_truth` on the logged true
    face pose ``sim_X_WF_true`` against :func:`whole_truth`), the pad's true tilt against its
    stop, the true height at the recorded (x, y), and the truth class
    (:func:`palpate.systems.pad_model.truth_classes`). None without the truth logs."""
    height = whole_truth(surface, scenario)
    if height is None or "sim_X_WF_true" not in result.logs or not result.contacts:
        return None
    tF, F = result.logs["sim_X_WF_true"]
    F = np.array([_sample_at(tF, F, c.t) for c in result.contacts]).reshape(-1, 12)
    if "X_WE" in result.logs:
        tE, E = result.logs["X_WE"]
        E = np.array([_sample_at(tE, E, c.t) for c in result.contacts]).reshape(-1, 12)
        tilt = true_tilts(E[:, 3:].reshape(-1, 3, 3), F[:, 3:].reshape(-1, 3, 3))
    else:
        tilt = np.zeros(len(F))
    truth = face_truth(F[:, :3], F[:, 3:].reshape(-1, 3, 3), height)
    truth["tilt_true_rad"] = tilt
    p = np.array([c.p_W for c in result.contacts], float).reshape(-1, 3)
    truth["z_surface"] = np.asarray(height(p[:, 0], p[:, 1]), float).reshape(-1)
    truth["truth"] = truth_classes(truth, tilt, tilt_limit_rad=TILT_LIMIT)
    return truth


def survey_press_evidence(contacts, probe_log, logs):
    """The :class:`~palpate.systems.contact_quality.PressEvidence` of every contact from a
    survey's streams (``X_WE``, ``pressure_kPa``, ``phase``, ``imu_gyro_S``: what the arm
    measures), None when they are not all there."""
    need = ("X_WE", "pressure_kPa", "phase")
    if logs is None or any(k not in logs or not len(logs[k][0]) for k in need):
        return None
    log = {(r.line, r.index): (r.t_contact, r.t_record) for r in probe_log}
    probes = [log.get((c.line, c.index), (float("nan"), float("nan"))) for c in contacts]
    gyro = logs.get("imu_gyro_S", (None, None))
    return press_evidence(probes, t_z=logs["X_WE"][0], z_E=logs["X_WE"][1][:, 2],
                          t_p=logs["pressure_kPa"][0], p_kPa=logs["pressure_kPa"][1][:, 0],
                          t_phase=logs["phase"][0], phase=logs["phase"][1][:, 0],
                          press_code=Phase.PRESS.code, t_w=gyro[0], w_S=gyro[1])


def contact_qualities(contacts, misses=(), plan=(), probe_log=(), logs=None
                      ) -> tuple[np.ndarray, list]:
    """The quality class of every contact of a survey and why
    (:func:`palpate.systems.contact_quality.classify_contacts`), from what the real arm has
    too: the contacts (their recorded ``tainted``), the dwell's settle flag (``probe_log``),
    where probes found no surface (``misses`` placed by the ``plan``) and, with the survey's
    streams ``logs``, the press of each probe (:func:`survey_press_evidence`)."""
    p, n, _, _ = contacts_to_arrays(contacts)
    where = {(t.line, t.index): (t.x, t.y) for t in plan}
    drops = [where[(m.line, m.index)] for m in misses
             if m.kind in DROP_MISS_KINDS and (m.line, m.index) in where]
    settled = {(r.line, r.index): bool(r.settled) for r in probe_log}
    return classify_contacts(
        p, n, tainted=[getattr(c, "quality", "ok") == "tainted" for c in contacts],
        settled=[settled.get((c.line, c.index), True) for c in contacts],
        drop_xy=np.asarray(drops, float).reshape(-1, 2),
        press=survey_press_evidence(contacts, probe_log, logs))


def drop_points(result) -> np.ndarray:
    """(M, 2) x, y in W [m] of the probes of ``result`` that found no surface."""
    where = {(t.line, t.index): (t.x, t.y) for t in result.plan}
    return np.asarray([where[(m.line, m.index)] for m in result.misses
                       if m.kind in DROP_MISS_KINDS and (m.line, m.index) in where],
                      float).reshape(-1, 2)


def patches_and_mesh(p, n, lines, idx, estimate, method):
    patches = estimate if isinstance(estimate, BezierSurface) else fit_bezier_surface(
        p, n, lines, idx, middle="highest", guard=True)
    samples = 9
    if isinstance(estimate, BezierSurface):
        mesh = estimate.mesh(samples)
    else:
        side = max(2, (samples - 1) * int(max(np.ptp(idx), np.ptp(lines))) + 1)
        mesh = estimate.mesh(side)
    return patches, mesh


def probe_errors(estimate, surface, p_W, n_W) -> dict:
    """Per probe, at its recorded (x, y) (W): the raw pad-normal error against the surface's
    normal there, the estimated surface's normal error there, and the estimate's height error
    there (estimate - truth) [deg, deg, mm], with their medians / maxima / mean."""
    x, y = p_W[:, 0], p_W[:, 1]
    n_true = np.asarray(surface.normal(x, y), float).reshape(-1, 3)
    raw = report.angle_between_deg(n_W, n_true)
    est = report.angle_between_deg(np.asarray(estimate.normal_at(x, y), float).reshape(-1, 3),
                                   n_true)
    dz = 1e3 * (np.asarray(estimate.height(x, y), float).reshape(-1)
                - np.asarray(surface.height(x, y), float).reshape(-1))

    def stats(v):
        v = np.asarray(v, float)
        f = v[np.isfinite(v)]
        return {"median": float(np.median(f)) if len(f) else float("nan"),
                "max": float(np.max(np.abs(f))) if len(f) else float("nan"),
                "mean": float(np.mean(f)) if len(f) else float("nan"),
                "per_probe": [float(a) for a in v]}

    return {"raw_normal_error_deg": stats(raw), "estimate_normal_error_deg": stats(est),
            "estimate_height_error_mm": stats(dz)}


def survey_complete(result) -> bool:
    """True when every planned probe gave a contact and the survey ended in DONE."""
    return result.status.phase == "DONE" and len(result.contacts) == len(result.plan)


COLLISION_LOOKBACK_S = 3.0
"""How far before a miss or stop a collision record is taken as its cause [s]."""


def _pairs_before(result, t: float) -> list[str]:
    """The non-pad geometry pairs (simulation contact results) that began touching in the
    ``COLLISION_LOOKBACK_S`` before ``t`` and may still be touching: "A touched B" strings."""
    return [f"{c.geometry_a} / {c.geometry_b}" for c in getattr(result, "collisions", ())
            if t - COLLISION_LOOKBACK_S <= c.t <= t + 0.1]


RMSE_FLOOR_MM = 0.15
"""Floor of the reference RMSE in the RMSE ratio (``surface_rmse_ratio_to_true_contacts`` =
RMSE / max(RMSE from the true contacts, this)) [mm]: about the recorded points' median distance
from the true tangent plane (0.14 mm on the default 5x5), the resolution of a contact, below
which a reference measures nothing but the estimator's own rounding. The one definition used by
metrics.json, bench/bench_survey.py and the README's table (tests/test_numbers.py)."""


TOUCH_FORCE_N = 0.02
"""True pad force above which the pad counts as touching (the detector latency's start) [N]."""


def _stats(v) -> dict:
    v = np.asarray([x for x in v if np.isfinite(x)], float)
    if not len(v):
        return {"median": float("nan"), "max": float("nan"), "n": 0}
    return {"median": float(np.median(v)), "max": float(np.max(v)), "n": int(len(v))}


def probe_timing(result) -> dict:
    """How long the probes took (arm time, s): the cycle between consecutive recorded contacts,
    the settle time of each dwell, the approach each probe used and, with the simulation's true
    pad force, the contact detector's latency (first true touch above ``TOUCH_FORCE_N`` before
    the detection, to the detection)."""
    log = tuple(result.status.probe_log)
    records = [r.t_record for r in log]
    out = {"cycle_s": _stats(np.diff(records)) if len(records) > 1 else _stats([]),
           "settle_s": _stats([r.settle_s for r in log]),
           "settled_fraction": (float(np.mean([bool(r.settled) for r in log])) if log
                                else float("nan")),
           "approach": {m: sum(1 for r in log if r.approach == m)
                        for m in ("predicted", "neighbours", "safe height")}}
    lat = []
    if "sim_pad_force_N" in result.logs:
        t, f = result.logs["sim_pad_force_N"]
        touching = np.linalg.norm(f, axis=1) > TOUCH_FORCE_N
        for r in log:
            k = int(np.searchsorted(t, r.t_contact))
            if not np.isfinite(r.t_contact) or k >= len(t) or not touching[min(k, len(t) - 1)]:
                continue
            j = k
            while j > 0 and touching[j - 1]:
                j -= 1
            lat.append(float(r.t_contact - t[j]))
    out["detector_latency_s"] = _stats(lat)
    if "phase" in result.logs and len(records) > 1:
        t, code = result.logs["phase"]
        out["phase_s"] = phase_times(t, code, records)
    return out


def phase_times(t, code, records) -> dict:
    """Where a probe cycle's time goes (issue 37): per controller phase (probe_state.PHASES),
    the median and max seconds it held over the cycles between consecutive recorded contacts
    ``records`` [s]; each sample of the phase log (times ``t`` [s], phase codes ``code``)
    holds until the next."""
    t = np.asarray(t, float).reshape(-1)
    code = np.rint(np.asarray(code, float).reshape(len(t), -1)[:, 0]).astype(int)
    if len(t) < 2:
        return {}
    dt = np.diff(t)
    cycle = np.searchsorted(np.asarray(records, float), t[:-1], side="right") - 1
    inside = (cycle >= 0) & (cycle < len(records) - 1)
    per = np.zeros((len(records) - 1, len(PHASES)))
    ok = inside & (code[:-1] >= 0) & (code[:-1] < len(PHASES))
    np.add.at(per, (cycle[ok], code[:-1][ok]), dt[ok])
    return {name: {"median": float(np.median(per[:, k])), "max": float(np.max(per[:, k]))}
            for k, name in enumerate(PHASES) if np.any(per[:, k] > 0.0)}


def _adaptive_metrics(result, scenario) -> dict | None:
    """The adaptive planner's settings and decisions (None for a grid survey): each decision's
    time [s], reason, target (x, y) in W [m] and predicted RMS error [m]."""
    a = scenario.survey.adaptive
    if not a.enabled:
        return None
    record = result.status.record
    return {"budget": a.budget, "tolerance_m": a.tolerance_m, "seed_grid": list(a.seed_grid),
            "stop": record.adaptive_stop,
            "probes_planned_online": len(record.added),
            "decisions": [{"t_s": float(t), "reason": reason,
                           "target_m": None if xy is None else [float(v) for v in xy],
                           "predicted_rms_m": float(rms)}
                          for t, reason, xy, rms in record.adaptive_log]}


def survey_metrics(result, scenario, *, method: str) -> tuple[dict, dict]:
    """Metrics of a survey against the simulation truth (report/metrics.json), and the arrays
    they came from (p, n, lines, idx, p_true, n_true)."""
    try:
        surface = station_surface(scenario)
    except Exception:      # a surface without analytic truth: metrics without truth columns
        surface = None
    contacts = result.contacts
    p, n, lines, idx = contacts_to_arrays(contacts)
    p_true, n_true, n_face = truth_of_contacts(result, surface)
    truth = contact_truth(result, surface, scenario)
    cm = report.contact_metrics(p, n, p_true, n_true)
    face = report.angle_between_deg(n, n_face) if len(n) else np.zeros(0)
    face = face[np.isfinite(face)]
    cm["normal_error_at_face_centre_deg"] = {
        "median": float(np.median(face)) if len(face) else float("nan"),
        "max": float(np.max(face)) if len(face) else float("nan")}
    region = tuple(scenario.survey.region)
    quality, why = contact_qualities(contacts, result.misses, result.plan,
                                     result.status.probe_log, result.logs)
    estimate = quality_estimate(result, method=method, quality=quality,
                                plane="median" if scenario.survey.adaptive.enabled else "mean")
    cm["quality"] = quality_summary(quality, why, cm["normal_error_deg"].get("per_contact"))
    if truth is not None:
        cm["truth"] = truth_summary(truth, quality, p, n, n_true)
    metrics = {
        "surface_name": (Path(scenario.surface.mesh).name if scenario.surface.mesh
                         else scenario.surface.name),
        "grid": ([] if scenario.survey.adaptive.enabled
                 else [scenario.survey.lines, scenario.survey.points]),
        "adaptive": _adaptive_metrics(result, scenario),
        "region_m": list(region), "seed": scenario.seed, "method": method,
        "probes": {"planned": len(result.plan), "contacts": len(contacts),
                   "misses": len(result.misses),
                   "miss_list": [dict(dataclasses.asdict(m), geometry_pairs=_pairs_before(
                       result, m.t)) for m in result.misses]},
        "final_phase": result.status.phase, "stop_reason": result.status.stop_reason,
        "stop_geometry_pairs": (_pairs_before(result, result.status.phase_t0)
                                if result.status.phase == "STOPPED" else []),
        "complete": survey_complete(result),
        "collisions": [dataclasses.asdict(c) for c in getattr(result, "collisions", ())],
        "contacts": cm,
        "sim_time_s": result.sim_time_s, "wall_time_s": result.wall_time_s,
        "real_time_factor": result.sim_time_s / max(result.wall_time_s, 1e-9),
        "cpu_time_s": getattr(result, "cpu_time_s", float("nan")),
        "real_time_factor_cpu": result.sim_time_s / max(getattr(result, "cpu_time_s",
                                                                float("nan")), 1e-9),
        "max_pressure_excess_kPa": result.status.max_excess_kPa,
        "R_WN": None if result.status.R_WN is None else np.asarray(result.status.R_WN).tolist(),
    }
    metrics["probe_timing"] = probe_timing(result)
    if "sim_pad_force_N" in result.logs:
        f = result.logs["sim_pad_force_N"][1]
        metrics["max_contact_force_N"] = float(np.max(np.linalg.norm(f, axis=1))) if len(f) else 0.0
    else:
        metrics["max_contact_force_N"] = float("nan")
    nan_err = {"rmse_mm": float("nan"), "max_mm": float("nan"), "bias_mm": float("nan"),
               "below_fraction": float("nan"), "coverage": 0.0}
    metrics["surface"] = dict(nan_err)
    metrics["surface_from_true_contacts"] = dict(nan_err)
    if estimate is not None and surface is not None:
        # Against the whole truth in the region: the object and the table beside it (nothing
        # dropped as NaN where the object ends).
        whole = whole_truth(surface, scenario)
        metrics["surface"] = report.surface_errors(estimate.height, whole, region)
        metrics["per_probe"] = probe_errors(estimate, surface, p, n)
        if len(p) >= 4:
            # The same estimator on the true contacts of the same grid: the surface's own point
            # and normal at each recorded (x, y).
            x, y = p[:, 0], p[:, 1]
            p_ref = np.column_stack([x, y, np.asarray(whole(x, y), float).reshape(-1)])
            n_ref = np.asarray(surface.normal(x, y), float).reshape(-1, 3)
            n_ref[~np.all(np.isfinite(n_ref), axis=1)] = (0.0, 0.0, 1.0)   # the table
            ref = estimate_from_arrays(p_ref, n_ref, lines, idx, method=method,
                                       plane="median" if scenario.survey.adaptive.enabled
                                       else "mean")
            metrics["surface_from_true_contacts"] = report.surface_errors(
                ref.height, whole, region)
    metrics["uncertainty"] = (uncertainty_metrics(estimate, whole_truth(surface, scenario),
                                                  region, p, quality,
                                                  drop_points(result))
                              if estimate is not None and surface is not None else None)

    metrics["follow_up"] = follow_up_metrics(       # issue 33 (None: no follow-up planned)
        result, method=method, surface=surface, region=region, estimate_after=estimate,
        budget=follow_up_budget(scenario),
        plane="median" if scenario.survey.adaptive.enabled else "mean")
    r_true = metrics["surface_from_true_contacts"]["rmse_mm"]
    # The ratio's denominator is floored at RMSE_FLOOR_MM: on a plane the true contacts give
    # ~0 mm and the ratio would measure nothing but rounding.
    metrics["surface_rmse_ratio_to_true_contacts"] = (
        metrics["surface"]["rmse_mm"] / max(r_true, RMSE_FLOOR_MM)
        if r_true is not None and np.isfinite(r_true) else float("nan"))
    arrays = {"p": p, "n": n, "lines": lines, "idx": idx, "p_true": p_true, "n_true": n_true,
              "quality": quality, "estimate": estimate, "truth": truth}
    return metrics, arrays


def quality_estimate(result, *, method: str, quality, plane: str = "mean"):
    """The survey's estimate with its contacts' quality: the online estimate when every
    contact is ``ok``, else a fit that leaves ``tainted`` contacts out and takes ``edge`` and
    ``bridged`` ones as :func:`palpate.systems.contact_quality.quality_noise` says (W)."""
    quality = np.asarray(quality).reshape(-1)
    if result.estimate is None or len(quality) < 4 or np.all(quality == "ok"):
        return result.estimate
    p, n, lines, idx = contacts_to_arrays(result.contacts)
    try:
        return estimate_from_arrays(p, n, lines, idx, method=method, quality=quality,
                                    plane=plane)
    except ValueError:        # e.g. no patch left without the tainted contacts
        return result.estimate


#: A contact is bad beyond either (normal error [deg], recorded point off the surface at its
#: (x, y) [m]) and good within both of GOOD_CONTACT (issue 32's scoring).
BAD_CONTACT = (5.0, 1e-3)
GOOD_CONTACT = (2.0, 0.3e-3)


def contact_errors(p_W, n_W, n_true, z_surface) -> tuple[np.ndarray, np.ndarray]:
    """(normal error [deg] against the true normal where the pad touched, |recorded z - the
    true surface at the recorded (x, y)| [m]) per contact (W)."""
    ne = report.angle_between_deg(np.asarray(n_W, float).reshape(-1, 3),
                                  np.asarray(n_true, float).reshape(-1, 3))
    dz = np.abs(np.asarray(p_W, float).reshape(-1, 3)[:, 2] - np.asarray(z_surface, float))
    return np.asarray(ne, float).reshape(-1), dz


def bad_good(p_W, n_W, n_true, z_surface) -> tuple[np.ndarray, np.ndarray]:
    """(bad (N,), good (N,)) by :data:`BAD_CONTACT` and :data:`GOOD_CONTACT`; a contact whose
    normal error is unknown is judged by its point alone."""
    ne, dz = contact_errors(p_W, n_W, n_true, z_surface)
    e = np.where(np.isfinite(ne), ne, 0.0)
    bad = (e > BAD_CONTACT[0]) | (dz > BAD_CONTACT[1])
    good = (e < GOOD_CONTACT[0]) & (dz < GOOD_CONTACT[1])
    return bad, good


def truth_summary(truth: dict, quality, p_W, n_W, n_true) -> dict:
    """metrics.json's ``contacts.truth``: the truth class counts, the labels against them, and
    the bad / good contacts (:func:`bad_good`) labelled not-ok / ok."""
    quality = np.asarray(quality).reshape(-1)
    cls = np.asarray(truth["truth"]).reshape(-1)
    bad, good = bad_good(p_W, n_W, n_true, truth["z_surface"])
    return {"counts": {k: int(np.sum(cls == k)) for k in ("ok", "bridged", "edge", "none")},
            "per_contact": [str(v) for v in cls],
            "label_matches_truth": float(np.mean(cls == quality)) if len(cls) else None,
            "bad": int(bad.sum()), "bad_flagged": int(np.sum(bad & (quality != "ok"))),
            "good": int(good.sum()), "good_ok": int(np.sum(good & (quality == "ok"))),
            "bad_flagged_fraction": float(np.mean(quality[bad] != "ok")) if bad.any() else None,
            "good_ok_fraction": float(np.mean(quality[good] == "ok")) if good.any() else None}


def quality_summary(quality, why, normal_error_deg=None) -> dict:
    """metrics.json's ``contacts.quality``: the count per class, each contact's class and
    reason and, with the truth's per-contact normal errors [deg], their median per class."""
    quality = np.asarray(quality).reshape(-1)
    out = {"counts": {k: int(np.sum(quality == k)) for k in QUALITIES},
           "per_contact": [str(v) for v in quality], "reasons": list(why)}
    if normal_error_deg is not None and len(normal_error_deg) == len(quality):
        e = np.asarray(normal_error_deg, float)
        known = np.isfinite(e)  # a contact without a true normal (off the truth) has no error
        out["normal_error_median_deg"] = {
            k: (float(np.median(e[(quality == k) & known])) if np.any((quality == k) & known)
                else None)
            for k in QUALITIES}
        hi, lo = e > 5.0, e < 2.0
        out["flagged_above_5deg"] = float(np.mean(quality[hi] != "ok")) if hi.any() else None
        out["ok_below_2deg"] = float(np.mean(quality[lo] == "ok")) if lo.any() else None
    return out


def uncertainty_metrics(estimate, surface, region, p_W, quality, drops, n: int = 41) -> dict:
    # ``surface``: the truth, a Surface or a height function z(x, y) (W, metres)
    """How honest the stated std is (simulation truth, W): over the supported part of the
    region (:func:`palpate.systems.contact_quality.support_mask`) the fraction of an n x n
    lattice where the truth lies within mean +- 2 std and +- 3 std (the std of
    :func:`~palpate.systems.contact_quality.honest_std`, and the GP's own for comparison),
    and the supported fraction; None entries for an estimate without a std."""
    x0, y0, x1, y1 = region
    X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n), indexing="ij")
    sup = support_mask(X, Y, p_W, quality, drop_xy=drops)
    zt = np.asarray((surface.height if hasattr(surface, "height") else surface)(X, Y), float)
    m = sup & np.isfinite(zt)
    out = {"supported_fraction": float(m.mean()), "within_2std": None, "within_3std": None,
           "gp_std_within_2std": None}
    if not hasattr(estimate, "std") or not m.any():
        return out
    err = np.abs(np.asarray(estimate.height(X, Y), float) - zt)[m]
    std = honest_std(estimate, X, Y, support=sup)[m]
    out.update(within_2std=float(np.mean(err <= 2 * std)),
               within_3std=float(np.mean(err <= 3 * std)),
               gp_std_within_2std=float(np.mean(err <= 2 * np.asarray(
                   estimate.std(X, Y), float)[m])),
               supported_rmse_mm=float(1e3 * np.sqrt(np.mean(err ** 2))),
               mean_std_mm=float(1e3 * np.mean(std)))
    return out
