"""The simulated texture slide over a survey (``palpate texture --survey DIR``, thesis 5.3).

Reads the survey's ``DIR/contacts.csv`` (and ``DIR/report/metrics.json`` for the surface's name
and region when present), refits the surface with the estimator and plans a slide down the
surface over its *conservative* estimate (palpate.systems.slide_plan), then runs it in
simulation on the station with the texture printed on the surface (palpate.diagrams.texture).
The classifier is a nearest centroid on spatial-frequency features, fitted on synthetic slides
(the pure excitation core, noise seeds 1000-1002, at the run's speed) before the run.
:func:`write_outputs` writes, all at once into OUT: ``streams/<T>/*.csv`` (README below),
``recordings/<T>/sim_s<seed>.csv`` (the slide as a recording, palpate.io.recordings),
``spectra/<T>.csv``, ``report/texture.json`` and the figures (palpate.app.texture.plots).
Positions are in W (base frame), IMU streams in S (sensor frame).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from pathlib import Path

import numpy as np

from palpate.app.texture.plots import plot_comparison, plot_run
from palpate.app.texture.record import SPEED_RANGE_MM_S, plan_over_survey, recording_window
from palpate.app.texture.simulated import recording_from_logs
from palpate.diagrams.scenario import load_scenario
from palpate.diagrams.scenario_check import validate
from palpate.diagrams.station import station_surface
from palpate.diagrams.texture import run_texture_slide
from palpate.errors import input_error
from palpate.fileio import atomic_output_dir
from palpate.io.contacts import read_contacts
from palpate.io.recordings import recording_text
from palpate.models.surfaces import SURFACES
from palpate.outputs import claim_output_dir
from palpate.systems.surface_estimator import estimate_from_arrays
from palpate.systems.texture import TEXTURE_NAMES, TEXTURES
from palpate.systems.texture_features import (band_energies, spatial_edges, stream_spectra,
                                              texture_features, train_classifier)

TOOL = "palpate texture"


def check_args(args: argparse.Namespace) -> list[str]:
    """Check the options (raises InputError naming the option); returns the textures to run."""
    name = str(args.texture).strip().upper()
    textures = list(TEXTURE_NAMES) if name == "ALL" else [name]
    if textures[0] not in TEXTURE_NAMES:
        raise input_error(f"no texture named {args.texture!r}", where="--texture",
                          fix="choose one of " + ", ".join(TEXTURE_NAMES) + " or all")
    lo, hi = SPEED_RANGE_MM_S
    if not (math.isfinite(args.speed) and lo <= args.speed <= hi):
        raise input_error(f"{args.speed} mm/s is outside {lo:g}-{hi:g} mm/s", where="--speed",
                          fix=f"slide at {lo:g} to {hi:g} mm/s (the 50 Hz barometer resolves the "
                              "finest grating up to 20 mm/s)")
    if args.seed is not None and args.seed < 0:
        raise input_error(f"{args.seed} is negative", where="--seed", fix="give a seed >= 0")
    if not (math.isfinite(args.depth) and 0.0 <= args.depth < 3.0):
        raise input_error(f"{args.depth} mm", where="--depth",
                          fix="press 0 to 3 mm below the estimate (light contact)")
    if args.survey is None:
        raise input_error("no survey given", where="--survey",
                          fix="give the output directory of palpate simulate (or use an action: "
                              "record, train, classify, evaluate, plates)")
    survey = Path(args.survey)
    if not survey.is_dir():
        raise input_error(f"{str(survey)!r} is not a directory", where="--survey",
                          fix="give the output directory of palpate simulate")
    if not (survey / "contacts.csv").is_file():
        raise input_error(f"{str(survey)!r} has no contacts.csv", where="--survey",
                          fix="run palpate simulate --out DIR first, or point at its output")
    return textures


def load_survey(args: argparse.Namespace):
    """(scenario, estimate, contacts arrays, region) from the survey directory and options."""
    survey = Path(args.survey)
    p, n, lines, idx, _ = read_contacts(survey / "contacts.csv")
    scenario = load_scenario(args.scenario)
    metrics_path = survey / "report" / "metrics.json"
    region = (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()),
              float(p[:, 1].max()))
    if metrics_path.is_file():
        try:
            metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError
            raise input_error(f"cannot be read as JSON ({e})", where=str(metrics_path),
                              fix="rerun the survey or delete the broken file") from None
        name = metrics.get("surface_name") if isinstance(metrics, dict) else None
        if name not in SURFACES:
            raise input_error(f"surface {name!r} has no analytic truth to print a texture on",
                              where=f"{metrics_path} surface_name",
                              fix="survey a named surface, e.g. palpate simulate --surface "
                                  "curved_ramp (thesis surface 5)")
        scenario.surface.name = name
        scenario.surface.mesh = ""
    else:
        truth = (f"mesh {scenario.surface.mesh}" if scenario.surface.mesh
                 else f"surface {scenario.surface.name!r}")
        print(f"palpate texture: {metrics_path} does not exist (not a `palpate simulate` "
              f"survey?): assuming the {truth} of {args.scenario or 'the default scenario'} "
              "is the surface surveyed", file=sys.stderr)
    if args.seed is not None:
        scenario.seed = int(args.seed)
    validate(scenario, where=args.scenario or "scenario")
    estimate = estimate_from_arrays(p, n, lines, idx, method="gp")
    return scenario, estimate, (p, n, lines, idx), region


def plan_from_survey(args, scenario, estimate, region):
    """The slide plan along x over the surveyed region (shrunk by the pad margin), downhill."""
    return plan_over_survey(estimate, region, speed_mm_s=args.speed, depth_mm=args.depth,
                            y=args.y, force_limit_N=scenario.survey.force_limit_N,
                            q_start=scenario.servo.q0, survey_where=str(args.survey))


def run_simulated(args: argparse.Namespace) -> tuple[int, list[str]]:
    """Check, plan, slide over each texture, write the outputs; (exit status, the lines to
    print). Progress goes to stderr as the slides run."""

    textures = check_args(args)
    # Before the slides run, not after (nothing would be saved); never into the survey read
    # (its report/ and streams/ would be replaced) nor another command's directory.
    claim_output_dir(args.out, command=TOOL, inputs=[args.survey, args.scenario])
    scenario, estimate, _, region = load_survey(args)
    plan = plan_from_survey(args, scenario, estimate, region)
    surface = station_surface(scenario)
    print(f"texture: training the classifier on synthetic slides at {args.speed:g} mm/s",
          file=sys.stderr)
    clf = train_classifier(surface, scenario, speeds_m_s=[plan.speed_m_s], x_start=plan.x_start,
                           x_end=plan.x_end, y0=plan.y0)
    results = {}
    for name in textures:
        print(f"texture: sliding over texture {name} ({plan.length_m * 1e3:.0f} mm at "
              f"{args.speed:g} mm/s)", file=sys.stderr)
        res = run_texture_slide(scenario, plan, texture=TEXTURES[name],
                                force_limit_N=scenario.survey.force_limit_N)
        entry = {"run": res, "spectra": None, "prediction": None}
        if res.phase == "DONE":
            entry["spectra"] = stream_spectra(res.streams)
            feats = texture_features(res.streams)
            entry["distances"] = clf.distances(feats[None])[0]
            entry["prediction"] = clf.predict(feats[None])[0]
        results[name] = entry
    summary = write_outputs(args.out, plan, results, clf, scenario)
    status, lines = 0, []
    for name, e in results.items():
        r = e["run"]
        if r.phase != "DONE":
            print(f"texture {name}: safety stop: {r.stop_reason}", file=sys.stderr)
            status = 1
            continue
        s = e["spectra"]
        lines.append(f"texture {name}: predicted {e['prediction']}; dominant spatial frequency "
                     f"pressure {s['pressure'].k_dominant:.0f} /m, accel "
                     f"{s['accel'].k_dominant:.0f} /m, gyro {s['gyro'].k_dominant:.0f} /m "
                     f"(grating {1 / TEXTURES[name].spacing_m:.0f} /m);"
                     f" sim {r.sim_time_s:.1f} s in {r.wall_time_s:.1f} s wall")
    lines.append(f"-> {args.out}/ (report/texture.json, report/*.png, streams/, spectra/); "
                 f"accuracy {summary['accuracy']}")
    return status, lines


# ---- outputs -------------------------------------------------------------------------------------
STREAMS_README = """# Texture slide streams

