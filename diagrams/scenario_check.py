"""The value checks of a scenario (``diagrams/scenario.py``'s dataclass tree): every number
finite, every key within its physical range, and the limits that tie keys together (the force
limit against the barometer's saturation, the descent speed and plant step against the force
limit). :func:`validate` raises :class:`palpate.errors.InputError` naming the file and the
dotted key of the first bad value, the value and the fix.

Frames and units are the scenario's: W the arm's ``base_link``, lengths in metres, angles in
radians unless a key says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
import typing

from palpate.errors import input_error

# The checks read a scenario by its fields (duck-typed: a palpate.diagrams.scenario.Scenario or
# any tree of the same fields) and never import its module, which imports them: no cycle.


def config_fields(schema) -> dict[str, object]:
    """Field name -> type of a dataclass or of a Drake config class (which lists __fields__)."""
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {f.name: hints[f.name] for f in dataclasses.fields(schema)}
    return {f.name: f.type for f in getattr(schema, "__fields__", ())}


#: A mesh's unit scale: micrometres to kilometres per stored unit (beyond, the product is not a
#: unit conversion and the placed mesh is meaningless or overflows).
MESH_SCALE_RANGE = (1e-6, 1e3)
#: How far from the arm's base (W origin) a surface may be placed [m]: the arm reaches 0.38 m,
#: so beyond this nothing is probed (and 1e308 loses every vertex's precision).
MAX_PLACEMENT_M = 10.0


#: Most probes of one survey (a grid, an adaptive budget, a seed grid): the same limit as
#: ``--grid`` (palpate.systems.survey_plan.parse_grid); checked before any plan is allocated.
MAX_SURVEY_PROBES = 10_000
#: Closest two neighbouring probes of a grid may be [m]: the pad is 24 mm across, so closer
#: probes press the same patch (a region nanometres wide would probe one spot four times).
MIN_PROBE_SPACING_M = 1e-3
#: Longest survey.dwell_s and survey.move_s [s]: the thesis dwells 0.5 s and moves in about 1 s;
#: beyond a minute per probe the survey's time budget is meaningless (1e308 s overflows it).
MAX_PROBE_TIME_S = 60.0
#: Most cells per side of a generated surface mesh (cells^2 triangles are allocated).
MAX_MESH_CELLS = 2000
#: Highest sensor rate [Hz]: the simulation steps every sensor period (LSM9DS0's fastest output
#: is 1.6 kHz, the barometer's 1 kHz is generous).
MAX_SENSOR_RATE_HZ = 10_000.0


def _validate_sizes(s, where: str) -> None:
    """Every size that allocates (probes, mesh cells, sensor samples) bounded, before anything
    is allocated, with the limit and the fix in the sentence (issue 35)."""
    r = _require
    v = s.survey
    n = MAX_SURVEY_PROBES
    for name in ("lines", "points"):
        value = getattr(v, name)
        r(isinstance(value, int) and not isinstance(value, bool) and value <= n,
          f"survey.{name}", value, f"use at most {n} (a survey takes at most {n} probes)",
          where)
    r(v.lines * v.points <= n, "survey.lines x survey.points", f"{v.lines}x{v.points}",
      f"use at most {n} probes ({v.lines * v.points} asked); a larger survey is several "
      "surveys", where)
    a = v.adaptive
    r(isinstance(a.budget, int) and a.budget <= n, "survey.adaptive.budget", a.budget,
      f"use at most {n} probes", where)
    if len(a.seed_grid) == 2:
        r(all(abs(k) <= n for k in a.seed_grid) and a.seed_grid[0] * a.seed_grid[1] <= n,
          "survey.adaptive.seed_grid", a.seed_grid, f"use at most {n} seed probes", where)
    for name in ("dwell_s", "move_s"):
        value = getattr(v, name)
        r(value <= MAX_PROBE_TIME_S, f"survey.{name}", value,
          f"use at most {MAX_PROBE_TIME_S:g} s per probe (the thesis: dwell 0.5 s, move 1 s)",
          where)
    r(isinstance(s.seed, int) and 0 <= s.seed <= 0xFFFFFFFF, "seed (--seed)", s.seed,
      "give a seed from 0 to 4294967295 (the random streams take 32 bits: a larger seed would "
      "repeat a smaller one's run)", where)
    r(all(abs(a) <= 360.0 for a in s.surface.mesh_rpy_deg), "surface.mesh_rpy_deg (--mesh-rpy)",
      list(s.surface.mesh_rpy_deg), "give roll, pitch, yaw from -360 to 360 deg (an angle "
      "beyond a turn is a slip: 1e308 deg has no meaning)", where)
    r(s.surface.mesh_cells <= MAX_MESH_CELLS, "surface.mesh_cells", s.surface.mesh_cells,
      f"use at most {MAX_MESH_CELLS} cells per side (cells^2 triangles are made)", where)
    for group in ("accelerometer", "gyroscope", "magnetometer", "barometer"):
        rate = getattr(s, group).rate_hz
        r(rate <= MAX_SENSOR_RATE_HZ, f"{group}.rate_hz", rate,
          f"use at most {MAX_SENSOR_RATE_HZ:g} Hz (the LSM9DS0's fastest is 1.6 kHz, the "
          "MPL115A2 about 1 kHz)", where)
    if len(v.region) == 4 and len(a.seed_grid) == 2:
        x0, y0, x1, y1 = v.region
        lines, points = (a.seed_grid if a.enabled else (v.lines, v.points))
        for count, span, key in ((points, x1 - x0, "x"), (lines, y1 - y0, "y")):
            if count > 1 and 0 <= span / (count - 1) < MIN_PROBE_SPACING_M:
                raise input_error(
                    f"'survey.region' {list(v.region)} is {span * 1e3:.6g} mm along {key} for "
                    f"{count} probes: {span / (count - 1) * 1e3:.3g} mm apart, under "
                    f"{MIN_PROBE_SPACING_M * 1e3:g} mm (the 24 mm pad presses the same patch)",
                    where=where, fix=f"widen the region to at least "
                                     f"{MIN_PROBE_SPACING_M * (count - 1) * 1e3:g} mm along "
                                     f"{key} or probe fewer points")


def _require(cond: bool, key: str, value, fix: str, where: str) -> None:
    if not cond:
        raise input_error(f"'{key}' is {value!r}", where=where, fix=fix)


def _check_finite(obj, key: str, where: str) -> None:
    """Every number of the tree (dataclasses, Drake config classes, lists) is finite: a NaN
    passes no range check written as a comparison that fails (NaN > 0 is False, but so is
    NaN < 0), an infinity makes no physical sense anywhere in a scenario."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, (int, float)):
        if not math.isfinite(obj):
            raise input_error(f"'{key}' is {obj!r}", where=where,
                              fix=f"give '{key}' a finite number")
        return
    if isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            _check_finite(item, f"{key}[{i}]", where)
        return
    for name in config_fields(type(obj)):
        _check_finite(getattr(obj, name), f"{key}.{name}" if key else name, where)


