"""What a simulated survey leaves behind: metrics against the truth, streams, figures, replay.

The library under ``palpate simulate`` (and the benchmarks and sweeps): :func:`survey_metrics`
scores a :class:`palpate.diagrams.survey.SurveyResult` against the simulation truth (all frame W,
SI units), :func:`write_streams` writes the logged signals as CSV, :func:`write_outputs` writes a
whole survey directory atomically, and :func:`simulate_survey` runs one survey and writes it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np


TOOL = "palpate simulate"
"""The command recorded in a simulated survey directory's manifest."""


def simulate_survey(*, scenario, out, method: str, meshcat=None, progress=None,
                    calibration=None):
    """Run the survey diagram of ``scenario`` against the simulated station and write every
    output into ``out`` (atomically). Returns ``(result, metrics)``. ``calibration``: a sensor
    calibration (:mod:`palpate.app.calibration`) applied to the IMU ports."""
    from palpate.diagrams.survey import run_survey
    from palpate.outputs import check_output_dir, check_written_by, output_lock

    check_output_dir(out)  # before the survey runs, not after it (nothing would be saved)
    check_written_by(out, TOOL)  # never over a deploy's recorded data (or another command's)
    with output_lock(out, tool=TOOL):
        result = run_survey(scenario, meshcat=meshcat, method=method, progress=progress,
                            calibration=calibration)
        metrics = write_outputs(result, scenario, out, method=method, meshcat=meshcat)
    return result, metrics


STREAMS_README = """# Survey streams

One CSV file per device, a header row naming each column with its unit, one row every
{period_ms:g} ms of simulated time (the IMU's rate; sample-and-hold sensors repeat their last
sample between updates). CSV because every tool a robotics user reaches for opens it directly
(PlotJuggler, pandas, MATLAB/Octave, a spreadsheet) without our code; at {period_ms:g} ms a 5x5
survey is a few MB. Frames: W base, E end effector, S sensor (docs/ARCHITECTURE.md).

- `arm.csv`: `t_s`, `q1..q4_measured_rad` (present positions), `q1..q4_command_rad` (goal
  positions sent), `x_E_m,y_E_m,z_E_m` (end effector in W by forward kinematics of the measured
  positions), `phase` (probe controller phase: {phases}).
- `imu.csv`: `t_s`, `ax,ay,az_S_mps2` (accelerometer, specific force in S), `gx,gy,gz_S_radps`
  (gyroscope, w_WS_S), `mx,my,mz_S_uT` (magnetometer).
- `barometer.csv`: `t_s`, `pressure_kPa`, `excess_kPa` (over the detector's tracked baseline),
  `in_contact` (contact detector, 0/1).
- `fusion.csv`: `t_s`, `qw,qx,qy,qz` (Madgwick estimate q_NS, S to the filter's earth frame N,
  NWU); `R_WN` of the alignment is in `../report/metrics.json`.
- `truth.csv` (simulation only): `t_s`, `x_F_m,y_F_m,z_F_m` (true pad-face centre in W),
  `R_WS_00..R_WS_22` (true sensor orientation in W, row-major), `fx,fy,fz_W_N` (contact force on
  the pad in W), `compression_N` (its compressive part along z_S, the barometer's input),
  `x_C_m,y_C_m,z_C_m` (force-weighted centroid of the pad's contact patches in W; NaN when free).
"""


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]) -> None:
    data = np.column_stack([np.asarray(c, float).reshape(len(columns[0]), -1) for c in columns])
    import io

    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    path.write_text(buf.getvalue(), encoding="utf-8")


