"""Slides over a surveyed surface, planned and (on the real arm) recorded as labelled recordings.

- :func:`load_survey_estimate`: a survey directory's contacts (``DIR/contacts.csv``, from
  ``palpate simulate`` or ``palpate deploy``) refitted by the GP estimator, and its region;
- :func:`plan_over_survey`: the slide along x over the region (shrunk by the pad margin), down
  the surface, on the estimate's conservative mode (palpate.systems.slide_plan);
- :func:`record_slides`: ``palpate texture record``. The slide diagram
  (palpate.diagrams.texture) over ``make_station(hardware=True)`` with every safety of
  ``palpate deploy`` (palpate.app.arm_session): the device preflight before any motion, every
  waypoint reachable pointing down (the plan's IK) from the arm's *measured* pose, the lift-off
  of a pad left on the surface, pacing that never races, the force limit through the barometer
  (the slide supervisor lifts straight up and latches), and on any fault or Ctrl-C the arm is
  stopped (``hardware.on_fault``: hold or torque off). Each slide is written as soon as it ends
  (atomically), so a fault loses nothing already recorded.

Frames: W the arm's base (x forward, z up), E the end effector (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np

from palpate.app.arm_session import Pacer, device_preflight, lift_clear
from palpate.app.texture.simulated import recording_from_logs
from palpate.diagrams.hardware_station import close_hardware_station
from palpate.diagrams.hil import check_real_time_rate
from palpate.diagrams.runner import make_simulator, run_until_done
from palpate.diagrams.scenario import load_scenario
from palpate.diagrams.scenario_check import validate
from palpate.diagrams.texture import build_texture_slide, slide_result, slide_time_budget
from palpate.errors import PalpateError, SafetyStop, input_error
from palpate.io.contacts import read_contacts
from palpate.io.recordings import write_recording
from palpate.outputs import recorded_by
from palpate.ports import hold_port
from palpate.systems.slide_plan import SlideConfig, downhill, plan_slide
from palpate.systems.surface_estimator import estimate_from_arrays

PAD_MARGIN_M = 0.005
RECORD_MARGIN_S = 0.4
SPEED_RANGE_MM_S = (2.0, 20.0)
_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def load_survey_estimate(survey, *, where: str = "--survey"):
    """(estimate, region (x0, y0, x1, y1) [m, W]) from ``survey/contacts.csv``."""
    survey = Path(survey)
    if not survey.is_dir():
        raise input_error(f"{str(survey)!r} is not a directory", where=where,
                          fix="give the output directory of palpate deploy or palpate simulate")
    if not (survey / "contacts.csv").is_file():
        raise input_error(f"{str(survey)!r} has no contacts.csv", where=where,
                          fix="run the survey first (palpate deploy --out DIR), or point at it")
    p, n, lines, idx, _ = read_contacts(survey / "contacts.csv")
    region = (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()),
              float(p[:, 1].max()))
    return estimate_from_arrays(p, n, lines, idx, method="gp"), region


def plan_over_survey(estimate, region, *, speed_mm_s: float, depth_mm: float, y=None,
                     force_limit_N: float, q_start, survey_where: str = "--survey"):
    """The slide plan along x over ``region`` (shrunk by PAD_MARGIN_M), downhill, at y (default:
    the region's middle), ``depth_mm`` below the conservative estimate, from ``q_start``."""
    x0, y0, x1, y1 = region
    if x1 - x0 < 2 * PAD_MARGIN_M + 0.01:
        raise input_error(f"the survey spans only x {x0:.3f}..{x1:.3f} m",
                          where=f"{survey_where}/contacts.csv",
                          fix="survey at least 20 mm along x to slide over")
    y = 0.5 * (y0 + y1) if y is None else float(y)
    if not (y0 - 1e-9 <= y <= y1 + 1e-9):
        raise input_error(f"y = {y:.4f} m is outside the survey's y {y0:.4f}..{y1:.4f} m",
                          where="--y", fix="slide inside the surveyed region")
    xa, xb = downhill(estimate, x0 + PAD_MARGIN_M, x1 - PAD_MARGIN_M, y)
    cfg = SlideConfig(speed_m_s=speed_mm_s * 1e-3, press_depth_m=depth_mm * 1e-3,
                      force_limit_N=force_limit_N)
    return plan_slide(estimate, x_start=xa, x_end=xb, y0=y, config=cfg, q_start=q_start)


def check_slide_options(speed_mm_s: float, depth_mm: float) -> None:
    lo, hi = SPEED_RANGE_MM_S
    if not (math.isfinite(speed_mm_s) and lo <= speed_mm_s <= hi):
        raise input_error(f"{speed_mm_s} mm/s is outside {lo:g}-{hi:g} mm/s", where="--speed",
                          fix=f"slide at {lo:g} to {hi:g} mm/s (the 50 Hz barometer resolves the "
                              "finest grating up to 20 mm/s)")
    if not (math.isfinite(depth_mm) and 0.0 <= depth_mm < 3.0):
        raise input_error(f"{depth_mm} mm", where="--depth",
                          fix="press 0 to 3 mm below the estimate (light contact)")


@dataclasses.dataclass
class RecordOptions:
    """What ``palpate texture record`` was asked (SI units noted per field)."""

    survey: Path
    arm_port: str
    sensor_port: str
    label: str
    out: Path
    repeats: int = 1
    session: str | None = None
    speed_mm_s: float = 10.0
    depth_mm: float = 0.5
    y_m: float | None = None
    scenario: str | None = None
    real_time_rate: float = 1.0
    dry_run: bool = False


def _check(opts: RecordOptions) -> None:
    if not _LABEL.match(opts.label):
        raise input_error(f"{opts.label!r} cannot name a folder", where="--label",
                          fix="use letters, digits, '_', '-' or '.', e.g. --label B")
    if opts.session is not None and not _LABEL.match(opts.session):
        raise input_error(f"{opts.session!r} cannot name a folder", where="--session",
                          fix="use letters, digits, '_', '-' or '.', e.g. --session day1")
    if not 1 <= opts.repeats <= 100:
        raise input_error(f"{opts.repeats}", where="--repeats", fix="record 1 to 100 slides")

    check_real_time_rate(opts.real_time_rate)
    check_slide_options(opts.speed_mm_s, opts.depth_mm)


def _scenario(opts: RecordOptions):
    own = opts.survey / "scenario.yaml"
    source = opts.scenario or (str(own) if own.is_file() else None)
    scenario = load_scenario(source)
    scenario.hardware = dataclasses.replace(scenario.hardware, arm_port=opts.arm_port,
                                            sensor_port=opts.sensor_port)
    validate(scenario, where=source or "scenario")
    return scenario


def recording_window(plan) -> tuple[float, float]:
    """The part of a slide a recording keeps [s]: the slide window of the plan widened by
    RECORD_MARGIN_S at both ends (the servos lag their goals: the arm still moves after the plan's
    window ends). The features find the steady slide inside it (palpate.systems.texture_learn)."""
    return plan.window[0] - RECORD_MARGIN_S, plan.window[1] + RECORD_MARGIN_S


def _next_files(folder: Path, n: int) -> list[Path]:
    taken = {p.name for p in folder.glob("slide_*.csv")} if folder.is_dir() else set()
    out, k = [], 0
    while len(out) < n:
        name = f"slide_{k:03d}.csv"
        if name not in taken:
            out.append(folder / name)
        k += 1
    return out


def run_hardware_slide(scenario, plan, *, rate: float):
    """One slide of ``plan`` on the hardware station, paced by palpate.app.arm_session.Pacer;
    returns the TextureRun. Any exception (a fault, Ctrl-C) stops the arm first; the station is
    closed (arm holding) in every case."""
    sd = build_texture_slide(scenario, plan, texture=None, hardware=True,
                             force_limit_N=scenario.survey.force_limit_N)
    arm = sd.station.GetSubsystemByName("dynamixel_arm").arm
    simulator = make_simulator(sd.diagram)
    context = simulator.get_context()
    step = scenario.hardware.control_period_s
    pacer = Pacer(rate)
    wall0 = time.perf_counter()
    try:
        # The one runner: the slide controller ends the run (done, or stopped and lifted).
        run_until_done(simulator, end_time_s=slide_time_budget(sd), step_s=step, pacer=pacer)
    except BaseException:
        arm.stop()  # hold or torque off, whatever raised (KeyboardInterrupt included)
        raise
    finally:
        close_hardware_station(sd.station)
    run = slide_result(sd, context, time.perf_counter() - wall0)
    run.pacing = {"rate": pacer.rate, "slips": pacer.slips, "slipped_s": pacer.slipped_s}
    return run


def record_slides(opts: RecordOptions, *, log=print) -> list[Path]:
    """``palpate texture record`` (module docstring): ``opts.repeats`` slides over the survey's
    estimate, each written to ``out/<label>/[<session>/]slide_NNN.csv`` as it ends. Both
    devices are held for the whole run (one palpate process per port: palpate.fileio)."""
    owner = recorded_by(Path(opts.survey)) if Path(opts.survey).is_dir() else None
    if owner is not None and owner != "palpate deploy":
        raise input_error(f"{opts.survey} holds the outputs of `{owner}`, not a survey of the "
                          "real surface: the arm would slide at heights estimated in "
                          "simulation, not those of the object on its table", where="--survey",
                          fix="survey the real surface first (palpate deploy --out DIR) and give "
                              "that DIR")
    with hold_port(opts.arm_port, opts.sensor_port, what="the device"):
        return _record_slides(opts, log=log)


def _record_slides(opts: RecordOptions, *, log=print) -> list[Path]:
    _check(opts)
    estimate, region = load_survey_estimate(opts.survey)
    scenario = _scenario(opts)
    # Reachability before any motion, from the nominal start (replanned from the measured pose).
    plan_over_survey(estimate, region, speed_mm_s=opts.speed_mm_s, depth_mm=opts.depth_mm,
                     y=opts.y_m, force_limit_N=scenario.survey.force_limit_N,
                     q_start=scenario.servo.q0)
    report = device_preflight(scenario)
    q = np.asarray(report["q_rad"], float)
    plan = plan_over_survey(estimate, region, speed_mm_s=opts.speed_mm_s,
                            depth_mm=opts.depth_mm, y=opts.y_m,
                            force_limit_N=scenario.survey.force_limit_N, q_start=q)
    log(f"preflight: servos {scenario.hardware.joint_ids} answer, q = "
        f"{np.round(q, 3).tolist()} rad; stream {report['stream']['rate_hz']:.0f} Hz; slide "
        f"{plan.length_m * 1e3:.0f} mm at {opts.speed_mm_s:g} mm/s, x {plan.x_start:.4f} -> "
        f"{plan.x_end:.4f} m at y {plan.y0:.4f} m, reachable")
    if opts.dry_run:
        return []
    folder = Path(opts.out) / opts.label / (opts.session or "")
    targets = _next_files(folder, opts.repeats)
    written = []
    lift_clear(scenario, rate=opts.real_time_rate)
    for k, path in enumerate(targets):
        try:
            run = run_hardware_slide(scenario, plan, rate=opts.real_time_rate)
        except PalpateError as error:
            raise SafetyStop(f"{str(error).rstrip('.')}. The arm was stopped; {len(written)} "
                             f"slide(s) recorded so far are safe in {folder}") from error
        if run.phase != "DONE":
            raise SafetyStop(f"slide {k + 1} of {opts.repeats}: {run.stop_reason}; the pad was "
                             f"lifted straight up; {len(written)} slide(s) recorded so far are "
                             f"safe in {folder}; check the survey (--depth smaller)")
        t, cols = recording_from_logs(run.logs, recording_window(plan))
        written.append(write_recording(path, t, cols))
        log(f"slide {k + 1}/{opts.repeats}: {path} ({len(t)} rows, max pressure excess "
            f"{run.max_excess_kPa:.2f} kPa; pacing slips {run.pacing['slips']})")
        q = run.logs["arm_position_measured"][1][-1]
        if k + 1 < len(targets):
            plan = plan_over_survey(estimate, region, speed_mm_s=opts.speed_mm_s,
                                    depth_mm=opts.depth_mm, y=opts.y_m,
                                    force_limit_N=scenario.survey.force_limit_N, q_start=q)
    return written


__all__ = ["PAD_MARGIN_M", "RecordOptions", "SPEED_RANGE_MM_S", "check_slide_options",
           "load_survey_estimate", "plan_over_survey", "record_slides", "run_hardware_slide"]
