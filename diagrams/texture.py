"""The texture-exploration diagram (thesis 5.3): a textured station and the slide over it.

``make_texture_station(scenario, texture=..., ...)`` wraps ``make_station(scenario)``: the
station's raw sensor outputs pass through
:class:`palpate.systems.texture.TextureExcitationSystem` (driven by the station's true face and
sensor poses and pad force, its ``sim_*`` ports) before they are exported, so the wrapped station
exports the same contract ports (docs/ARCHITECTURE.md) with the texture's vibration in them, as if
the texture model sat inside the sensor system. Every ``sim_*`` port of the station is
re-exported, plus ``sim_texture_state`` ([u, x, theta, dp]). With ``hardware=True`` there is no
model to add (the real texture vibrates the real sensors): it returns the hardware station.

Wiring of the slide (contract port names only, so ``hardware=True`` runs unchanged)::

    station.pressure_kPa --> slide_controller --arm_position_command--> station

``run_texture_slide`` simulates it and returns the recorded streams as
:class:`palpate.systems.slide_streams.SlideStreams` plus the logs.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from palpate.diagrams.contract import (ARM_POSITION_COMMAND, ARM_POSITION_MEASURED, IMU_PORTS,
                                       PRESSURE, SENSOR_PORTS, SIM_PREFIX, check_station)
from palpate.diagrams.hardware_station import close_hardware_station
from palpate.diagrams.runner import make_simulator, run_until_done
from palpate.diagrams.scenario import Scenario
from palpate.diagrams.station import make_station, station_surface
from palpate.systems.slide_plan import SlideController, SlidePlan, SlideSupervisor
from palpate.systems.texture import (ExcitationParams, Texture, TextureExcitation,
                                     TextureExcitationSystem, TextureField,
                                     digitisers_from_scenario)
from palpate.systems.slide_streams import SlideStreams


class PoseVector(LeafSystem):
    """RigidTransform (abstract input ``X``) -> (12,) vector [p (3) m; R row-major (9)], for
    logging a pose port."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractInputPort("X", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorOutputPort("v", 12, self._calc)

    def _calc(self, context, output):
        X = self.get_input_port().Eval(context)
        output.SetFromVector(np.concatenate([X.translation(), X.rotation().matrix().ravel()]))


_RAW_TO_MODEL = tuple(zip(SENSOR_PORTS, ("accel_in", "gyro_in", "mag_in", "pressure_in")))


def make_texture_station(scenario: Scenario, *, texture: Texture, x_range: tuple[float, float],
                         y0: float, direction: float, params: ExcitationParams = ExcitationParams(),
                         hardware: bool = False, meshcat=None) -> Diagram:
    """The station of ``scenario`` with ``texture`` printed on its surface over x in
    ``x_range`` [m] (lines along y; arc length taken at y = ``y0``), for a slide toward
    ``sign(direction)`` along x. Same contract ports as ``make_station``; see the module
    docstring. The texture's random roughness is seeded by ``scenario.seed``."""
    if hardware:
        return make_station(scenario, hardware=True)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(scenario, meshcat=meshcat))
    field = TextureField(texture, station_surface(scenario), x_range=x_range, y0=y0,
                         params=params, seed=scenario.seed)
    model = TextureExcitation(field, direction=direction, kPa_per_N=scenario.barometer.kPa_per_N)
    dig = digitisers_from_scenario(scenario)
    tex = builder.AddNamedSystem("texture", TextureExcitationSystem(
        model, imu_rate_hz=scenario.accelerometer.rate_hz,
        baro_rate_hz=scenario.barometer.rate_hz, mag_rate_hz=scenario.magnetometer.rate_hz,
        accel=dig["accel"], gyro=dig["gyro"], mag=dig["mag"], baro=dig["baro"]))
    for raw, port in _RAW_TO_MODEL:
        builder.Connect(station.GetOutputPort(raw), tex.GetInputPort(port))
    builder.Connect(station.GetOutputPort("sim_X_WF_true"), tex.GetInputPort("X_WF"))
    builder.Connect(station.GetOutputPort("sim_X_WS_true"), tex.GetInputPort("X_WS"))
    builder.Connect(station.GetOutputPort("sim_pad_compression_N"),
                    tex.GetInputPort("compression_N"))
    builder.ExportInput(station.GetInputPort(ARM_POSITION_COMMAND), ARM_POSITION_COMMAND)
    builder.ExportOutput(station.GetOutputPort(ARM_POSITION_MEASURED), ARM_POSITION_MEASURED)
    for name in SENSOR_PORTS:
        builder.ExportOutput(tex.GetOutputPort(name), name)
    for i in range(station.num_output_ports()):
        name = station.get_output_port(i).get_name()
        if name.startswith(SIM_PREFIX):
            builder.ExportOutput(station.get_output_port(i), name)
    builder.ExportOutput(tex.GetOutputPort("texture_state"), SIM_PREFIX + "texture_state")
    diagram = builder.Build()
    diagram.set_name("texture_station")
    check_station(diagram, allow_sim=True)
    return diagram


