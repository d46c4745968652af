"""The survey diagram: station + kinematics + fusion + contact detector + probe controller +
surface estimator (+ Meshcat), and :func:`run_survey`, the whole thesis experiment.

Wiring (port names of docs/ARCHITECTURE.md only, so ``hardware=True`` runs unchanged)::

    station.arm_position_measured --> kinematics --X_WE--> controller
    station.imu_accel_S/gyro_S/mag_S --> fusion (Madgwick, thesis 3.2.4) --q_NS--> controller
    station.pressure_kPa (+ imu_gyro_S) --> contact_detector --in_contact, excess--> controller
    controller.arm_position_command --> station.arm_position_command
    controller.contacts --> surface_estimator

Sim-only ``sim_*`` ports are logged for the report's truth columns when the station has them
and never feed the loop.  Frames and units: docs/ARCHITECTURE.md (W base, E end effector,
S sensor, F face centre, N filter earth frame; SI units).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from threadpoolctl import threadpool_limits

from palpate.diagrams.contract import CONTRACT_OUTPUTS, IMU_PORTS
from palpate.diagrams.runner import make_simulator, run_until_done
from palpate.diagrams.scenario import Scenario
from palpate.diagrams.station import frame_poses_from_states, make_station
from palpate.errors import input_error
from palpate.models import FACE_FRAME, SENSOR_FRAME
from palpate.models import tactile_module as tm
from palpate.systems.adaptive import AdaptivePlanner, ik_reach_predicate
from palpate.systems.arm_ik import PITCH_DOWN, fk_X_WE, solve_probe_ik
from palpate.systems.contact_detector import ContactDetector, DetectorConfig
from palpate.systems.imu_fusion import MadgwickFilter
from palpate.systems.kinematics import ArmKinematics
from palpate.systems.motion_monitor import MonitorConfig, MotionMonitor, ServoModel
from palpate.systems.servo import profile_limits
from palpate.systems.probe_controller import (ControllerConfig, ModuleGeometry, ProbeController,
                                              ProbeControllerSystem, ProbeState)
from palpate.systems.sensor_calibration import SensorCorrection
from palpate.systems.surface_estimator import DEFAULT_METHOD, SurfaceEstimator
from palpate.systems.survey_plan import plan_lines

LOG_PERIOD_S = 0.01
"""Sampling period of the recorded streams [s] (100 Hz: the IMU's rate)."""


class ArmProbeKinematics:
    """:class:`~palpate.systems.probe_controller.ProbeKinematics` over the analytic arm model:
    the face centre F (untilted, ``P_EF``) placed with the end effector pointing straight down."""

    def solve(self, p_WF, q_near, pitch: float = 0.0):
        """``pitch`` [rad]: the pad tilted by the wrist from pointing straight down (issue 33;
        positive: the face's low edge away from the arm)."""
        return solve_probe_ik(p_WF, p_ET=tm.P_EF, q_current=q_near, pitch=PITCH_DOWN + pitch)

    def forward(self, q):
        X = fk_X_WE(q)
        return X[:3, :3], X[:3, 3]


def module_geometry(scenario: Scenario) -> ModuleGeometry:
    """The pad's pivot, face and axial compliance (models/tactile_module.py; scenario.module)."""
    k = getattr(scenario.module, "compression_stiffness_N_per_m", 0.0)
    gain = scenario.barometer.kPa_per_N
    return ModuleGeometry(p_EP=tuple(tm.P_EP), p_PF_S=(0.0, 0.0, -tm.H_PIVOT),
                          R_ES=tuple(map(tuple, tm.R_ES)),
                          compression_m_per_kPa=(1.0 / (gain * k)) if k > 0 else 0.0)


def controller_config(scenario: Scenario) -> ControllerConfig:
    """Controller limits from ``scenario.survey`` (force limit through the barometer's gain)."""
    v, top = scenario.survey, scenario.table.top_z
    v_joint, a_joint = profile_limits(scenario.hardware.profile_velocity,
                                      scenario.hardware.profile_acceleration)
    return ControllerConfig(
        safe_z_m=top + v.safe_height_m, table_z_m=top,
        descent_speed_m_s=v.descent_speed_mps, dwell_min_s=min(0.1, v.dwell_s),
        dwell_max_s=max(2.0 * v.dwell_s, 0.2), max_below_m=v.max_overtravel_m,
        max_excess_kPa=v.force_limit_N * scenario.barometer.kPa_per_N,
        calibrate_s=2.0 * FUSION_CALIBRATION_S + 0.2,
        pad_half_width_m=0.5 * tm.PAD_SIZE[0],
        joint_speed_limit_rad_s=JOINT_PROFILE_SHARE[0] * v_joint,
        joint_accel_limit_rad_s2=JOINT_PROFILE_SHARE[1] * a_joint)


def make_monitor(scenario: Scenario, hardware: bool = False) -> MotionMonitor:
    """The motion monitor with the station's servo model: the XM430 profile the station
    configures (``scenario.hardware``) run on the commands the servos execute (the last
    tick's), compared with the positions read back in the same bus cycle.  On the hardware
    station the read-back may be up to 3 control periods late (bus write, read) and the loop
    is paced to the wall clock, so a late tick (a loaded host) sees the servos further on than
    its clock says: the model's window is 3 periods and the limits are
    :data:`MONITOR_ON_HARDWARE` (still a third of the raw-command monitor's 0.3 rad)."""
    v_joint, a_joint = profile_limits(scenario.hardware.profile_velocity,
                                      scenario.hardware.profile_acceleration)
    if hardware:
        return MotionMonitor(MONITOR_ON_HARDWARE, ServoModel(
            v_joint, a_joint, delay_s=3.0 * scenario.hardware.control_period_s))
    return MotionMonitor(MONITOR_WITH_SERVO_MODEL, ServoModel(v_joint, a_joint))


MONITOR_WITH_SERVO_MODEL = MonitorConfig(track_rad=0.02, track_s=0.01)
"""Tracking limits against the servo model (systems/motion_monitor.py; docs/survey.md: the
residual of clean surveys stays under 0.0075 rad, at the default region and at the edge of the
reach): 0.02 rad on two consecutive ticks, so a joint stopped by an obstacle while it turns at
0.9 rad/s is named within 50 ms of the hit (one read-back tick, 22 ms to fall 0.02 rad behind,
one tick to confirm)."""

MONITOR_ON_HARDWARE = MonitorConfig(track_rad=0.1, track_s=0.1)
"""Tracking limits against the servo model on the hardware station (wall-clock paced; measured
in hardware-in-the-loop deploys on a loaded 2-core host: residuals up to 0.04 rad)."""

JOINT_PROFILE_SHARE = (0.8, 0.8)
"""Share of the servos' Profile Velocity and Profile Acceleration the controller's timed paths
use: the XM430 re-plans its own profile towards each new goal, so a commanded motion within
these shares is followed with a lag of a few milliradians instead of being clipped."""


def make_adaptive_planner(scenario: Scenario):
    """The :class:`~palpate.systems.adaptive.AdaptivePlanner` of ``scenario.survey.adaptive``
    (None when it is off): region, budget, tolerance, seed grid, and a reachability predicate
    checking the probe IK at the heights the controller checks (transit down to its floor)."""
    a = scenario.survey.adaptive
    if not a.enabled:
        return None
    cfg = controller_config(scenario)
    floor = cfg.table_z_m + cfg.table_clearance_m           # as ProbePlanner.floor_z
    if cfg.expected_z_m is not None:
        floor = max(floor, cfg.expected_z_m - cfg.max_below_m)
    zs = np.linspace(cfg.safe_z_m, floor, max(2, cfg.reach_samples))
    return AdaptivePlanner(tuple(scenario.survey.region), int(a.budget), float(a.tolerance_m),
                           tuple(int(k) for k in a.seed_grid), reachable=ik_reach_predicate(zs),
                           acquisition=a.acquisition)


def follow_up_budget(scenario: Scenario) -> int:
    """The most follow-up probes of ``scenario.survey.follow_up`` (issue 33): N as given, 0
    off, -1 (the default) 40 % of the grid's probes (of the adaptive budget): the issue's
    target of at most 40 % more probes for a survey that resolves what the grid could not."""
    from palpate.systems.follow_up import default_budget

    v = scenario.survey
    if v.follow_up >= 0:
        return int(v.follow_up)
    return default_budget(v.adaptive.budget if v.adaptive.enabled else v.lines * v.points)


def make_follow_up_planner(scenario: Scenario):
    """The :class:`~palpate.systems.follow_up.FollowUpPlanner` of the scenario (None: off)."""
    import math

    from palpate.systems.follow_up import FollowUpConfig, FollowUpPlanner

    budget = follow_up_budget(scenario)
    if budget <= 0:
        return None
    return FollowUpPlanner(budget, FollowUpConfig(
        pitch_rad=math.radians(scenario.survey.follow_up_pitch_deg)),
        region=tuple(scenario.survey.region))


def make_plan(scenario: Scenario, planner=None):
    """The probe targets in visiting order: the grid's lines, or the adaptive seed plan (of
    ``planner``, else of :func:`make_adaptive_planner`) when ``survey.adaptive`` is on."""
    if planner is None:
        planner = make_adaptive_planner(scenario)
    if planner is not None:
        plan = planner.seed_plan()
        if not plan:
            raise input_error("no seed probe of the adaptive survey is reachable",
                              where="scenario survey.region",
                              fix="move survey.region into the arm's reach")
        return plan
    v = scenario.survey
    if v.lines < 2 or v.points < 2:
        raise input_error(f"the grid {v.lines}x{v.points} is smaller than 2x2",
                          where="scenario survey.lines/points",
                          fix="a surface needs at least 2 lines of 2 points")
    return plan_lines(tuple(v.region), v.lines, v.points)


FUSION_CALIBRATION_S = 1.0
"""Still window of the filter's gyroscope-bias calibration [s]; the controller holds the
alignment pose for twice that (a window that overlaps motion is rejected and restarted)."""


def _make_fusion(scenario: Scenario):
    """The Madgwick filter LeafSystem (9-axis) at the IMU's rate with a still-period gyroscope
    bias calibration (thesis 3.2.4)."""
    return MadgwickFilter(rate_hz=scenario.gyroscope.rate_hz, beta=0.1,
                          calibration_s=FUSION_CALIBRATION_S)


@dataclasses.dataclass
class SurveyDiagram:
    diagram: object
    station: object
    controller: ProbeControllerSystem
    estimator: SurfaceEstimator
    loggers: dict
    plan: list
    kinematics: ArmKinematics | None = None
    # How many probes the run makes at most: the adaptive planner's budget, else the plan's length.
    probe_budget: int = 0


def build_survey(scenario: Scenario, *, hardware: bool = False, meshcat=None,
                 method: str = DEFAULT_METHOD, log: bool = True,
                 calibration=None,
                 controller_overrides: dict | None = None, plan=None) -> SurveyDiagram:
    """Build the survey Diagram around ``make_station(scenario, hardware)``.

    ``plan``: the probe targets to visit (default :func:`make_plan`; ``palpate deploy --resume``
    passes the ones not yet recorded). With ``survey.adaptive`` on, more are planned online.

    ``calibration``: a :class:`palpate.systems.sensor_calibration.Calibration`; when given, a
    ``sensor_correction`` system (gyroscope bias, magnetometer hard/soft iron, chip-to-S
    alignment) sits between the station's IMU ports and everything that reads them.
    ``controller_overrides`` replaces fields of :func:`controller_config` (benchmarks and tests,
    e.g. ``{"prediction_offset_m": -0.005}``).
    """
    adaptive = make_adaptive_planner(scenario)
    plan = make_plan(scenario, adaptive) if plan is None else tuple(plan)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(scenario, hardware=hardware,
                                                              meshcat=meshcat))
    kin = builder.AddNamedSystem("kinematics", ArmKinematics())
    fusion = builder.AddNamedSystem("fusion", _make_fusion(scenario))
    detector = builder.AddNamedSystem("contact_detector", ContactDetector(
        DetectorConfig(), period_s=1.0 / scenario.barometer.rate_hz))
    cfg = dataclasses.replace(controller_config(scenario), **(controller_overrides or {}))
    core = ProbeController(plan, ArmProbeKinematics(), cfg, module_geometry(scenario),
                           adaptive=adaptive, monitor=make_monitor(scenario, hardware),
                           follow_up=make_follow_up_planner(scenario))
    refusals, _ = core.check_plan(scenario.servo.q0)
    if refusals:
        raise input_error(refusals[0], where="survey plan (checked before the run)",
                          fix="the probes' moves must stay on one IK branch"
                              + (f"; {len(refusals) - 1} more probe(s) likewise"
                                 if len(refusals) > 1 else ""))
    controller = builder.AddNamedSystem("probe_controller", ProbeControllerSystem(
        core, period_s=scenario.hardware.control_period_s))
    estimator = builder.AddNamedSystem("surface_estimator", SurfaceEstimator(
        method=method, plane="median" if adaptive is not None else "mean"))

    out = station.GetOutputPort
    if calibration is not None:
        fix = builder.AddNamedSystem("sensor_correction", SensorCorrection(calibration))
        for n in ("accel", "gyro", "mag"):
            builder.Connect(station.GetOutputPort(f"imu_{n}_S"), fix.GetInputPort(f"imu_{n}_C"))

        def out(name):
            if name in IMU_PORTS:
                return fix.GetOutputPort(name)
            return station.GetOutputPort(name)
    builder.Connect(out("arm_position_measured"), kin.GetInputPort("arm_position_measured"))
    for name in IMU_PORTS:
        builder.Connect(out(name), fusion.GetInputPort(name))
    builder.Connect(out("pressure_kPa"), detector.GetInputPort("pressure_kPa"))
    builder.Connect(out("imu_gyro_S"), detector.GetInputPort("imu_gyro_S"))
    builder.Connect(out("arm_position_measured"), controller.GetInputPort("arm_position_measured"))
    builder.Connect(kin.GetOutputPort("X_WE"), controller.GetInputPort("X_WE"))
    builder.Connect(fusion.GetOutputPort("q_NS"), controller.GetInputPort("q_NS"))
    builder.Connect(out("imu_gyro_S"), controller.GetInputPort("imu_gyro_S"))
    builder.Connect(out("imu_accel_S"), controller.GetInputPort("imu_accel_S"))
    if station.HasOutputPort("imu_frame"):  # the real stream: freshness by frame, not value
        builder.Connect(station.GetOutputPort("imu_frame"), controller.GetInputPort("imu_frame"))
    builder.Connect(detector.GetOutputPort("in_contact"), controller.GetInputPort("in_contact"))
    builder.Connect(detector.GetOutputPort("pressure_excess_kPa"),
                    controller.GetInputPort("pressure_excess_kPa"))
    builder.Connect(controller.GetOutputPort("arm_position_command"),
                    station.GetInputPort("arm_position_command"))
    builder.Connect(controller.GetOutputPort("contacts"), estimator.GetInputPort("contacts"))

    loggers = {}
    if log:
        def rec(name, port):
            loggers[name] = LogVectorOutput(port, builder, LOG_PERIOD_S)

        for name in CONTRACT_OUTPUTS:
            rec(name, out(name))
        rec("q_NS", fusion.GetOutputPort("q_NS"))
        rec("arm_position_command", controller.GetOutputPort("arm_position_command"))
        rec("phase", controller.GetOutputPort("phase"))
        rec("in_contact", detector.GetOutputPort("in_contact"))
        rec("pressure_excess_kPa", detector.GetOutputPort("pressure_excess_kPa"))
        # Poses are functions of logged joint states: computed once after the run
        # (:func:`_derived_logs`), not by a Python system at every logged sample.
        has = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
        if "sim_plant_state" in has:
            rec(_PLANT_STATE_LOG, out("sim_plant_state"))
        for name in ("sim_pad_force_N", "sim_pad_compression_N", "sim_contact_point_W"):
            if name in has:
                rec(name, out(name))
    diagram = builder.Build()
    diagram.set_name("survey")
    return SurveyDiagram(diagram, station, controller, estimator, loggers, plan, kin,
                         probe_budget=adaptive.config.budget if adaptive is not None else len(plan))