def write_streams(folder: Path, logs: dict) -> list[str]:
    """Write the logged signals as CSV files (see STREAMS_README); returns the file names."""
    from palpate.diagrams.survey import LOG_PERIOD_S
    from palpate.systems.probe_controller import PHASES

    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def get(name):
        return logs[name] if name in logs else (None, None)

    t, q = get("arm_position_measured")
    _, qc = get("arm_position_command")
    _, X = get("X_WE")
    _, ph = get("phase")
    n = min(len(t), len(qc), len(X), len(ph))
    _write_csv(folder / "arm.csv",
               ["t_s"] + [f"q{i}_measured_rad" for i in range(1, 5)]
               + [f"q{i}_command_rad" for i in range(1, 5)] + ["x_E_m", "y_E_m", "z_E_m", "phase"],
               [t[:n], q[:n], qc[:n], X[:n, :3], ph[:n]])
    written.append("arm.csv")
    t, a = get("imu_accel_S")
    _, g = get("imu_gyro_S")
    _, m = get("imu_mag_S")
    n = min(len(t), len(g), len(m))
    _write_csv(folder / "imu.csv",
               ["t_s", "ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps", "gy_S_radps",
                "gz_S_radps", "mx_S_uT", "my_S_uT", "mz_S_uT"], [t[:n], a[:n], g[:n], m[:n]])
    written.append("imu.csv")
    t, p = get("pressure_kPa")
    _, e = get("pressure_excess_kPa")
    _, c = get("in_contact")
    n = min(len(t), len(e), len(c))
    _write_csv(folder / "barometer.csv", ["t_s", "pressure_kPa", "excess_kPa", "in_contact"],
               [t[:n], p[:n], e[:n], c[:n]])
    written.append("barometer.csv")
    t, qn = get("q_NS")
    _write_csv(folder / "fusion.csv", ["t_s", "qw", "qx", "qy", "qz"], [t, qn])
    written.append("fusion.csv")
    if "sim_X_WF_true" in logs:
        t, F = logs["sim_X_WF_true"]
        _, S = logs["sim_X_WS_true"]
        _, f = logs.get("sim_pad_force_N", (None, np.full((len(t), 3), np.nan)))
        _, cn = logs.get("sim_pad_compression_N", (None, np.full((len(t), 1), np.nan)))
        _, pc = logs.get("sim_contact_point_W", (None, np.full((len(t), 3), np.nan)))
        n = min(len(t), len(S), len(f), len(cn), len(pc))
        _write_csv(folder / "truth.csv",
                   ["t_s", "x_F_m", "y_F_m", "z_F_m"]
                   + [f"R_WS_{i}{j}" for i in range(3) for j in range(3)]
                   + ["fx_W_N", "fy_W_N", "fz_W_N", "compression_N", "x_C_m", "y_C_m", "z_C_m"],
                   [t[:n], F[:n, :3], S[:n, 3:], f[:n], cn[:n], pc[:n]])
        written.append("truth.csv")
    (folder / "README.md").write_text(STREAMS_README.format(
        period_ms=LOG_PERIOD_S * 1e3,
        phases=", ".join(f"{i} {p}" for i, p in enumerate(PHASES))), encoding="utf-8")
    return written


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


def contact_qualities(contacts, misses=(), plan=(), probe_log=()) -> tuple[np.ndarray, list]:
    """The quality class of every contact of a survey and why
    (:func:`palpate.systems.contact_quality.classify_contacts`), from what the real arm has
    too: the contacts (their recorded ``tainted``), the dwell's settle flag (``probe_log``) and
    where probes found no surface (``misses`` placed by the ``plan``)."""
    from palpate.systems.contact_quality import DROP_MISS_KINDS, classify_contacts
    from palpate.systems.surface_estimator import contacts_to_arrays

    p, n, _, _ = contacts_to_arrays(contacts)
    where = {(t.line, t.index): (t.x, t.y) for t in plan}
    drops = [where[(m.line, m.index)] for m in misses
             if m.kind in DROP_MISS_KINDS and (m.line, m.index) in where]
    settled = {(r.line, r.index): bool(r.settled) for r in probe_log}
    return classify_contacts(
        p, n, tainted=[getattr(c, "quality", "ok") == "tainted" for c in contacts],
        settled=[settled.get((c.line, c.index), True) for c in contacts],
        drop_xy=np.asarray(drops, float).reshape(-1, 2))


def drop_points(result) -> np.ndarray:
    """(M, 2) x, y in W [m] of the probes of ``result`` that found no surface."""
    from palpate.systems.contact_quality import DROP_MISS_KINDS

    where = {(t.line, t.index): (t.x, t.y) for t in result.plan}
    return np.asarray([where[(m.line, m.index)] for m in result.misses
                       if m.kind in DROP_MISS_KINDS and (m.line, m.index) in where],
                      float).reshape(-1, 2)