@dataclasses.dataclass
class TextureRun:
    """One slide: the streams (SlideStreams), the logs name -> (t (n,), data (n, k)), the
    supervisor's outcome, timing and (hardware) pacing."""

    streams: SlideStreams
    logs: dict
    phase: str
    stop_reason: str
    max_excess_kPa: float
    baseline_kPa: float
    sim_time_s: float
    wall_time_s: float
    # Real-time pacing of a hardware slide (rate, slips, slipped_s); None in simulation.
    pacing: dict | None = None


@dataclasses.dataclass
class TextureSlideDiagram:
    """The built slide: the diagram, its station (simulated, textured or hardware), the
    supervisor (pure safety core, shared with the controller), the controller and the loggers."""

    diagram: Diagram
    station: Diagram
    supervisor: SlideSupervisor
    controller: SlideController
    loggers: dict
    plan: SlidePlan
    hardware: bool


def build_texture_slide(scenario: Scenario, plan: SlidePlan, *, texture: Texture | None,
                        params: ExcitationParams = ExcitationParams(), force_limit_N: float = 3.0,
                        hardware: bool = False, meshcat=None,
                        x_range: tuple[float, float] | None = None) -> TextureSlideDiagram:
    """The slide diagram around the (textured) station (module docstring); ``texture=None``:
    the plain station. The force limit is checked through the barometer's gain
    (``scenario.barometer.kPa_per_N``)."""
    builder = DiagramBuilder()
    if texture is None or hardware:
        station = builder.AddNamedSystem("station", make_station(
            scenario, hardware=hardware, meshcat=meshcat))
    else:
        lo, hi = sorted((plan.x_start, plan.x_end))
        xr = x_range if x_range is not None else (lo - 0.03, hi + 0.03)
        station = builder.AddNamedSystem("station", make_texture_station(
            scenario, texture=texture, x_range=xr, y0=plan.y0, direction=plan.direction,
            params=params, meshcat=meshcat))
    supervisor = SlideSupervisor(plan, max_excess_kPa=force_limit_N * scenario.barometer.kPa_per_N)
    ctrl = builder.AddNamedSystem("slide_controller", SlideController(
        supervisor, period_s=scenario.hardware.control_period_s))
    builder.Connect(station.GetOutputPort(PRESSURE), ctrl.GetInputPort(PRESSURE))
    builder.Connect(ctrl.GetOutputPort(ARM_POSITION_COMMAND),
                    station.GetInputPort(ARM_POSITION_COMMAND))
    loggers = {}
    imu_period = 1.0 / scenario.accelerometer.rate_hz
    for name in (ARM_POSITION_MEASURED, *IMU_PORTS):
        loggers[name] = LogVectorOutput(station.GetOutputPort(name), builder, imu_period)
    loggers[PRESSURE] = LogVectorOutput(station.GetOutputPort(PRESSURE), builder,
                                        1.0 / scenario.barometer.rate_hz)
    loggers[ARM_POSITION_COMMAND] = LogVectorOutput(ctrl.GetOutputPort(ARM_POSITION_COMMAND),
                                                    builder, imu_period)
    loggers["phase"] = LogVectorOutput(ctrl.GetOutputPort("phase"), builder, imu_period)
    names = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    for name in ("sim_pad_compression_N", "sim_texture_state", "sim_pad_force_N"):
        if name in names:
            loggers[name] = LogVectorOutput(station.GetOutputPort(name), builder, imu_period)
    if "sim_X_WF_true" in names:
        pose = builder.AddNamedSystem("X_WF_true_vector", PoseVector())
        builder.Connect(station.GetOutputPort("sim_X_WF_true"), pose.get_input_port())
        loggers["sim_X_WF_true"] = LogVectorOutput(pose.get_output_port(), builder, imu_period)
    diagram = builder.Build()
    diagram.set_name("texture_slide")
    return TextureSlideDiagram(diagram, station, supervisor, ctrl, loggers, plan, hardware)