One folder per texture, CSV files with a header naming each column and its unit; rows at each
sensor's own rate (IMU 100 Hz, barometer 50 Hz). Frames: W base, S sensor (docs/ARCHITECTURE.md).

- `imu.csv`: `t_s`, `ax,ay,az_S_mps2`, `gx,gy,gz_S_radps`, `mx,my,mz_S_uT` (the contract ports,
  texture vibration included).
- `barometer.csv`: `t_s`, `pressure_kPa`.
- `arm.csv`: `t_s`, `q1..q4_measured_rad`, `q1..q4_command_rad`, `phase` (index into
  MOVE, DESCEND, SETTLE, SLIDE, SETTLE_END, LIFT, DONE, STOPPED).
- `truth.csv` (simulation only): `t_s`, `x_F_m,y_F_m,z_F_m` (true face centre),
  `compression_N` (pad force along z_S), `u_m` (texture height under the riding edge, gated),
  `x_m` (pad edge displacement), `theta_rad` (rock angle), `dp_kPa` (pressure added).
"""


def _csv(path: Path, header: list[str], cols: list) -> None:
    n = min(len(c) for c in cols)
    data = np.column_stack([np.asarray(c, float)[:n].reshape(n, -1) for c in cols])
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    path.write_text(buf.getvalue(), encoding="utf-8")


def _write_streams(folder: Path, logs: dict) -> None:
    folder.mkdir(parents=True)
    t, a = logs["imu_accel_S"]
    _csv(folder / "imu.csv", ["t_s", "ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps",
                              "gy_S_radps", "gz_S_radps", "mx_S_uT", "my_S_uT", "mz_S_uT"],
         [t, a, logs["imu_gyro_S"][1], logs["imu_mag_S"][1]])
    tb, pb = logs["pressure_kPa"]
    _csv(folder / "barometer.csv", ["t_s", "pressure_kPa"], [tb, pb])
    tq, q = logs["arm_position_measured"]
    _csv(folder / "arm.csv", ["t_s"] + [f"q{i}_measured_rad" for i in range(1, 5)]
         + [f"q{i}_command_rad" for i in range(1, 5)] + ["phase"],
         [tq, q, logs["arm_position_command"][1], logs["phase"][1]])
    if "sim_X_WF_true" in logs:
        tf, F = logs["sim_X_WF_true"]
        _csv(folder / "truth.csv", ["t_s", "x_F_m", "y_F_m", "z_F_m", "compression_N", "u_m",
                                    "x_m", "theta_rad", "dp_kPa"],
             [tf, F[:, :3], logs["sim_pad_compression_N"][1], logs["sim_texture_state"][1]])


def write_outputs(out, plan, results: dict, clf, scenario) -> dict:
    """Everything into ``out`` atomically; returns the summary written to texture.json."""
    edges = spatial_edges()
    summary = {"plan": plan.to_json(), "seed": scenario.seed,
               "surface": scenario.surface.name, "classifier": clf.to_json(),
               "spatial_band_edges_per_m": edges.tolist(), "runs": {}}
    correct = []
    with atomic_output_dir(out, command=TOOL) as tmp:
        (tmp / "streams").mkdir()
        (tmp / "streams" / "README.md").write_text(STREAMS_README, encoding="utf-8")
        (tmp / "spectra").mkdir()
        rep = tmp / "report"
        rep.mkdir()
        for name, e in results.items():
            r = e["run"]
            _write_streams(tmp / "streams" / name, r.logs)
            # The slide as a recording (palpate.io.recordings): a labelled set of one.
            t_rec, cols = recording_from_logs(r.logs, recording_window(plan))
            (tmp / "recordings" / name).mkdir(parents=True)
            (tmp / "recordings" / name / f"sim_s{scenario.seed}.csv").write_text(
                recording_text(t_rec, cols), encoding="utf-8")
            entry = {"phase": r.phase, "stop_reason": r.stop_reason,
                     "max_pressure_excess_kPa": r.max_excess_kPa,
                     "pressure_baseline_kPa": r.baseline_kPa, "sim_time_s": r.sim_time_s,
                     "wall_time_s": r.wall_time_s,
                     "grating_spatial_frequency_per_m": 1.0 / TEXTURES[name].spacing_m}
            if "sim_pad_compression_N" in r.logs:
                tc, c = r.logs["sim_pad_compression_N"]
                w = (tc >= r.streams.window[0]) & (tc <= r.streams.window[1])
                entry["slide_force_N"] = {"mean": float(c[w].mean()), "min": float(c[w].min()),
                                          "max": float(c[w].max())}
            if e["spectra"] is not None:
                sp = e["spectra"]
                rows, header = [], ["stream", "f_Hz", "k_per_m", "psd"]
                for sname, s in sp.items():
                    rows += [f"{sname},{f:.6g},{k:.6g},{p:.6g}" for f, k, p in zip(s.f, s.k, s.P)]
                (tmp / "spectra" / f"{name}.csv").write_text(
                    ",".join(header) + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
                entry["streams"] = {
                    sname: {"f_dominant_Hz": s.f_dominant, "k_dominant_per_m": s.k_dominant,
                            "band_energies": band_energies(s.k, s.P * plan.speed_m_s,
                                                           edges).tolist()}
                    for sname, s in sp.items()}
                entry["predicted"] = e["prediction"]
                entry["centroid_distances"] = dict(zip(clf.classes_,
                                                       map(float, e["distances"])))
                correct.append(e["prediction"] == name)
                plot_run(rep / f"{name}_spectra.png", name, r.streams, sp)
            summary["runs"][name] = entry
        summary["accuracy"] = (f"{sum(correct)}/{len(correct)}" if correct else "n/a")
        if len(results) > 1:
            plot_comparison(rep, {n: e for n, e in results.items() if e["spectra"] is not None})
        (rep / "texture.json").write_text(json.dumps(summary, indent=1, default=float) + "\n",
                                          encoding="utf-8")
    return summary


__all__ = ["STREAMS_README", "check_args", "load_survey", "plan_from_survey", "run_simulated",
           "write_outputs"]
