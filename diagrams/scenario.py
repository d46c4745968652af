"""The scenario: the whole configuration of a station and a survey, one dataclass tree from YAML.

Following Drake's ``examples/hardware_sim`` pattern: every field has a comment giving its meaning
and unit and a default that runs, so ``Scenario()`` is a complete, working configuration and a
YAML file only names what it changes. Load with :func:`load_scenario` (file) or
:func:`scenario_from_yaml` (text); :func:`scenario_to_yaml` writes every field back out, and the
result loads to an equal :class:`Scenario` (round trip).

Frames: W is the arm's ``base_link`` (x forward, z up), S the MARG frame on the pad (see
``docs/ARCHITECTURE.md``). Lengths in metres, angles in radians unless a field name says ``_deg``.

Bad input (an unknown key, a value of the wrong type, a value out of range) raises
:class:`palpate.errors.InputError` naming the file and the dotted key, e.g.
``default.yaml: key 'survey.grid_line' is not a field of survey``; the keys and types are
checked here, the value ranges by ``diagrams/scenario_check.py`` (:func:`validate`).
"""

import dataclasses
import math
import os
import typing
from pathlib import Path

import palpate.models

from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

from palpate.diagrams.scenario_check import config_fields, validate
from palpate.errors import input_error
from palpate.fileio import read_user_text
from palpate.hardware.config import HardwareConfig
from palpate.hardware.xm430 import TICKS_PER_REV

# Standard atmosphere at sea level [kPa], the barometer's default baseline.
ATMOSPHERE_KPA = 101.325


def _default_plant() -> MultibodyPlantConfig:
    # Measured stable here (docs/station.md): discrete SAP-family "lagged" contact, the
    # compliant pad and rigid surfaces hydroelastic, anything without hydroelastic properties
    # (arm links) falls back to point contact. A 10 ms step (the bus and IMU period, so every
    # sensor and control event falls on a plant step) gives the same survey metrics as 2 ms
    # within noise (5x5 convex_peak, 3x3 curved_ramp, the YCB can; docs/station.md) at under
    # half the cost; models/scenarios/precise.yaml keeps 2 ms, fast.yaml 4 ms.
    return MultibodyPlantConfig(
        time_step=0.01,
        discrete_contact_approximation="lagged",
        contact_model="hydroelastic_with_fallback",
    )