@dataclasses.dataclass
class SurveyResult:
    """What a survey produced (frames W, SI units)."""

    contacts: tuple
    misses: tuple
    status: ProbeState
    estimate: object
    logs: dict              # name -> (t (n,), data (n, k))
    sim_time_s: float
    wall_time_s: float
    plan: list
    cpu_time_s: float = float("nan")   # process CPU time of the run (the load-robust figure)
    # Simulation only: palpate.systems.collision_log.Collision records (non-pad geometry pairs
    # that began touching), in time order; () on hardware.
    collisions: tuple = ()


_PLANT_STATE_LOG = "_sim_plant_state"
"""Internal log of the station's ``sim_plant_state`` (the source of the true pose streams)."""


def _pose_rows(X: RigidTransform) -> np.ndarray:
    """(12,) [p (3); R row-major (9)] of a RigidTransform (the pose streams' layout)."""
    return np.concatenate([X.translation(), X.rotation().matrix().ravel()])


def _derived_logs(sd: SurveyDiagram, logs: dict) -> dict:
    """The pose streams from logged joint states, at the same sample times: ``X_WE`` (forward
    kinematics of ``arm_position_measured``, as the controller's ArmKinematics computes it) and,
    from the simulated station's ``sim_plant_state``, the true ``sim_X_WS_true`` and
    ``sim_X_WF_true``; each (t, (n, 12) rows [p; R row-major])."""
    out = {}
    if "arm_position_measured" in logs and sd.kinematics is not None:
        t, q = logs["arm_position_measured"]
        rows = np.array([_pose_rows(sd.kinematics.pose_at(qi)) for qi in q]).reshape(-1, 12)
        out["X_WE"] = (t, rows)
    if _PLANT_STATE_LOG in logs:
        t, x = logs[_PLANT_STATE_LOG]
        poses = frame_poses_from_states(sd.station, x, (FACE_FRAME, SENSOR_FRAME))
        out["sim_X_WF_true"] = (t.copy(), poses[FACE_FRAME])
        out["sim_X_WS_true"] = (t.copy(), poses[SENSOR_FRAME])
    return out