def slide_time_budget(sd: TextureSlideDiagram) -> float:
    """Simulated time [s] past which a slide run is cut off: the controller's latest end (a
    stop at the plan's end, then the lift) plus a second."""
    return sd.controller.end_time_s + 1.0


def slide_result(sd: TextureSlideDiagram, context, wall_s: float) -> TextureRun:
    """The TextureRun of a slide diagram at the end of its simulation (logs copied out)."""
    logs = {}
    for name, logger in sd.loggers.items():
        log = logger.FindLog(context)
        logs[name] = (np.asarray(log.sample_times()).copy(), np.asarray(log.data()).T.copy())
    plan = sd.plan
    outcome = sd.controller.outcome(sd.controller.GetMyContextFromRoot(context))
    streams = SlideStreams(
        t_imu=logs["imu_accel_S"][0], accel_S=logs["imu_accel_S"][1],
        gyro_S=logs["imu_gyro_S"][1], mag_S=logs["imu_mag_S"][1],
        t_baro=logs["pressure_kPa"][0], pressure_kPa=logs["pressure_kPa"][1][:, 0],
        window=(plan.window[0] + 0.2, plan.window[1] - 0.1), speed_m_s=plan.speed_m_s)
    return TextureRun(streams=streams, logs=logs, **outcome,
                      sim_time_s=float(context.get_time()), wall_time_s=wall_s)


def run_texture_slide(scenario: Scenario, plan: SlidePlan, *, texture: Texture | None,
                      params: ExcitationParams = ExcitationParams(), force_limit_N: float = 3.0,
                      hardware: bool = False, meshcat=None, real_time_rate: float = 0.0,
                      x_range: tuple[float, float] | None = None) -> TextureRun:
    """Build the slide diagram (:func:`build_texture_slide`) and run ``plan`` to its end (or a
    safety stop).

    ``hardware=True``: the same slide over ``make_station(scenario, hardware=True)`` (the arm and
    the tactile module at ``scenario.hardware``'s ports; pass ``real_time_rate=1.0``); the
    station is closed (arm holding) when the run ends or fails. ``palpate texture record`` runs
    the hardware slide with the safeties of ``palpate deploy`` instead (palpate.app.texture.record).
    """
    sd = build_texture_slide(scenario, plan, texture=texture, params=params,
                             force_limit_N=force_limit_N, hardware=hardware, meshcat=meshcat,
                             x_range=x_range)
    simulator = make_simulator(sd.diagram, real_time_rate=real_time_rate)
    wall0 = time.perf_counter()
    try:
        # The slide controller ends the run (plan done, or stopped and lifted); the budget
        # only guards against a controller that never does.
        run_until_done(simulator, end_time_s=slide_time_budget(sd), step_s=0.5)
    finally:
        if hardware:
            close_hardware_station(sd.station)
    return slide_result(sd, simulator.get_context(), time.perf_counter() - wall0)


__all__ = ["PoseVector", "TextureRun", "TextureSlideDiagram", "build_texture_slide",
           "make_texture_station", "run_texture_slide", "slide_result"]