@dataclasses.dataclass
class SurfaceConfig:
    """The surface probed: a named truth surface of palpate.models.surfaces or a user mesh."""

    # Name of a truth surface (palpate.models.surfaces.SURFACES, e.g. "convex_peak",
    # "tilted_plane"); used when `mesh` is empty.
    name: str = "convex_peak"
    # Centre (x, y) of the named surface's region in W [m]; empty: the surface's default
    # (0.15, 0 for the analytic ones).
    centre: list[float] = dataclasses.field(default_factory=list)
    # Side lengths (sx, sy) of the named surface's region [m]; empty: the surface's default.
    size: list[float] = dataclasses.field(default_factory=list)
    # Other numeric keywords of the named surface, e.g. {base: 0.03} (height of the relief's
    # zero above the table [m]), {scale: 0.5}, {slope_deg: 10}, {amplitude: 0.01}; see the
    # surface's class in palpate/models/surfaces/ (`python -m palpate.models.surfaces`).
    params: dict[str, float] = dataclasses.field(default_factory=dict)
    # Axis keyword ("x" or "y") of the surfaces that take one (cylinder, peanut); empty: default.
    axis: str = ""
    # Path of a user surface mesh (Wavefront OBJ, STL or PLY); empty: use `name`. A relative
    # path is taken relative to the scenario file's folder when it exists there. The mesh is
    # placed exactly by mesh_scale, mesh_rpy_deg and mesh_xyz (a mesh in base-frame metres
    # stays where it is); only with `centre` given is it laid on the table centred there.
    # `palpate simulate` lays a mesh with neither mesh_xyz nor centre on the table itself, where
    # the arm reaches its top (palpate/app/placement.py), and prints the keys it chose.
    mesh: str = ""
    # Uniform scale of the mesh's coordinates to metres (e.g. 0.001 for a mesh in mm).
    mesh_scale: float = 1.0
    # Position in W of the mesh's origin [m] after scaling and rotating, exactly. Empty: (0, 0,
    # 0), or, with `centre` given, the mesh lies on the table, its bounding box centred at
    # `centre` (see palpate.models.surfaces.MeshSurface).
    mesh_xyz: list[float] = dataclasses.field(default_factory=list)
    # Orientation of the mesh in W: roll, pitch, yaw (extrinsic x-y-z) [deg].
    mesh_rpy_deg: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Most cells per side of the triangle mesh made from a named analytic surface (contact cost
    # grows with the triangles under the pad: ~5 us per contact polygon per step).
    mesh_cells: int = 30
    # Facets may turn the normal at most this far from the analytic one [deg]: a side gets
    # fewer cells than `mesh_cells` where the surface is flat enough (a plane gets 2).
    mesh_facet_deg: float = 0.5
    # Coulomb friction of the surface (Drake combines it with the pad's), static and dynamic.
    static_friction: float = 0.6
    dynamic_friction: float = 0.5


@dataclasses.dataclass
class TableConfig:
    """The table the arm stands on: a rigid box whose top face is at z = top_z in W."""

    # Add the table at all.
    enabled: bool = True
    # Height of the table's top face in W [m] (the arm base stands on it: 0).
    top_z: float = 0.0
    # Extent of the table top along x and y of W [m] and its thickness [m].
    size: list[float] = dataclasses.field(default_factory=lambda: [0.8, 0.8, 0.04])
    # Centre of the table top in x, y of W [m] (ahead of the arm).
    center_xy: list[float] = dataclasses.field(default_factory=lambda: [0.15, 0.0])


@dataclasses.dataclass
class ModuleConfig:
    """The soft tactile module's contact and compliance (Smooth-On VytaFlex 20, Shore 20A).

    Why these values (docs/station.md): Gent's relation E = 0.0981 (56 + 7.66 s) /
    (0.137505 (254 - 2.54 s)) MPa gives E ~ 0.73 MPa for Shore A s = 20; the hydroelastic
    modulus of a compliant box is of the order of E. A solid 15 mm square neck 15 mm long
    would bend at E I / L ~ 0.2 N m/rad, but the real pyramid tilts mostly by compressing its
    soft tip; the model's equivalent tilt spring (0.02 N m/rad) lets a 2 N press align the pad
    to within ~0.1 deg on a 24 deg plane (measured, docs/station.md).
    """

    # Hydroelastic modulus of the compliant pad [Pa] (Shore 20A polyurethane: E ~ 0.7 MPa).
    hydroelastic_modulus_Pa: float = 7.0e5
    # Hunt-Crossley dissipation of the pad [s/m] (a lossy elastomer).
    dissipation_s_per_m: float = 2.0
    # Coulomb friction of the pad, static and dynamic (polyurethane on plastic or wood).
    static_friction: float = 0.8
    dynamic_friction: float = 0.6
    # Resolution hint of the pad's pressure-field mesh [m]. Drake 1.51 meshes a compliant Box
    # at its coarsest medial-axis mesh whatever the hint (measured: 2-30 mm, same polygons).
    resolution_hint_m: float = 0.005
    # Stiffness of each tilt joint (pad about the module's pivot) [N m/rad], an implicit PD with
    # target 0 so any stiffness stays stable (RevoluteSpring is explicit and diverges).
    tilt_stiffness_Nm_per_rad: float = 0.02
    # Damping of each tilt joint [N m s/rad] (about 3x critical for the pad's ~4e-7 kg m^2
    # about the pivot: settles in ~25 ms, no ringing).
    tilt_damping_Nms_per_rad: float = 0.0005
    # Axial stiffness of the pad's compression joint [N/m] (2 N compresses the pyramid ~1 mm)
    # and its damping [N s/m].
    compression_stiffness_N_per_m: float = 2000.0
    compression_damping_Ns_per_m: float = 10.0


@dataclasses.dataclass
class ServoConfig:
    """The simulated Dynamixel XM430-W350 position loop (joint1..joint4).

    The motion profile (Profile Velocity / Acceleration registers) is taken from
    `Scenario.hardware`, the same values the real servos receive.
    """

    # Proportional gain of the joint's implicit PD actuator [N m/rad] (100: stable, stiff:
    # gravity sag under 1 mm; kp 20 sags 2-4.5 mm).
    kp_Nm_per_rad: float = 100.0
    # Derivative gain [N m s/rad].
    kd_Nms_per_rad: float = 2.0
    # Torque limit of each servo [N m] (XM430-W350: stall torque 4.1 N m at 12 V).
    torque_limit_Nm: float = 4.1
    # Position encoder resolution [ticks per turn]; present position q = (ticks - 2048) 2 pi / N.
    ticks_per_turn: int = TICKS_PER_REV
    # Initial joint positions joint1..joint4 [rad]: pad face down at about (0.15, 0, 0.07) m in W.
    q0: list[float] = dataclasses.field(default_factory=lambda: [0.0, -0.07, -0.04, 1.68])


@dataclasses.dataclass
class ImuAxisConfig:
    """A three-axis LSM9DS0 channel: noise, bias, range, 16-bit quantisation, output data rate.

    Units are those of the channel: accelerometer m/s^2, gyroscope rad/s, magnetometer uT.
    """

    # Full-scale range, symmetric, in channel units (e.g. accelerometer +-2 g = 19.6133).
    full_scale: float = 19.6133
    # Output resolution (one LSB) in channel units (datasheet sensitivity, 16-bit output).
    lsb: float = 0.061e-3 * 9.80665
    # White-noise density [units/sqrt(Hz)]; the per-sample standard deviation is
    # density * sqrt(rate_hz / 2) (noise band-limited to the Nyquist frequency).
    noise_density: float = 150e-6 * 9.80665
    # Standard deviation of the constant per-axis bias drawn (seeded) at start [units].
    bias_std: float = 0.005 * 9.80665
    # Output data rate [Hz]: the reading is sampled and held at this rate.
    rate_hz: float = 100.0


def _default_accel() -> ImuAxisConfig:
    # LSM9DS0: +-2 g, 0.061 mg/LSB, noise ~150 ug/sqrt(Hz) (typical of its accelerometer core),
    # residual bias after calibration 5 mg (uncalibrated zero-g offset is up to +-60 mg), 100 Hz.
    g = 9.80665
    return ImuAxisConfig(full_scale=2 * g, lsb=0.061e-3 * g, noise_density=150e-6 * g,
                         bias_std=0.005 * g, rate_hz=100.0)


def _default_gyro() -> ImuAxisConfig:
    # LSM9DS0: +-245 dps, 8.75 mdps/LSB, rate noise density 0.03 dps/sqrt(Hz); the zero-rate
    # level (bias) is removed by the survey's still-period calibration: 0.5 dps std left. The
    # chip runs at its 190 Hz ODR and the module's firmware reads all MARG channels at 100 Hz
    # (a rate that divides the plant step: events off the step grid cost ~100 us each).
    d = math.pi / 180.0
    return ImuAxisConfig(full_scale=245 * d, lsb=8.75e-3 * d, noise_density=0.03 * d,
                         bias_std=0.5 * d, rate_hz=100.0)


@dataclasses.dataclass
class MagnetometerConfig:
    """LSM9DS0 magnetometer and the earth's field at the site."""

    # Earth field magnitude [uT] (Thunder Bay, Ontario, where the thesis ran: ~56 uT).
    field_uT: float = 56.0
    # Inclination (dip) below the horizon [deg] (northern hemisphere: the field points down).
    inclination_deg: float = 73.0
    # Heading of magnetic north in W: angle from x_W toward y_W about z_W [deg].
    north_heading_deg: float = 15.0
    # Hard-iron offset in S [uT] (magnets and ferrous parts moving with the sensor).
    hard_iron_uT: list[float] = dataclasses.field(default_factory=lambda: [3.0, -2.0, 1.5])
    # Full-scale range [uT] (+-2 gauss) and one LSB [uT] (0.08 mgauss/LSB).
    full_scale: float = 200.0
    lsb: float = 0.008
    # White-noise density [uT/sqrt(Hz)] (about 0.3 uT rms at 100 Hz).
    noise_density: float = 0.04
    # Output data rate [Hz].
    rate_hz: float = 100.0


@dataclasses.dataclass
class BarometerConfig:
    """MPL115A2 barometer in the polyurethane, driven by the pad's compressive contact force."""

    # Pressure with no contact [kPa] (the room's atmosphere).
    baseline_kPa: float = ATMOSPHERE_KPA
    # Pressure rise per newton of compressive force along -z_S on the pad [kPa/N]: the simulated
    # module's gain, a model parameter: the force spread over an effective 4e-4 m^2
    # (1 N / 4e-4 m^2 = 2.5 kPa), 69 % of the 24 mm x 24 mm face (tactile_module.PAD_SIZE).
    kPa_per_N: float = 2.5
    # Measurement range [kPa] (MPL115A2: 50-115 kPa) mapped onto the 10-bit ADC.
    min_kPa: float = 50.0
    max_kPa: float = 115.0
    # ADC bits (10: 65 kPa / 1023 = 0.0635 kPa per count).
    bits: int = 10
    # Standard deviation of the white noise per sample [kPa] (about one count).
    noise_kPa: float = 0.06
    # Standard deviation of the baseline's random walk [kPa/sqrt(s)] (room pressure drift).
    drift_kPa_per_sqrt_s: float = 0.002
    # Output rate [Hz].
    rate_hz: float = 50.0


@dataclasses.dataclass
class AdaptiveConfig:
    """Adaptive probing (docs/adaptive.md): a seed grid, then each next probe where the estimate
    is least certain about relief the contacts have shown (``palpate.systems.adaptive``)."""

    # Plan the probes online instead of the lines x points grid.
    enabled: bool = False
    # Most probes, seeds and misses included.
    budget: int = 14
    # Stop early when the predicted RMS error is at most this [m] (0: run to the budget).
    tolerance_m: float = 0.0
    # Seed grid: lines, points (over survey.region, visited like the grid's lines).
    seed_grid: list[int] = dataclasses.field(default_factory=lambda: [2, 2])
    # Acquisition (palpate.systems.adaptive.ACQUISITIONS): detail, ivr, curvature or std.
    acquisition: str = "detail"


@dataclasses.dataclass
class SurveyConfig:
    """The survey plan (read by the probe controller, issue 5). Frames W, metres."""

    # Number of lines L and points per line P of the grid (thesis chapter 5: 5 x 5).
    lines: int = 5
    points: int = 5
    # Region probed: x0, y0, x1, y1 in W [m] (lines run along x at evenly spaced y).
    region: list[float] = dataclasses.field(default_factory=lambda: [0.125, -0.025, 0.175, 0.025])
    # Height of the pad face above the table top when travelling between probes [m].
    safe_height_m: float = 0.07
    # Contact speed: the final descent of the pad toward the surface [m/s] (under the safe
    # approach speed of docs/survey.md: detector latency x pad stiffness vs the force limit).
    descent_speed_mps: float = 0.012
    # The dwell in contact ends when the pad has settled, or after twice this at most [s].
    dwell_s: float = 0.5
    # Duration of a move between probes at the safe height [s].
    move_s: float = 1.0
    # Maximum compressive force on the pad before a safety stop [N].
    force_limit_N: float = 3.0
    # Maximum descent below the expected surface height before declaring a miss [m].
    max_overtravel_m: float = 0.03
    # Adaptive probing instead of the grid (off by default).
    adaptive: AdaptiveConfig = dataclasses.field(default_factory=AdaptiveConfig)
    # Follow-up probes where the survey is unsure (issue 33, docs/survey.md "Follow-ups"): at
    # most this many after the grid (or the adaptive probes); 0 (the default for now) turns
    # them off, -1 is 40 % of the grid's probes (of the adaptive budget).
    follow_up: int = 0
    # Wrist pitch of a follow-up whose feature is narrower than the pad [deg] (0: shifts only);
    # 40 puts the pad past its gimbal's 34 deg stop so its edge leads (opt-in: measured to bring
    # the pad's mount onto a convex top, docs/survey.md).
    follow_up_pitch_deg: float = 0.0


@dataclasses.dataclass
class VisualizationConfig:
    """Meshcat drawing of the station (only when a Meshcat instance is passed)."""

    # Publish period of the Meshcat visualizer [s].
    publish_period_s: float = 0.04
    # Draw the collision geometry (pad, surface, table) as well as the visual geometry.
    show_collision: bool = False


@dataclasses.dataclass
class Scenario:
    """Everything a station and a survey need. ``Scenario()`` runs as is."""

    # Seed of every random source (sensor noise and biases) [-]; same seed, same run.
    seed: int = 0
    # Multibody plant: time step [s], contact model and discrete solver approximation.
    plant: MultibodyPlantConfig = dataclasses.field(default_factory=_default_plant)
    # The probed surface and its pose in W.
    surface: SurfaceConfig = dataclasses.field(default_factory=SurfaceConfig)
    # The table under the arm and the surface.
    table: TableConfig = dataclasses.field(default_factory=TableConfig)
    # The soft module's contact and tilt compliance.
    module: ModuleConfig = dataclasses.field(default_factory=ModuleConfig)
    # The simulated servos' position loop.
    servo: ServoConfig = dataclasses.field(default_factory=ServoConfig)
    # LSM9DS0 accelerometer [m/s^2] and gyroscope [rad/s].
    accelerometer: ImuAxisConfig = dataclasses.field(default_factory=_default_accel)
    gyroscope: ImuAxisConfig = dataclasses.field(default_factory=_default_gyro)
    # LSM9DS0 magnetometer [uT].
    magnetometer: MagnetometerConfig = dataclasses.field(default_factory=MagnetometerConfig)
    # MPL115A2 barometer [kPa].
    barometer: BarometerConfig = dataclasses.field(default_factory=BarometerConfig)
    # The survey plan.
    survey: SurveyConfig = dataclasses.field(default_factory=SurveyConfig)
    # The real arm's bus, servo profile and sensor stream (also the simulated servos' profile).
    hardware: HardwareConfig = dataclasses.field(default_factory=HardwareConfig)
    # Meshcat drawing.
    visualization: VisualizationConfig = dataclasses.field(default_factory=VisualizationConfig)


# ------------------------------------------------------------------------------------------
# Loading (keys and types; the values: scenario_check.validate) and writing.

def _resolve_field_types(schema) -> None:
    """Replace string annotations (``from __future__ import annotations``) of a dataclass tree
    by the types they name: Drake's typed YAML reads ``dataclasses.Field.type`` and needs types.
    Idempotent; only the ``type`` attribute of each field changes."""
    if not dataclasses.is_dataclass(schema):
        return
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        f.type = hints[f.name]
        _resolve_field_types(f.type)


_resolve_field_types(Scenario)


def _type_name(tp) -> str:
    return {float: "number", int: "whole number", bool: "true or false", str: "string"}.get(
        tp, getattr(tp, "__name__", str(tp)))


def _is_number(text: str) -> bool:
    """YAML 1.1 reads ``5.0e4`` (no exponent sign) as a string; Drake's typed loader still
    converts it to a float, so such strings are accepted for float fields."""
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _check_tree(data, schema, key: str, where: str) -> None:
    """Raise an InputError naming ``key`` where ``data`` does not fit ``schema``."""
    label = key or "the scenario"
    fields = config_fields(schema)
    if fields:
        if data is None and not key:
            return                      # an empty file: the defaults
        if data is None:
            raise input_error(f"'{key}' is empty (null)", where=where,
                              fix=f"give {key}'s keys below it, indented, or remove the "
                                  f"'{key}:' line to keep its defaults")
        if not isinstance(data, dict):
            raise input_error(f"{label} is {data!r}, not a mapping", where=where,
                              fix=f"write {label} as 'name: value' lines")
        for name, value in data.items():
            sub = f"{key}.{name}" if key else str(name)
            if name not in fields:
                raise input_error(
                    f"key '{sub}' is not a field of {label}", where=where,
                    fix=f"use one of: {', '.join(sorted(fields))} "
                    "(see palpate/diagrams/scenario.py)")
            _check_tree(value, fields[name], sub, where)
        return
    origin = typing.get_origin(schema)
    args = typing.get_args(schema)
    if origin is list:
        if not isinstance(data, list):
            raise input_error(f"'{key}' is {data!r}, not a list", where=where,
                              fix=f"write '{key}' as a list like [1.0, 2.0]")
        for i, item in enumerate(data):
            _check_tree(item, args[0], f"{key}[{i}]", where)
        return
    if origin is dict:
        if not isinstance(data, dict):
            raise input_error(f"'{key}' is {data!r}, not a mapping", where=where,
                              fix=f"write '{key}' as {{name: value, ...}}")
        for name, item in data.items():
            _check_tree(item, args[1], f"{key}.{name}", where)
        return
    ok = {
        float: (isinstance(data, (int, float)) and not isinstance(data, bool))
        or (isinstance(data, str) and _is_number(data)),
        int: isinstance(data, int) and not isinstance(data, bool),
        bool: isinstance(data, bool),
        str: isinstance(data, str),
    }.get(schema, True)
    if not ok:
        raise input_error(f"'{key}' is {data!r}, not a {_type_name(schema)}", where=where,
                          fix=f"give '{key}' a value of type {_type_name(schema)}")


def scenario_from_yaml(text: str, *, where: str = "scenario", defaults: Scenario | None = None
                       ) -> Scenario:
    """Parse YAML ``text`` onto ``defaults`` (or ``Scenario()``), check it, return it.

    ``where`` names the source in error messages (a file name). Keys not in the YAML keep the
    default's value, so a second call with ``defaults=result`` layers overrides on a file.
    """
    try:
        raw = yaml_load(data=text) if text.strip() else {}
    except Exception as exc:  # the YAML parser's own error types vary
        msg = " ".join(str(exc).split())
        raise input_error(f"is not valid YAML ({msg})", where=where,
                          fix="fix the YAML syntax (indentation, 'key: value')") from None
    from palpate.checks import check_unique_keys

    check_unique_keys(text, where=where)  # the reader would keep the last value silently
    _check_tree(raw or {}, Scenario, "", where)
    base = defaults if defaults is not None else Scenario()
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text if text.strip() else "{}",
                                   defaults=base)
    except Exception as exc:  # RuntimeError, ValueError, the YAML reader's own errors
        raise input_error(f"could not be read as a scenario ({exc})", where=where,
                          fix="check the named key against palpate/diagrams/scenario.py") from None
    if scenario.surface.mesh and where.endswith((".yaml", ".yml")):
        mesh = Path(scenario.surface.mesh).expanduser()
        if not mesh.is_absolute() and not mesh.exists():
            candidate = Path(where).parent / mesh
            if candidate.exists():
                scenario.surface.mesh = str(candidate)
    return validate(scenario, where=where)