def _patches_and_mesh(p, n, lines, idx, estimate, method):
    from palpate.systems.bezier import BezierSurface, fit_bezier_surface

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
    from palpate.app import report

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
    return out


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
    from palpate.app import report
    from palpate.diagrams.station import station_surface
    from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays

    try:
        surface = station_surface(scenario)
    except Exception:      # a surface without analytic truth: metrics without truth columns
        surface = None
    contacts = result.contacts
    p, n, lines, idx = contacts_to_arrays(contacts)
    p_true, n_true, n_face = truth_of_contacts(result, surface)
    cm = report.contact_metrics(p, n, p_true, n_true)
    face = report.angle_between_deg(n, n_face) if len(n) else np.zeros(0)
    face = face[np.isfinite(face)]
    cm["normal_error_at_face_centre_deg"] = {
        "median": float(np.median(face)) if len(face) else float("nan"),
        "max": float(np.max(face)) if len(face) else float("nan")}
    region = tuple(scenario.survey.region)
    quality, why = contact_qualities(contacts, result.misses, result.plan,
                                     result.status.probe_log)
    estimate = quality_estimate(result, method=method, quality=quality,
                                plane="median" if scenario.survey.adaptive.enabled else "mean")
    cm["quality"] = quality_summary(quality, why, cm["normal_error_deg"].get("per_contact"))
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
        metrics["surface"] = report.surface_errors(estimate.height, surface.height, region)
        metrics["per_probe"] = probe_errors(estimate, surface, p, n)
        if len(p) >= 4:
            # The same estimator on the true contacts of the same grid: the surface's own point
            # and normal at each recorded (x, y).
            x, y = p[:, 0], p[:, 1]
            p_ref = np.column_stack([x, y, np.asarray(surface.height(x, y), float).reshape(-1)])
            n_ref = np.asarray(surface.normal(x, y), float).reshape(-1, 3)
            ref = estimate_from_arrays(p_ref, n_ref, lines, idx, method=method,
                                       plane="median" if scenario.survey.adaptive.enabled
                                       else "mean")
            metrics["surface_from_true_contacts"] = report.surface_errors(
                ref.height, surface.height, region)
    metrics["uncertainty"] = (uncertainty_metrics(estimate, surface, region, p, quality,
                                                  drop_points(result))
                              if estimate is not None and surface is not None else None)
    r_true = metrics["surface_from_true_contacts"]["rmse_mm"]
    # The ratio's denominator is floored at RMSE_FLOOR_MM: on a plane the true contacts give
    # ~0 mm and the ratio would measure nothing but rounding.
    metrics["surface_rmse_ratio_to_true_contacts"] = (
        metrics["surface"]["rmse_mm"] / max(r_true, RMSE_FLOOR_MM)
        if r_true is not None and np.isfinite(r_true) else float("nan"))
    arrays = {"p": p, "n": n, "lines": lines, "idx": idx, "p_true": p_true, "n_true": n_true,
              "quality": quality, "estimate": estimate}
    return metrics, arrays


def quality_estimate(result, *, method: str, quality, plane: str = "mean"):
    """The survey's estimate with its contacts' quality: the online estimate when every
    contact is ``ok``, else a fit that leaves ``tainted`` contacts out and takes ``edge`` and
    ``bridged`` ones as :func:`palpate.systems.contact_quality.quality_noise` says (W)."""
    from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays

    quality = np.asarray(quality).reshape(-1)
    if result.estimate is None or len(quality) < 4 or np.all(quality == "ok"):
        return result.estimate
    p, n, lines, idx = contacts_to_arrays(result.contacts)
    try:
        return estimate_from_arrays(p, n, lines, idx, method=method, quality=quality,
                                    plane=plane)
    except ValueError:        # e.g. no patch left without the tainted contacts
        return result.estimate


def quality_summary(quality, why, normal_error_deg=None) -> dict:
    """metrics.json's ``contacts.quality``: the count per class, each contact's class and
    reason and, with the truth's per-contact normal errors [deg], their median per class."""
    from palpate.systems.contact_quality import QUALITIES

    quality = np.asarray(quality).reshape(-1)
    out = {"counts": {k: int(np.sum(quality == k)) for k in QUALITIES},
           "per_contact": [str(v) for v in quality], "reasons": list(why)}
    if normal_error_deg is not None and len(normal_error_deg) == len(quality):
        e = np.asarray(normal_error_deg, float)
        out["normal_error_median_deg"] = {
            k: (float(np.nanmedian(e[quality == k])) if np.any(quality == k) else None)
            for k in QUALITIES}
        hi, lo = e > 5.0, e < 2.0
        out["flagged_above_5deg"] = float(np.mean(quality[hi] != "ok")) if hi.any() else None
        out["ok_below_2deg"] = float(np.mean(quality[lo] == "ok")) if lo.any() else None
    return out