def survey_logs(sd: SurveyDiagram, context) -> dict:
    """Every logged signal of a run as ``{name: (t [s], data rows)}`` (frames as named in
    ``streams/README.md``), with the derived pose logs added."""
    logs = {}
    for name, logger in sd.loggers.items():
        log = logger.FindLog(context)
        logs[name] = (np.asarray(log.sample_times()).copy(), np.asarray(log.data()).T.copy())
    logs.update(_derived_logs(sd, logs))
    logs.pop(_PLANT_STATE_LOG, None)
    return logs


def survey_time_budget(scenario: Scenario, n_probes: int) -> float:
    """An upper bound on the simulated time of a survey [s]: beyond it the run is cut off."""
    v = scenario.survey
    descent = (v.safe_height_m + v.max_overtravel_m) / v.descent_speed_mps
    return 30.0 + n_probes * (descent + v.dwell_s + 10.0)


def run_survey(scenario: Scenario, *, hardware: bool = False, meshcat=None,
               method: str = DEFAULT_METHOD,
               progress: Callable[[int, int, float], None] | None = None,
               chunk_s: float = 0.5, real_time_rate: float = 0.0,
               calibration=None,
               controller_overrides: dict | None = None, plan=None) -> SurveyResult:
    """Build and run a whole survey; returns contacts, misses, the estimate and the logs.

    ``progress(done_probes, total_probes, sim_time_s)`` is called after every ``chunk_s`` of
    simulated time.  ``real_time_rate`` paces the simulator to the wall clock (0: as fast as
    possible; with ``hardware=True`` it is at least 1.0).  ``plan``: the probes to visit
    (default :func:`make_plan`; the plan check's verdict, palpate.app.preflight).
    """
    sd = build_survey(scenario, hardware=hardware, meshcat=meshcat, method=method,
                      calibration=calibration, controller_overrides=controller_overrides,
                      plan=plan)
    if hardware and real_time_rate <= 0.0:
        real_time_rate = 1.0          # the real arm runs on the wall clock
    simulator = make_simulator(sd.diagram, real_time_rate=real_time_rate)
    context = simulator.get_mutable_context()
    ctrl_ctx = sd.controller.GetMyContextFromRoot(context)
    total = sd.probe_budget
    budget = survey_time_budget(scenario, total + follow_up_budget(scenario))
    if meshcat is not None:
        meshcat.StartRecording()
    wall0, cpu0 = time.perf_counter(), time.process_time()

    def on_step(t: float) -> None:
        if progress is not None:
            s = sd.controller.probe_state(ctrl_ctx)
            progress(len(s.contacts) + len(s.misses), total, t)

    # One BLAS thread for the run (as in a sweep's Dask worker): the GP's solves here are of a
    # few dozen contacts, too small for a second thread to gain anything, while an OpenBLAS pool
    # spins between calls (measured: a third of the default survey's process CPU time).
    # Entered after the build, so every BLAS library the run uses is loaded and limited.
    with threadpool_limits(limits=1):
        run_until_done(simulator, end_time_s=budget, step_s=chunk_s, on_step=on_step)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    status = sd.controller.probe_state(ctrl_ctx)
    estimate = sd.estimator.GetOutputPort("surface_estimate").Eval(
        sd.estimator.GetMyContextFromRoot(context))
    collisions = ()
    station_ports = {sd.station.get_output_port(i).get_name()
                     for i in range(sd.station.num_output_ports())}
    if "sim_collisions" in station_ports:
        collisions = tuple(sd.station.GetOutputPort("sim_collisions").Eval(
            sd.station.GetMyContextFromRoot(context)))
    return SurveyResult(contacts=tuple(status.contacts), misses=tuple(status.misses),
                        status=status, estimate=estimate, logs=survey_logs(sd, context),
                        sim_time_s=float(context.get_time()), wall_time_s=wall,
                        plan=tuple(sd.plan) + tuple(status.record.added), cpu_time_s=cpu,
                        collisions=collisions)
