"""What a simulated survey leaves behind: metrics against the truth, streams, figures, replay.

The library under ``palpate simulate`` (and the benchmarks and sweeps): :func:`write_outputs`
writes a whole survey directory atomically (the metrics of :mod:`palpate.app.survey_metrics`,
the streams of :mod:`palpate.io.streams`, the report's figures, the replay, the MCAP), and
:func:`simulate_survey` runs one survey and writes it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from palpate.app import error_maps, report, surface_figures
from palpate.app.follow_up_report import plot_follow_ups
from palpate.app.mesh_std import mesh_std_support
from palpate.app.survey_metrics import drop_points, patches_and_mesh, survey_metrics
from palpate.diagrams.station import station_surface
from palpate.diagrams.survey import run_survey
from palpate.fileio import atomic_output_dir
from palpate.io.contacts import COLUMNS, contacts_text
from palpate.io.mcap import write_survey_mcap
from palpate.io.replay import (TRUTH_SURFACE_PATH, add_survey_overlays, control_points_of,
                               frame_region, show_through, write_replay)
from palpate.io.streams import write_streams
from palpate.mesh_io import obj_bytes, ply_bytes
from palpate.outputs import check_output_dir, check_written_by, output_lock
from palpate.systems.pad_model import TRUTH_COLUMNS
from palpate.systems.probe_controller import quat_to_R
from palpate.systems.probe_state import Phase

TOOL = "palpate simulate"
"""The command recorded in a simulated survey directory's manifest."""


def simulate_survey(*, scenario, out, method: str, meshcat=None, progress=None,
                    calibration=None, plan=None):
    """Run the survey diagram of ``scenario`` against the simulated station and write every
    output into ``out`` (atomically). Returns ``(result, metrics)``. ``calibration``: a sensor
    calibration (:mod:`palpate.app.calibration`) applied to the IMU ports. ``plan``: the probes
    to run (palpate.app.preflight.check_survey_plan's verdict; default the scenario's grid)."""
    check_output_dir(out)  # before the survey runs, not after it (nothing would be saved)
    check_written_by(out, TOOL)  # never over a deploy's recorded data (or another command's)
    with output_lock(out, tool=TOOL):
        result = run_survey(scenario, meshcat=meshcat, method=method, progress=progress,
                            calibration=calibration, plan=plan)
        metrics = write_outputs(result, scenario, out, method=method, meshcat=meshcat)
    return result, metrics


SIMULATED_COLUMNS = COLUMNS + ("t", "x_true", "y_true", "z_true", "nx_true", "ny_true",
                               "nz_true", "normal_error_deg", "settle_s", "quality")
"""The columns of a simulated contacts.csv before the truth of the face
(palpate.systems.pad_model.TRUTH_COLUMNS): the record, where the pad really touched and the
surface's normal there, the normal error [deg], the settle time [s] and the quality class."""


def simulated_rows(contacts, p_true, n_true, normal_error_deg, quality, truth=None):
    """(columns, rows) of a simulated contacts.csv: :data:`SIMULATED_COLUMNS` and, with the
    face truth of :func:`palpate.app.survey_metrics.contact_truth`, its columns."""
    columns = SIMULATED_COLUMNS + (TRUTH_COLUMNS if truth is not None else ())
    per = (normal_error_deg if normal_error_deg is not None and len(normal_error_deg)
           == len(contacts) else [float("nan")] * len(contacts))
    rows = []
    for i, c in enumerate(contacts):
        row = [c.line, c.index, *c.p_W, *c.n_W, c.t, *p_true[i], *n_true[i], per[i],
               c.settle_s, str(quality[i])]
        if truth is not None:
            row += [truth[k][i] if k != "patches" else int(truth[k][i]) for k in TRUTH_COLUMNS]
        rows.append(row)
    return columns, rows


def write_outputs(result, scenario, out, *, method: str, meshcat=None) -> dict:
    """Write every output of a survey into ``out`` atomically; returns the metrics."""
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
        # contacts.csv (the one codec, palpate.io.contacts), with the simulator's truth
        (tmp / "contacts.csv").write_text(contacts_text(*simulated_rows(
            contacts, p_true, n_true, cm["normal_error_deg"].get("per_contact"), quality,
            a.get("truth"))), encoding="utf-8")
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
                patches, mesh = patches_and_mesh(p, n, lines, idx, estimate, method)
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
        if metrics.get("follow_up"):       # issue 33: where the follow-ups went
            _warn_on_error("report/follow_ups.png", plot_follow_ups, rep, result,
                           metrics["follow_up"], method=method, region=region,
                           estimate_after=estimate,
                           plane="median" if scenario.survey.adaptive.enabled else "mean")
        metrics["not_written"] = not_written
        mesh_rgb = _warn_on_error("report/error_maps.png", write_error_maps, rep, estimate,
                                  scenario, p, mesh, std=std_function(
                                      estimate, p, quality, drop_points(result), n))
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
    online = [tg for tg in added if not str(getattr(tg, "origin", "")).startswith("follow-up")]
    if online or getattr(result.status.record, "adaptive_log", ()):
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
    try:
        return fn(*args, **kwargs)
    except Exception as error:
        print(f"palpate: warning: {what} not written ({type(error).__name__}: {error})",
              file=sys.stderr)
        return None


def std_function(estimate, p_W, quality, drops, n_W):
    """The survey's one std as a function ``std(X, Y)`` [m] (W): the honest std with its support
    (:func:`palpate.app.survey_metrics.mesh_std_support`), as in surface.ply and metrics.json;
    None without an estimate."""
    if estimate is None or len(p_W) < 2:
        return None

    def std(X, Y):
        X, Y = np.broadcast_arrays(np.asarray(X, float), np.asarray(Y, float))
        v = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        return mesh_std_support(estimate, v, p_W, quality, drops, n_W=n_W)[0].reshape(X.shape)

    return std


def write_error_maps(rep: Path, estimate, scenario, p_W, mesh, *, std=None):
    """``report/error_maps.png`` (height error, normal error, std over the survey region, with
    the probe points; :func:`palpate.app.error_maps.plot_error_maps`) against the scenario's truth
    surface, or ``std_map.png`` when it has none. Returns the estimate mesh's vertex colours on
    the height-error scale of the figure (sRGB, (V, 3)) for the replay, or None."""
    if estimate is None:
        return None
    try:
        surface = station_surface(scenario)
    except Exception:      # a surface without analytic truth: the std map alone
        surface = None
    region = tuple(scenario.survey.region)
    fields = error_maps.error_fields(estimate, region, surface=surface, std=std)
    error_maps.plot_error_maps(rep, estimate, region, p_W, fields=fields)
    if mesh is None or surface is None:
        return None
    v = np.asarray(mesh[0], float)
    err = v[:, 2] - np.asarray(surface.height(v[:, 0], v[:, 1]), float).reshape(-1)
    return error_maps.colors_for(err, error_maps.map_scales(fields)["height_error_m"])