def uncertainty_metrics(estimate, surface, region, p_W, quality, drops, n: int = 41) -> dict:
    """How honest the stated std is (simulation truth, W): over the supported part of the
    region (:func:`palpate.systems.contact_quality.support_mask`) the fraction of an n x n
    lattice where the truth lies within mean +- 2 std and +- 3 std (the std of
    :func:`~palpate.systems.contact_quality.honest_std`, and the GP's own for comparison),
    and the supported fraction; None entries for an estimate without a std."""
    from palpate.systems.contact_quality import honest_std, support_mask

    x0, y0, x1, y1 = region
    X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n), indexing="ij")
    sup = support_mask(X, Y, p_W, quality, drop_xy=drops)
    zt = np.asarray(surface.height(X, Y), float)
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


def mesh_std_support(estimate, vertices, p_W, quality, drops, *, method: str = "gp",
                     n_W=None):
    """Per-vertex (std_m, support) of a mesh of the estimate (W, metres): the honest std
    (:func:`~palpate.systems.contact_quality.honest_std`; a method without a std takes it from
    the GP on the same contacts and qualities) and 1 where supported, else 0."""
    from palpate.systems.contact_quality import honest_std, support_mask

    v = np.asarray(vertices, float).reshape(-1, 3)
    sup = support_mask(v[:, 0], v[:, 1], p_W, quality, drop_xy=drops)
    source = estimate
    if not hasattr(source, "std"):
        from palpate.systems.surface_estimator import estimate_from_arrays

        n0 = np.zeros(len(p_W), int)
        source = estimate_from_arrays(p_W, n_W, n0, n0, method="gp", quality=quality)
    std = honest_std(source, v[:, 0], v[:, 1], support=sup)
    return np.asarray(std, float), sup.astype(float)