def load_scenario(path: str | os.PathLike | None = None, *, overrides: str = "") -> Scenario:
    """Load a scenario file (``None``: the defaults), then layer the YAML text ``overrides``."""
    if path is None:
        scenario = validate(Scenario(), where="default scenario")
    else:
        p = Path(path)
        text = read_user_text(p, fix="give the path of a scenario YAML file",
                              max_bytes=16 * 1024 * 1024)
        scenario = scenario_from_yaml(text, where=str(p))
    if overrides.strip():
        scenario = scenario_from_yaml(overrides, where="scenario overrides", defaults=scenario)
    return scenario


def scenario_to_yaml(scenario: Scenario) -> str:
    """Every field of ``scenario`` as YAML (loads back to an equal Scenario)."""
    return yaml_dump_typed(scenario)


def scenarios_equal(a: Scenario, b: Scenario) -> bool:
    """Field-by-field equality (MultibodyPlantConfig has no ``__eq__``)."""
    return scenario_to_yaml(a) == scenario_to_yaml(b)


def default_scenario_path() -> Path:
    """The bundled default scenario, ``models/scenarios/default.yaml``."""
    return Path(palpate.models.__file__).parent / "scenarios" / "default.yaml"


__all__ = [
    "ATMOSPHERE_KPA", "BarometerConfig", "ImuAxisConfig", "MagnetometerConfig", "ModuleConfig",
    "Scenario", "ServoConfig", "SurfaceConfig", "SurveyConfig", "TableConfig",
    "VisualizationConfig", "default_scenario_path", "load_scenario", "scenario_from_yaml",
    "scenario_to_yaml", "scenarios_equal",
]