#: Most force the pad may gain over one plant step plus one barometer period while descending,
#: as a fraction of survey.force_limit_N: the controller sees the pressure once per barometer
#: sample and its stop reaches the plant on the next step, so a longer step lets the force run
#: past the limit (0.5 s gave 5.2 N against 3 N).
FORCE_STEP_FRACTION = 0.25


def max_time_step(scenario) -> float:
    """The longest plant step [s] at which the force limit holds: while descending at
    ``survey.descent_speed_mps`` the pad's axial spring (``module.compression_stiffness_N_per_m``)
    gains k v newtons per second; over one step plus one barometer period that gain must stay
    within FORCE_STEP_FRACTION of ``survey.force_limit_N``."""
    rate = scenario.module.compression_stiffness_N_per_m * scenario.survey.descent_speed_mps
    budget = FORCE_STEP_FRACTION * scenario.survey.force_limit_N / rate
    return budget - 1.0 / scenario.barometer.rate_hz


def _validate_hardware(h, where: str) -> None:
    """Every ``hardware.*`` key (the real arm's bus, servos and the sensor stream)."""
    r = _require
    r(isinstance(h.arm_port, str) and h.arm_port.strip() != "", "hardware.arm_port", h.arm_port,
      "give the Dynamixel bus's serial device, e.g. /dev/ttyUSB0", where)
    r(isinstance(h.sensor_port, str) and h.sensor_port.strip() != "", "hardware.sensor_port",
      h.sensor_port, "give the tactile module's serial device, e.g. /dev/ttyACM0", where)
    for name in ("arm_baudrate", "sensor_baudrate"):
        value = getattr(h, name)
        r(isinstance(value, int) and 1200 <= value <= 10_500_000, f"hardware.{name}", value,
          "give the link's speed in bit/s (bus 1000000, stream 115200)", where)
    ids = list(h.joint_ids)
    r(len(ids) == 4, "hardware.joint_ids", ids, "give the 4 IDs of joint1..joint4, e.g. "
      "[11, 12, 13, 14]", where)
    r(all(isinstance(i, int) and 0 <= i <= 252 for i in ids), "hardware.joint_ids", ids,
      "give Dynamixel IDs from 0 to 252", where)
    r(len(set(ids)) == len(ids), "hardware.joint_ids", ids,
      "give each joint its own ID (two servos cannot share one bus ID)", where)
    r(0 < h.model_number <= 0xFFFF, "hardware.model_number", h.model_number,
      "give the servos' model number, 1020 for the XM430-W350", where)
    r(0.001 <= h.control_period_s <= 0.1, "hardware.control_period_s", h.control_period_s,
      "give a control period from 0.001 to 0.1 s (0.01: 100 Hz)", where)
    r(h.control_period_s <= h.status_period_s <= 10.0, "hardware.status_period_s",
      h.status_period_s, f"give a period from the control period ({h.control_period_s:g} s) "
      "to 10 s", where)
    for name, top in (("profile_velocity", 32767), ("profile_acceleration", 32767),
                      ("position_p_gain", 16383), ("position_i_gain", 16383),
                      ("position_d_gain", 16383)):
        value = getattr(h, name)
        r(0 <= value <= top, f"hardware.{name}", value,
          f"give a value from 0 to {top} (XM430-W350 control table)", where)
    r(1 <= h.latency_timer_ms <= 255, "hardware.latency_timer_ms", h.latency_timer_ms,
      "give the FTDI latency timer in ms, from 1 to 255 (1 with ROBOTIS's udev rule)", where)
    r(0 <= h.read_retries <= 10, "hardware.read_retries", h.read_retries,
      "give 0 to 10 extra attempts of a failed read", where)
    r(0.01 <= h.stream_timeout_s <= 5.0, "hardware.stream_timeout_s", h.stream_timeout_s,
      "give the sensor watchdog's timeout from 0.01 to 5 s (at 100 Hz, 0.2 s is 20 frames)",
      where)


