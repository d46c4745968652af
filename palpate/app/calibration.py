"""The module's calibration file and how it is measured (``palpate calibrate``).

The :class:`~palpate.systems.sensor_calibration.Calibration` dataclass (sections ``gyro``,
``magnetometer``, ``barometer``, ``alignment``; see that module for what each holds and the
correction applied) is saved as YAML and read by ``palpate deploy`` and ``palpate simulate``
(``--calibration FILE``). :func:`load_calibration` names the file, the key and the fix for every
mistake; :func:`save_calibration` writes atomically.

:func:`calibrate_sensors` is the procedure, over two small interfaces so it runs the same on the
real arm and in tests: ``move(q)`` (joint goals [rad], returns when settled) and
``record(seconds)`` (the stream's samples: t [s], accel, gyro, mag in the chip frame, pressure).
With the pad in the air:

1. rest at the first pose for ``rest_s``: gyroscope bias (mean), barometer baseline and drift
   (line fit), accelerometer direction;
2. a rotation sequence (:func:`rotation_poses`: joint1 yaw and joint4 pitch over a grid,
   joint2/3 keeping the pad clear of the table): at each pose the mean accelerometer and
   magnetometer; the magnetometer's hard and soft iron by ellipsoid fit over the poses, the
   chip-to-S alignment by Wahba's problem between the measured gravity and the up direction
   forward kinematics predicts (thesis 3.3.4 relates the module and the base link by R_WS).

On a station (:func:`calibrate_in_simulation`, :func:`calibrate_on_arm`) the procedure is one
diagram run through the one runner (:mod:`palpate.diagrams.calibration`: a
:class:`~palpate.systems.pose_sequence.PoseSequencer` visits the segments of
:func:`calibration_segments` and ends the run); :func:`calibration_from_records` then fits.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import yaml

from palpate.app.arm_session import Pacer
from palpate.diagrams.calibration import run_calibration_poses
from palpate.diagrams.hil import check_real_time_rate
from palpate.diagrams.scenario import load_scenario
from palpate.errors import input_error
from palpate.fileio import atomic_write_text, read_user_text
from palpate.models import tactile_module as tm
from palpate.outputs import check_output_file
from palpate.systems.arm_ik import fk_X_WE
from palpate.systems.pose_sequence import PoseSequence
from palpate.systems.sensor_calibration import (SECTIONS, Calibration, barometer_drift,
                                                chip_alignment, fit_ellipsoid, gyro_bias)

__all__ = ["Calibration", "load_calibration", "save_calibration", "calibration_to_yaml",
           "calibrate_sensors", "calibration_from_records", "calibration_segments",
           "rotation_poses", "calibrate_from_options"]


def calibration_to_yaml(cal: Calibration) -> str:
    return ("# palpate tactile-module calibration (docs/module.md); frames: C chip, S pad\n"
            + yaml.safe_dump(dataclasses.asdict(cal), sort_keys=False))


def save_calibration(cal: Calibration, path) -> Path:
    path = Path(path)
    atomic_write_text(path, calibration_to_yaml(cal))
    return path


def _field(where: str, key: str, value, default):
    """Check one value against the type of its default; return it converted."""
    fix_list = "a list of 3 numbers"
    if isinstance(default, list) and default and isinstance(default[0], list):
        ok = (isinstance(value, list) and len(value) == 3 and all(
            isinstance(r, list) and len(r) == 3 and all(_number(x) for x in r) for r in value))
        if not ok:
            raise input_error(f"{key} is {value!r}", where=where,
                              fix="write a 3x3 matrix as 3 lists of 3 numbers")
        return [[float(x) for x in r] for r in value]
    if isinstance(default, list):
        n = len(default)
        if not (isinstance(value, list) and len(value) == n and all(_number(x) for x in value)):
            raise input_error(f"{key} is {value!r}", where=where,
                              fix=f"write {fix_list if n == 3 else f'a list of {n} numbers'}")
        return [float(x) for x in value]
    if not _number(value):
        raise input_error(f"{key} is {value!r}, not a number", where=where, fix="write a number")
    return float(value)


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_calibration(path) -> Calibration:
    """Read a calibration YAML; every error names the file, the key and the fix. Sections left
    out keep their identity defaults."""
    path = Path(path)
    if not path.is_file():
        raise input_error(f"{path} does not exist", where="--calibration",
                          fix="give a file written by `palpate calibrate --out FILE`")

    text = read_user_text(path, fix="give a file written by `palpate calibrate --out FILE`",
                          max_bytes=16 * 1024 * 1024)  # binary, a pipe, huge: a sentence
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f" line {mark.line + 1}" if mark is not None else ""
        raise input_error(f"not valid YAML ({getattr(error, 'problem', error)})",
                          where=f"{path}{at}", fix="rewrite it, or run palpate calibrate "
                          "again") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise input_error("the file is not a mapping of sections", where=str(path),
                          fix=f"write the sections {', '.join(SECTIONS)}")
    cal = Calibration()
    for name, section in data.items():
        if name not in SECTIONS:
            raise input_error(f"unknown section {name!r}", where=str(path),
                              fix=f"use the sections {', '.join(SECTIONS)}")
        if not isinstance(section, dict):
            raise input_error(f"section {name} is {section!r}", where=f"{path}: {name}",
                              fix="write it as a mapping of keys")
        defaults = SECTIONS[name]()
        values = {}
        for key, value in section.items():
            if not hasattr(defaults, key):
                known = ", ".join(f.name for f in dataclasses.fields(defaults))
                raise input_error(f"unknown key {key!r}", where=f"{path}: {name}",
                                  fix=f"use {known}")
            values[key] = _field(f"{path}: {name}.{key}", f"{name}.{key}", value,
                                 getattr(defaults, key))
        setattr(cal, name, dataclasses.replace(defaults, **values))
    W = np.asarray(cal.magnetometer.soft_iron)
    if np.any(np.linalg.eigvalsh((W + W.T) / 2) <= 0):
        raise input_error("magnetometer.soft_iron is not positive definite", where=str(path),
                          fix="use the matrix palpate calibrate wrote")
    if np.linalg.norm(cal.alignment.q_SC) < 0.5:
        raise input_error(f"alignment.q_SC is {cal.alignment.q_SC}", where=str(path),
                          fix="write a unit quaternion (w, x, y, z)")
    return cal


# -- the procedure -----------------------------------------------------------------------------

def rotation_poses(n_yaw: int = 5, pitches=(1.68, 0.9, 0.2, -0.6, -1.3),
                   q2: float = -0.6, q3: float = -0.2) -> list[np.ndarray]:
    """Joint goals [rad] turning the pad in the air: joint1 (yaw) over -120..120 deg at each
    joint4 (pitch) value; joint2/3 hold the wrist high above the table."""
    poses = []
    for k, q4 in enumerate(pitches):
        yaws = np.linspace(-2.1, 2.1, n_yaw)
        for q1 in (yaws if k % 2 == 0 else yaws[::-1]):  # serpentine: short moves
            poses.append(np.array([q1, q2, q3, q4]))
    return poses


@dataclasses.dataclass
class CalibrationRun:
    calibration: Calibration
    poses: int
    rest_samples: int
    messages: list


def calibrate_sensors(*, move, record, forward_R_WS, poses=None, rest_s: float = 5.0,
                      dwell_s: float = 0.5) -> CalibrationRun:
    """Measure a :class:`Calibration` (module docstring).

    Args:
        move(q): drive the arm to joint goals q [rad] and wait until it is there and still.
        record(seconds): samples over ``seconds``: dict of arrays ``t`` (N,) [s], ``accel``,
            ``gyro``, ``mag`` (N, 3) in the chip frame [m/s^2, rad/s, uT], ``pressure`` (N,)
            [kPa]; frames with a failed read are left out.
        forward_R_WS(q): the pad frame S in W by forward kinematics (3x3) at q.
    """
    segments = calibration_segments(poses, rest_s=rest_s, dwell_s=dwell_s)
    records = []
    for q, seconds in segments:
        move(q)
        records.append(record(seconds))
    return calibration_from_records(segments, records, forward_R_WS=forward_R_WS)


def calibration_segments(poses=None, *, rest_s: float = 5.0, dwell_s: float = 0.5
                         ) -> list[tuple[np.ndarray, float]]:
    """The procedure's segments in order, ``(q [rad], seconds to record)``: the rest at the first
    pose, then every pose of the rotation sequence (default :func:`rotation_poses`)."""
    poses = [np.asarray(q, dtype=float) for q in
             (poses if poses is not None else rotation_poses())]
    return [(poses[0], float(rest_s))] + [(q, float(dwell_s)) for q in poses]


def calibration_from_records(segments, records, *, forward_R_WS) -> CalibrationRun:
    """The :class:`Calibration` from the recordings ``records`` (one dict per segment of
    :func:`calibration_segments`, as ``record(seconds)`` returns them; frame of the chip)."""
    (_, rest_s), rest = segments[0], records[0]
    messages = []
    if len(rest["t"]) < 10:
        raise input_error(f"only {len(rest['t'])} valid frames in {rest_s:g} s at rest",
                          where="the sensor stream",
                          fix="run palpate module check first")
    cal = Calibration()
    cal.gyro = gyro_bias(rest["gyro"])
    cal.barometer = barometer_drift(rest["t"], rest["pressure"])
    accel, mag, up = [], [], []
    for (q, _), s in zip(segments[1:], records[1:]):
        if len(s["t"]) == 0:
            messages.append(f"no valid frame at pose {np.round(q, 2).tolist()}; skipped")
            continue
        accel.append(np.mean(s["accel"], axis=0))
        mag.append(np.mean(s["mag"], axis=0))
        up.append(np.asarray(forward_R_WS(q)).T @ np.array([0.0, 0.0, 1.0]))
    cal.magnetometer = fit_ellipsoid(mag)
    cal.alignment = chip_alignment(up, accel)
    return CalibrationRun(calibration=cal, poses=len(accel), rest_samples=len(rest["t"]),
                          messages=messages)


SETTLE_RAD = 0.01  # a pose is reached when every joint is within this of its goal [rad]
SETTLE_S = 0.3  # then held this long before recording (the pad's wobble dies out) [s]


def calibrate_on_arm(scenario, *, rest_s: float = 5.0, dwell_s: float = 0.5,
                     move_timeout_s: float = 20.0, rate: float = 1.0) -> CalibrationRun:
    """:func:`calibrate_sensors` on the arm and module of ``scenario.hardware`` (ports, IDs):
    the hardware station checks and configures the servos as for a survey, the poses of
    :func:`rotation_poses` are visited (each goal written at once: the servos' profile does the
    motion) and the arm holds its last pose at the end (on a fault: ``hardware.on_fault``).
    ``rate`` < 1 paces the run slower than the wall clock, for hardware in the loop."""
    return _calibrate_through_station(scenario, rest_s=rest_s, dwell_s=dwell_s,
                                      hardware=True, max_speed=math.inf,
                                      timeout_s=move_timeout_s, pacer=Pacer(rate),
                                      q0=None)


def calibrate_in_simulation(scenario, *, rest_s: float = 5.0, dwell_s: float = 0.5,
                            surface_clear: bool = True) -> CalibrationRun:
    """:func:`calibrate_sensors` against the simulated station of ``scenario`` (the same
    procedure and poses as on the arm, the goals ramped at 1 rad/s): the simulated sensors'
    own errors (the scenario's hard iron, the seeded biases, the pad's sag on its compliant
    joint) are what it measures. ``surface_clear``: the poses keep the pad high above any
    surface (checked)."""
    return _calibrate_through_station(scenario, rest_s=rest_s, dwell_s=dwell_s,
                                      hardware=False, max_speed=1.0, timeout_s=5.0,
                                      pacer=None, q0=scenario.servo.q0)


def _calibrate_through_station(scenario, *, rest_s, dwell_s, hardware, max_speed, timeout_s,
                               pacer, q0) -> CalibrationRun:
    """The procedure as one diagram run (palpate.diagrams.calibration): the station driven
    through the segments of :func:`calibration_segments`, then the fits."""
    segments = calibration_segments(rest_s=rest_s, dwell_s=dwell_s)
    sequence = PoseSequence(poses=tuple(q for q, _ in segments),
                            record_s=tuple(s for _, s in segments),
                            period_s=scenario.hardware.control_period_s, max_speed=max_speed,
                            settle_rad=SETTLE_RAD, settle_s=SETTLE_S, timeout_s=timeout_s)
    # On the arm the first command is the first pose (the servos' profile moves there);
    # simulated, the ramp starts from where the arm stands.
    start = segments[0][0] if q0 is None else q0
    records = run_calibration_poses(scenario, sequence, q0=start, hardware=hardware,
                                    pacer=pacer)
    return calibration_from_records(segments, records,
                                    forward_R_WS=lambda q: fk_X_WE(q)[:3, :3] @ tm.R_ES)


def calibrate_from_options(*, simulated: bool, scenario_path=None, arm_port=None,
                           sensor_port=None, out="calibration.yaml", rest_s: float = 5.0,
                           dwell_s: float = 0.5, rate: float = 1.0
                           ) -> tuple[Path, CalibrationRun]:
    """The library under ``palpate calibrate`` (sensors): every option checked before the 25
    poses (a calibration that cannot be saved is not recorded), the procedure on the simulated
    station of the scenario or on the arm at ``arm_port`` / ``sensor_port``, the YAML saved to
    ``out``; returns (the file written, the run)."""
    for name, value in (("--rest", rest_s), ("--dwell", dwell_s)):
        if not (math.isfinite(value) and 0.1 <= value <= 120):
            raise input_error(f"{name} is {value}", where=name, fix="give 0.1 to 120 seconds")
    check_real_time_rate(rate)
    check_output_file(out, inputs=[scenario_path], suffix=".yaml")
    scenario = load_scenario(scenario_path)
    if simulated:
        result = calibrate_in_simulation(scenario, rest_s=rest_s, dwell_s=dwell_s)
    else:
        for option, value in (("--arm-port", arm_port), ("--sensor-port", sensor_port)):
            if not value:
                raise input_error(f"{option} is missing", where=option,
                                  fix="give the device (or --simulated for the simulation)")
        scenario.hardware = dataclasses.replace(scenario.hardware, arm_port=arm_port,
                                                sensor_port=sensor_port)
        result = calibrate_on_arm(scenario, rest_s=rest_s, dwell_s=dwell_s, rate=rate)
    return save_calibration(result.calibration, out), result