def write_outputs(result, scenario, out, *, method: str, meshcat=None) -> dict:
    """Write every output of a survey into ``out`` atomically; returns the metrics."""
    from palpate.app import report
    from palpate.diagrams.station import station_surface
    from palpate.fileio import atomic_output_dir
    from palpate.io.mcap import write_survey_mcap
    from palpate.io.replay import (TRUTH_SURFACE_PATH, add_survey_overlays, control_points_of,
                                frame_region, show_through, write_replay)
    from palpate.io.meshes import obj_bytes, ply_bytes

    metrics, a = survey_metrics(result, scenario, method=method)
    p, n, lines, idx, p_true, n_true, quality = (a[k] for k in (
        "p", "n", "lines", "idx", "p_true", "n_true", "quality"))
    cm = metrics["contacts"]
    contacts = result.contacts
    region = tuple(scenario.survey.region)
    estimate = a["estimate"]

    # replace: the directory's outputs as a whole (a smaller survey over an earlier one leaves
    # none of the earlier files, e.g. its surface.obj, beside the new contacts).
    with atomic_output_dir(out, replace=True, command=TOOL) as tmp:
        # contacts.csv
        rows = ["line,index,x,y,z,nx,ny,nz,t,x_true,y_true,z_true,nx_true,ny_true,nz_true,"
                "normal_error_deg,settle_s,quality"]
        per = cm["normal_error_deg"].get("per_contact", [float("nan")] * len(contacts))
        for i, c in enumerate(contacts):
            vals = [*c.p_W, *c.n_W, c.t, *p_true[i], *n_true[i], per[i], c.settle_s]
            rows.append(f"{c.line},{c.index}," + ",".join(
                "nan" if not np.isfinite(v) else f"{v:.9g}" for v in vals) + f",{quality[i]}")
        (tmp / "contacts.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
        write_streams(tmp / "streams", result.logs)
        rep = tmp / "report"
        rep.mkdir()
        nets = np.zeros((0, 3, 3, 3))
        mesh = None
        not_written = {}
        if estimate is None or len(contacts) < 4:
            why = f"{len(contacts)} contacts (a surface needs at least 4 on 2 lines)"
            not_written.update({"surface.obj": why, "surface.ply": why, "patches.json": why})
        else:
            try:
                patches, mesh = _patches_and_mesh(p, n, lines, idx, estimate, method)
            except Exception as error:      # e.g. every contact on one line: no patch
                why = f"no surface from these contacts ({type(error).__name__}: {error})"
                not_written.update({"surface.obj": why, "surface.ply": why, "patches.json": why})
            else:
                nets = patches.nets
                comment = f"palpate simulate, method {method}, frame W, metres"
                (tmp / "surface.obj").write_bytes(obj_bytes(mesh[0], mesh[1], comment=comment))
                std, support = mesh_std_support(estimate, mesh[0], p, quality,
                                                drop_points(result), n_W=n)
                (tmp / "surface.ply").write_bytes(ply_bytes(
                    mesh[0], mesh[1], comment=comment + "; std_m: 1-sigma height error [m], "
                    "support: 1 measured, 0 not (docs/surface.md)",
                    properties={"std_m": std, "support": support}))
                (tmp / "patches.json").write_text(json.dumps(patches.to_json(), indent=1)
                                                  + "\n")
        try:
            truth = station_surface(scenario)
        except Exception:      # a surface without analytic truth: figures without it
            truth = None
        not_written.update(_write_figures(rep, result, contacts, nets, p, n, region,
                                          truth=truth, rmse_mm=metrics["surface"]["rmse_mm"],
                                          quality=quality, estimate=estimate))
        metrics["not_written"] = not_written
        mesh_rgb = _warn_on_error("report/error_maps.png", write_error_maps, rep, estimate,
                                  scenario, p, mesh)
        _warn_on_error("survey.mcap", write_survey_mcap, tmp / "survey.mcap", result.logs,
                       contacts, mesh=mesh, mesh_rgb=mesh_rgb, R_WN=result.status.R_WN)
        report.write_metrics(rep / "metrics.json", metrics)
        if meshcat is not None:
            add_survey_overlays(meshcat, p_W=p, n_W=n, control_points=control_points_of(nets),
                                mesh=mesh, mesh_rgb=mesh_rgb, quality=quality)
            if mesh_rgb is not None:   # let the error colours show through the truth surface
                show_through(meshcat, TRUTH_SURFACE_PATH)
            z = float(np.nanmean(p[:, 2])) if len(p) else scenario.table.top_z
            frame_region(meshcat, region, z)
            write_replay(meshcat, tmp / "replay.html")
    return metrics


FIGURES = ("fig5_3_barometer.png", "fig5_4_accelerometer.png", "fig5_5_gyroscope.png",
           "fig5_6_translation.png", "fig5_7_orientation.png", "fig5_8_markers.png",
           "fig5_9_estimation.png")
"""The report's figures (report/), thesis figures 5.3-5.9."""


def _write_figures(rep: Path, result, contacts, nets, p, n, region=None, *, truth=None,
                   rmse_mm=None, quality=None, estimate=None) -> dict:
    """Draw every figure that can be drawn; returns {figure: why it was not drawn}. ``truth``:
    the simulation's truth surface (None: unknown), ``rmse_mm``: the estimate's RMSE against it
    (metrics.json's), ``quality``: one class per contact, ``estimate``: the estimate the run
    reports (default ``result.estimate``)."""
    skipped = {}

    def attempt(names, draw, why_not=None):
        if why_not:
            skipped.update({name: why_not for name in names})
            return
        try:
            draw()
        except Exception as error:     # a figure must never cost the other outputs
            skipped.update({name: f"drawing failed ({type(error).__name__}: {error})"
                            for name in names})

    from palpate.app import surface_figures

    none = "no contact was recorded" if not contacts else None
    attempt(["fig5_8_markers.png"],
            lambda: surface_figures.plot_markers(rep, p, n, nets, quality=quality),
            none)
    estimate = result.estimate if estimate is None else estimate
    attempt(["fig5_9_estimation.png"], lambda: surface_figures.plot_estimate(
        rep, estimate, region, p, truth=truth, rmse_mm=rmse_mm),
            none or (None if estimate is not None and region is not None
                     else "no surface estimate (fewer than 4 contacts on 2 lines)"))
    attempt(list(FIGURES[:5]), lambda: _line_figures(rep, result, contacts), none)
    added = getattr(result.status.record, "added", ())
    if added or getattr(result.status.record, "adaptive_log", ()):
        attempt(["probe_order.png"], lambda: surface_figures.plot_probe_order(
            rep, result.estimate, p, region, seeds=len(result.plan) - len(added),
            title=f"adaptive survey: probe order ({len(p)} contacts)"))
    return skipped


def line_probes(result, line: int) -> np.ndarray:
    """(n, 2) [t_contact, t_record] [s] of the recorded probes of survey line ``line``, in the
    order taken (the probe log; record times alone when a probe is not in it)."""
    log = {(r.line, r.index): (r.t_contact, r.t_record)
           for r in getattr(result.status, "probe_log", ())}
    rows = []
    for c in sorted((c for c in result.contacts if c.line == line), key=lambda c: c.t):
        tc, tr = log.get((c.line, c.index), (c.t, c.t))
        rows.append((tc if np.isfinite(tc) else c.t, tr))
    return np.asarray(rows, float).reshape(-1, 2)


def _line_figures(rep: Path, result, contacts) -> None:
    from palpate.app import report
    from palpate.systems.probe_controller import quat_to_R
    from palpate.systems.probe_state import Phase

    logs = result.logs
    lines = sorted({c.line for c in contacts})
    line = lines[len(lines) // 2]
    probes = line_probes(result, line)
    window = report.line_window(
        probes, phase=logs.get("phase"), move_code=Phase.MOVE.code,
        hold_codes=(Phase.PRESS.code, Phase.DWELL.code, Phase.RETRACT.code))
    streams = {
        "barometer": {"t": logs["pressure_kPa"][0], "pressure_kPa": logs["pressure_kPa"][1][:, 0]},
        "imu": {"t": logs["imu_accel_S"][0], "accel_S": logs["imu_accel_S"][1],
                "gyro_S": logs["imu_gyro_S"][1]},
        "arm": {"t": logs["X_WE"][0], "p_WE": logs["X_WE"][1][:, :3]},
    }
    title = f" (line {line} of {len(lines)}, lines numbered from 0)"
    label = f"line {line}"
    report.plot_line_signals(rep, streams, probes, title=title, window=window, line_label=label)
    tq, q = logs["arm_position_measured"]
    tx = logs["X_WE"][0]
    m = min(len(tq), len(tx))
    pitch_E = np.degrees(q[:m, 1] + q[:m, 2] + q[:m, 3])
    R_WN = result.status.R_WN
    tn, qn = logs["q_NS"]
    if R_WN is not None:
        pitch_S = report.pitch_deg(np.stack([R_WN @ quat_to_R(v) for v in qn[:m]]))
    else:
        pitch_S = np.full(m, np.nan)
    pitch_true = None
    if "sim_X_WS_true" in logs:
        pitch_true = report.pitch_deg(logs["sim_X_WS_true"][1][:m, 3:].reshape(-1, 3, 3))
    streams["arm"] = {"t": tx[:m], "p_WE": logs["X_WE"][1][:m, :3]}
    report.plot_path_and_pitch(rep, streams, probes, pitch_E, pitch_S, pitch_true, title=title,
                               window=window, line_label=label)


def _warn_on_error(what: str, fn, *args, **kwargs):
    """``fn(*args, **kwargs)``; on a failure say so on stderr and go on (None): the survey's
    contacts, estimate and streams matter more than one figure or log."""
    import sys

    try:
        return fn(*args, **kwargs)
    except Exception as error:
        print(f"palpate: warning: {what} not written ({type(error).__name__}: {error})",
              file=sys.stderr)
        return None


def write_error_maps(rep: Path, estimate, scenario, p_W, mesh):
    """``report/error_maps.png`` (height error, normal error, std over the survey region, with
    the probe points; :func:`palpate.app.error_maps.plot_error_maps`) against the scenario's truth
    surface, or ``std_map.png`` when it has none. Returns the estimate mesh's vertex colours on
    the height-error scale of the figure (sRGB, (V, 3)) for the replay, or None."""
    from palpate.app import error_maps
    from palpate.diagrams.station import station_surface

    if estimate is None:
        return None
    try:
        surface = station_surface(scenario)
    except Exception:      # a surface without analytic truth: the std map alone
        surface = None
    region = tuple(scenario.survey.region)
    fields = error_maps.error_fields(estimate, region, surface=surface)
    error_maps.plot_error_maps(rep, estimate, region, p_W, fields=fields)
    if mesh is None or surface is None:
        return None
    v = np.asarray(mesh[0], float)
    err = v[:, 2] - np.asarray(surface.height(v[:, 0], v[:, 1]), float).reshape(-1)
    return error_maps.colors_for(err, error_maps.map_scales(fields)["height_error_m"])