def validate(scenario, *, where: str = "scenario"):
    """Check value ranges; raise InputError naming the first bad key. Returns ``scenario``."""
    s = scenario
    r = _require
    _check_finite(s, "", where)
    _validate_hardware(s.hardware, where)
    r(s.plant.contact_model in ("point", "hydroelastic", "hydroelastic_with_fallback"),
      "plant.contact_model", s.plant.contact_model,
      "use point, hydroelastic or hydroelastic_with_fallback (the pad needs hydroelastic)", where)
    r(s.plant.discrete_contact_approximation in ("", "tamsi", "sap", "similar", "lagged"),
      "plant.discrete_contact_approximation", s.plant.discrete_contact_approximation,
      "use tamsi, sap, similar or lagged", where)
    r(s.hardware.on_fault in ("hold", "torque_off"), "hardware.on_fault", s.hardware.on_fault,
      "use hold or torque_off", where)
    r(s.plant.time_step > 0, "plant.time_step", s.plant.time_step,
      "use a discrete plant: a positive time step such as 0.002 s", where)
    r(len(s.surface.centre) in (0, 2), "surface.centre", s.surface.centre,
      "give x, y [m], or [] for the surface's default", where)
    r(len(s.surface.size) in (0, 2) and all(v > 0 for v in s.surface.size), "surface.size",
      s.surface.size, "give two positive lengths [m], or [] for the surface's default", where)
    r(s.surface.axis in ("", "x", "y"), "surface.axis", s.surface.axis, "use x, y or ''", where)
    r(len(s.surface.mesh_xyz) in (0, 3), "surface.mesh_xyz", s.surface.mesh_xyz,
      "give 3 numbers x, y, z [m] (the mesh origin in W), or [] for (0, 0, 0)",
      where)
    r(len(s.surface.mesh_rpy_deg) == 3, "surface.mesh_rpy_deg", s.surface.mesh_rpy_deg,
      "give 3 angles roll, pitch, yaw [deg]", where)
    r(MESH_SCALE_RANGE[0] <= s.surface.mesh_scale <= MESH_SCALE_RANGE[1], "surface.mesh_scale",
      s.surface.mesh_scale, f"use a scale from {MESH_SCALE_RANGE[0]:g} to {MESH_SCALE_RANGE[1]:g}: "
      "it converts the mesh's units to metres (0.001 for millimetres, 0.0254 for inches, 1 "
      "for metres)", where)
    r(all(abs(c) <= MAX_PLACEMENT_M for c in s.surface.mesh_xyz), "surface.mesh_xyz",
      s.surface.mesh_xyz, f"place the mesh origin within +-{MAX_PLACEMENT_M:g} m of the arm's "
      "base (the arm reaches 0.38 m)", where)
    r(all(abs(c) <= MAX_PLACEMENT_M for c in s.surface.centre), "surface.centre",
      s.surface.centre, f"give a centre within +-{MAX_PLACEMENT_M:g} m of the arm's base (the "
      "arm reaches 0.38 m)", where)
    r(s.surface.mesh_cells >= 2, "surface.mesh_cells", s.surface.mesh_cells,
      "use at least 2 cells per side", where)
    r(s.surface.mesh_facet_deg > 0, "surface.mesh_facet_deg", s.surface.mesh_facet_deg,
      "use a positive angle [deg], e.g. 0.5", where)
    r(len(s.table.size) == 3 and all(v > 0 for v in s.table.size), "table.size", s.table.size,
      "give 3 positive lengths [m]", where)
    r(len(s.table.center_xy) == 2, "table.center_xy", s.table.center_xy, "give x, y [m]", where)
    for name in ("hydroelastic_modulus_Pa", "resolution_hint_m", "tilt_stiffness_Nm_per_rad",
                 "compression_stiffness_N_per_m"):
        value = getattr(s.module, name)
        r(value > 0, f"module.{name}", value, "use a positive value", where)
    for name in ("dissipation_s_per_m", "tilt_damping_Nms_per_rad", "static_friction",
                 "dynamic_friction", "compression_damping_Ns_per_m"):
        value = getattr(s.module, name)
        r(value >= 0, f"module.{name}", value, "use a value >= 0", where)
    r(len(s.servo.q0) == 4, "servo.q0", s.servo.q0, "give 4 joint angles joint1..joint4 [rad]",
      where)
    for name in ("kp_Nm_per_rad", "torque_limit_Nm"):
        r(getattr(s.servo, name) > 0, f"servo.{name}", getattr(s.servo, name),
          "use a positive value", where)
    r(s.servo.kd_Nms_per_rad >= 0, "servo.kd_Nms_per_rad", s.servo.kd_Nms_per_rad,
      "use a value >= 0", where)
    r(s.servo.ticks_per_turn >= 16, "servo.ticks_per_turn", s.servo.ticks_per_turn,
      "use the encoder's resolution, 4096 for the XM430", where)
    for group in ("accelerometer", "gyroscope", "magnetometer"):
        cfg = getattr(s, group)
        for name in ("full_scale", "lsb", "rate_hz"):
            r(getattr(cfg, name) > 0, f"{group}.{name}", getattr(cfg, name),
              "use a positive value", where)
        r(cfg.noise_density >= 0, f"{group}.noise_density", cfg.noise_density,
          "use a value >= 0", where)
    r(s.accelerometer.bias_std >= 0, "accelerometer.bias_std", s.accelerometer.bias_std,
      "use a value >= 0", where)
    r(s.gyroscope.bias_std >= 0, "gyroscope.bias_std", s.gyroscope.bias_std,
      "use a value >= 0", where)
    r(len(s.magnetometer.hard_iron_uT) == 3, "magnetometer.hard_iron_uT",
      s.magnetometer.hard_iron_uT, "give 3 numbers [uT]", where)
    r(s.magnetometer.field_uT > 0, "magnetometer.field_uT", s.magnetometer.field_uT,
      "use the site's field magnitude, about 25-65 uT", where)
    b = s.barometer
    r(b.max_kPa > b.min_kPa, "barometer.max_kPa", b.max_kPa, "make it above min_kPa", where)
    r(b.min_kPa <= b.baseline_kPa <= b.max_kPa, "barometer.baseline_kPa", b.baseline_kPa,
      f"keep it within [{b.min_kPa}, {b.max_kPa}] kPa", where)
    r(1 <= b.bits <= 24, "barometer.bits", b.bits, "use the ADC's bit count, 10", where)
    for name in ("kPa_per_N", "rate_hz"):
        r(getattr(b, name) > 0, f"barometer.{name}", getattr(b, name), "use a positive value",
          where)
    for name in ("noise_kPa", "drift_kPa_per_sqrt_s"):
        r(getattr(b, name) >= 0, f"barometer.{name}", getattr(b, name), "use a value >= 0",
          where)
    v = s.survey
    _validate_sizes(s, where)
    r(v.lines >= 1, "survey.lines", v.lines, "use at least 1 line", where)
    r(v.points >= 1, "survey.points", v.points, "use at least 1 point per line", where)
    r(len(v.region) == 4 and v.region[2] >= v.region[0] and v.region[3] >= v.region[1],
      "survey.region", v.region, "give x0, y0, x1, y1 [m] with x1 >= x0 and y1 >= y0", where)
    for name in ("safe_height_m", "descent_speed_mps", "force_limit_N", "move_s",
                 "max_overtravel_m"):
        r(getattr(v, name) > 0, f"survey.{name}", getattr(v, name), "use a positive value", where)
    r(v.dwell_s >= 0, "survey.dwell_s", v.dwell_s, "use a value >= 0", where)
    r(int(v.follow_up) == v.follow_up and v.follow_up >= -1, "survey.follow_up", v.follow_up,
      "give the most follow-up probes, 0 (off) or -1 (40 % of the grid's probes)", where)
    r(0 <= v.follow_up_pitch_deg <= 60, "survey.follow_up_pitch_deg", v.follow_up_pitch_deg,
      "give a wrist pitch of 0 (shifts only) to 60 deg", where)
    a = v.adaptive
    r(a.budget >= 1, "survey.adaptive.budget", a.budget, "use at least 1 probe", where)
    r(a.tolerance_m >= 0, "survey.adaptive.tolerance_m", a.tolerance_m,
      "use a value >= 0 [m] (0: run to the budget)", where)
    r(len(a.seed_grid) == 2 and all(int(k) == k and k >= 1 for k in a.seed_grid),
      "survey.adaptive.seed_grid", a.seed_grid, "give lines, points, each >= 1 (e.g. [2, 2])",
      where)
    r(a.acquisition in ("detail", "ivr", "curvature", "std"), "survey.adaptive.acquisition",
      a.acquisition, "use detail, ivr, curvature or std", where)
    r(s.visualization.publish_period_s > 0, "visualization.publish_period_s",
      s.visualization.publish_period_s, "use a positive period [s]", where)
    saturation = (b.max_kPa - b.baseline_kPa) / b.kPa_per_N
    r(v.force_limit_N <= saturation, "survey.force_limit_N", v.force_limit_N,
      f"use at most {saturation:.3g} N: the barometer saturates there (barometer.max_kPa "
      f"{b.max_kPa:g} kPa over the baseline {b.baseline_kPa:g} kPa at {b.kPa_per_N:g} kPa/N), so "
      "a larger limit is never seen and the pad is pressed on", where)
    k_pad = s.module.compression_stiffness_N_per_m
    fastest = FORCE_STEP_FRACTION * v.force_limit_N * b.rate_hz / k_pad
    r(v.descent_speed_mps <= fastest, "survey.descent_speed_mps", v.descent_speed_mps,
      f"use at most {fastest:.3g} m/s: faster, the pad's force gains more than "
      f"{FORCE_STEP_FRACTION:g} x survey.force_limit_N ({v.force_limit_N:g} N) within one "
      f"barometer period (1/{b.rate_hz:g} s) on the {k_pad:g} N/m pad, at any plant.time_step",
      where)
    longest = max_time_step(s)
    r(s.plant.time_step <= longest + 1e-9, "plant.time_step", s.plant.time_step,
      f"use at most {max(longest, 0.0):.4g} s: at a longer step the pad's force runs past "
      f"survey.force_limit_N ({v.force_limit_N:g} N) before the controller can stop "
      f"(descending at {v.descent_speed_mps:g} m/s on a {s.module.compression_stiffness_N_per_m:g}"
      " N/m pad)", where)
    return s


__all__ = ["FORCE_STEP_FRACTION", "MAX_MESH_CELLS", "MAX_PLACEMENT_M", "MAX_PROBE_TIME_S",
           "MAX_SENSOR_RATE_HZ", "MAX_SURVEY_PROBES", "MIN_PROBE_SPACING_M", "MESH_SCALE_RANGE",
           "config_fields", "max_time_step", "validate"]
