"""Probe controller state machine, closed-loop against a small kinematic world (no Drake physics).

The world: a Cartesian "arm" whose joints are the end-effector position (q = p_WE, 0), pointing
straight down, following its command with a first-order lag; a planar surface; a pad that tilts
to the surface normal when pressed; a barometer whose excess is proportional to the penetration
(plus MPL115A2-sized noise) feeding the real contact detector core.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from palpate.errors import InputError, UnreachableError
from palpate.systems.contact_detector import DetectorConfig, DetectorState, detector_step
from palpate.systems.probe_controller import (PHASES, ControllerConfig, ModuleGeometry,
                                              ProbeController, ProbeControllerSystem, ProbeInputs,
                                              angle_deg, approach_R_WE, quat_to_R)
from palpate.systems.survey_plan import plan_lines

K_KPA_PER_M = 1000.0      # barometer excess per metre of pad compression in the world below
GEO = ModuleGeometry(compression_m_per_kPa=1.0 / K_KPA_PER_M)
R_DOWN = approach_R_WE(0.0)
DT = 0.01


class CartesianArm:
    """q = (x_E, y_E, z_E, 0); reach limited to x_F <= x_max."""

    def __init__(self, x_max=1.0):
        self.x_max = x_max

    def solve(self, p_WF, q_near):
        p_WF = np.asarray(p_WF, float)
        if p_WF[0] > self.x_max:
            raise UnreachableError(f"target {p_WF} beyond reach: x > {self.x_max} m (joint2)")
        return np.append(p_WF - R_DOWN @ GEO.p_EF(), 0.0)

    def forward(self, q):
        return R_DOWN, np.asarray(q[:3], float)


def rot_between(a, b):
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


class World:
    """Plane z = h0 + sx*x + sy*y (optionally with holes), pad, barometer, IMU."""

    def __init__(self, *, h0=0.03, sx=0.15, sy=-0.1, kpa_per_m=K_KPA_PER_M, holes=(), seed=0,
                 R_WN=None, lag_s=0.02, frozen_arm=False, stale_after=None):
        self.h0, self.sx, self.sy = h0, sx, sy
        self.k = kpa_per_m
        self.holes = holes
        self.rng = np.random.default_rng(seed)
        yaw = 0.7
        self.R_WN = R_WN if R_WN is not None else np.array(
            [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        self.lag = lag_s
        self.frozen = frozen_arm
        self.stale_after = stale_after
        self.q = CartesianArm().solve([0.15, 0.0, 0.10], None)
        self.det = DetectorState()
        self.det_cfg = DetectorConfig()
        self.last_imu = None

    def height(self, x, y):
        for (hx, hy, r) in self.holes:
            if math.hypot(x - hx, y - hy) < r:
                return -1.0
        return self.h0 + self.sx * x + self.sy * y

    def normal(self):
        n = np.array([-self.sx, -self.sy, 1.0])
        return n / np.linalg.norm(n)

    def sense(self, t, q_cmd):
        if q_cmd is not None and not self.frozen:
            a = 1.0 - math.exp(-DT / self.lag)
            self.q = self.q + a * (q_cmd - self.q)
        R_WE, p_WE = CartesianArm().forward(self.q)
        p_F = p_WE + R_WE @ GEO.p_EF()
        depth = self.height(p_F[0], p_F[1]) - p_F[2]
        R_WS = R_WE @ np.asarray(GEO.R_ES)
        if depth > 0:
            R_WS = rot_between(R_WS[:, 2], self.normal()) @ R_WS
        pressure = 100.0 + self.k * max(depth, 0.0) + self.rng.normal(0, 0.03)
        moving = q_cmd is not None and np.linalg.norm(q_cmd - self.q) > 1e-4
        gyro = self.rng.normal(0, 0.05 if moving else 0.002, 3)
        accel = R_WS.T @ np.array([0, 0, 9.81]) + self.rng.normal(0, 0.02, 3)
        if self.stale_after is not None and t >= self.stale_after:
            gyro, accel = self.last_imu
        self.last_imu = (gyro, accel)
        self.det = detector_step(self.det_cfg, self.det, t, pressure, gyro)
        R_NS = self.R_WN.T @ R_WS
        return ProbeInputs(t=t, q=self.q.copy(), R_WE=R_WE, p_WE=p_WE, R_NS=R_NS, gyro_S=gyro,
                           accel_S=accel, in_contact=self.det.in_contact,
                           excess_kPa=self.det.excess_kPa), depth, p_F


def run(controller, world, t_end=200.0):
    s = controller.initial_state()
    t = 0.0
    log = {"depth": [], "z_F": [], "x_cmd": [], "q_cmd": [], "phase": []}
    while t < t_end and not controller.done(s):
        u, depth, p_F = world.sense(t, s.q_cmd)
        s = controller.step(s, u)
        log["depth"].append(depth)
        log["z_F"].append(p_F[2])
        log["phase"].append(s.phase)
        if s.q_cmd is not None:
            log["q_cmd"].append(s.q_cmd.copy())
        t += DT
    return s, {k: np.array(v) for k, v in log.items()}


PLAN = plan_lines((0.12, -0.03, 0.20, 0.03), 3, 3)
CFG = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5)


def test_full_survey_records_every_contact_on_the_surface():
    world = World()
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, log = run(ctrl, world)
    assert s.phase == "DONE", s.stop_reason
    assert len(s.contacts) == 9 and not s.misses
    assert [(c.line, c.index) for c in s.contacts] == [(t.line, t.index) for t in PLAN]
    # The alignment recovered the filter's earth frame (thesis 3.3.4).
    assert angle_deg(s.R_WN[:, 0], world.R_WN[:, 0]) < 1e-6
    for c, tg in zip(s.contacts, PLAN):
        # Pressed to press_kPa = 5 mm of compression, which the module geometry takes back out
        # (to the barometer noise, 0.03 kPa = 0.03 mm); the pivot-to-face tilt geometry moves the
        # face centre by under 2 mm * (1 - cos 10 deg) + 2 mm * sin(10 deg) * slope < 0.1 mm.
        assert abs(c.p_W[2] - world.height(c.p_W[0], c.p_W[1])) < 0.3e-3
        assert abs(c.p_W[0] - tg.x) < 1e-3 and abs(c.p_W[1] - tg.y) < 1e-3
        assert angle_deg(c.n_W, world.normal()) < 0.01
    # Pressed to press_kPa, never to the force limit; F never went below the table clearance.
    assert CFG.press_kPa <= s.max_excess_kPa < CFG.max_excess_kPa
    assert log["z_F"].min() > CFG.table_z_m + CFG.table_clearance_m - 1e-3


def test_hole_records_a_miss_and_never_drives_into_the_table():
    tg = PLAN[4]
    world = World(holes=[(tg.x, tg.y, 0.01)])
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, log = run(ctrl, world)
    assert s.phase == "DONE"
    assert len(s.contacts) == 8
    assert [(m.line, m.index) for m in s.misses] == [(tg.line, tg.index)]
    assert "no contact" in s.misses[0].reason
    assert log["z_F"].min() >= CFG.table_z_m + CFG.table_clearance_m - 0.5e-3


def test_expected_surface_limits_descent():
    tg = PLAN[0]
    world = World(holes=[(tg.x, tg.y, 0.01)])
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, expected_z_m=0.05, max_below_m=0.01)
    ctrl = ProbeController(PLAN[:2], CartesianArm(), cfg, GEO)
    s, log = run(ctrl, world)
    assert s.misses[0].line == tg.line and s.misses[0].index == tg.index
    # Never below expected - max_below (plus the servo lag of one tick).
    assert log["z_F"].min() >= 0.04 - 0.5e-3


def test_force_limit_aborts_the_probe_and_goes_on():
    world = World(kpa_per_m=20000.0)       # a very stiff contact: 20 kPa/mm
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, max_excess_kPa=2.0, press_kPa=1.0)
    ctrl = ProbeController(PLAN[:3], CartesianArm(), cfg, GEO)
    s, log = run(ctrl, world)
    assert s.phase == "DONE"
    forced = [m for m in s.misses if "force limit" in m.reason]
    assert forced, s.misses
    # After the limit the controller retracts: the press never went deeper than 0.5 mm.
    assert log["depth"].max() < 0.5e-3
    assert len(s.contacts) + len(s.misses) == 3


def test_unreachable_target_is_skipped_before_moving():
    ctrl = ProbeController(PLAN, CartesianArm(x_max=0.17), CFG, GEO)
    s, log = run(ctrl, World())
    assert s.phase == "DONE"
    far = [t for t in PLAN if t.x > 0.17]
    assert sorted((m.line, m.index) for m in s.misses) == sorted((t.line, t.index) for t in far)
    assert all("unreachable" in m.reason for m in s.misses)
    x_F_cmd = log["q_cmd"][:, 0] + (R_DOWN @ GEO.p_EF())[0]
    assert x_F_cmd.max() <= 0.17 + 1e-9


def test_stale_imu_stops_and_holds():
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, log = run(ctrl, World(stale_after=3.0))
    assert s.phase == "STOPPED" and "stale" in s.stop_reason
    # Stopped within stale_s (+ one tick) of the freeze, holding a constant command.
    n_stop = list(log["phase"]).index("STOPPED")
    assert 3.0 + CFG.stale_s <= n_stop * DT <= 3.0 + CFG.stale_s + 2 * DT
    assert np.ptp(log["q_cmd"][n_stop:], axis=0).max() == 0.0


def test_unexpected_contact_in_transit_stops():
    world = World(h0=0.07, sx=0.0, sy=0.0)   # a surface above the safe height's reach
    ctrl = ProbeController(PLAN, CartesianArm(), ControllerConfig(safe_z_m=0.075, calibrate_s=0.5))
    s, log = run(ctrl, world)
    assert s.phase in ("STOPPED", "DONE")
    if s.phase == "STOPPED":
        assert "unexpected contact" in s.stop_reason
    assert log["depth"].max() < 0.01


def test_arm_that_does_not_move_stops():
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    s, _ = run(ctrl, World(frozen_arm=True), t_end=30.0)
    assert s.phase == "STOPPED" and "did not reach" in s.stop_reason


def test_alignment_pose_unreachable_stops_immediately():
    ctrl = ProbeController(PLAN, CartesianArm(x_max=0.05), CFG, GEO)
    s, _ = run(ctrl, World(), t_end=1.0)
    assert s.phase == "STOPPED" and "alignment pose unreachable" in s.stop_reason


def test_bad_config_names_field():
    with pytest.raises(InputError, match="descent_speed_m_s"):
        ControllerConfig(descent_speed_m_s=0.0)
    with pytest.raises(InputError, match="safe_z_m"):
        ControllerConfig(safe_z_m=0.001)


def test_quaternion_matches_drake():
    q = np.array([0.3, -0.5, 0.2, 0.7])
    q /= np.linalg.norm(q)
    from pydrake.common.eigen_geometry import Quaternion
    np.testing.assert_allclose(quat_to_R(q), RotationMatrix(Quaternion(q)).matrix(), atol=1e-12)


def test_leaf_system_through_context():
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO)
    system = ProbeControllerSystem(ctrl, period_s=DT)
    context = system.CreateDefaultContext()
    q0 = CartesianArm().solve([0.10, 0.0, 0.06], None)
    R_WE, p_WE = CartesianArm().forward(q0)
    system.GetInputPort("arm_position_measured").FixValue(context, q0)
    system.GetInputPort("X_WE").FixValue(context, RigidTransform(RotationMatrix(R_WE), p_WE))
    system.GetInputPort("q_NS").FixValue(context, [1.0, 0.0, 0.0, 0.0])
    system.GetInputPort("imu_gyro_S").FixValue(context, [0.001, 0.0, 0.0])
    system.GetInputPort("imu_accel_S").FixValue(context, [0.0, 0.0, 9.81])
    system.GetInputPort("in_contact").FixValue(context, [0.0])
    system.GetInputPort("pressure_excess_kPa").FixValue(context, [0.0])
    # Before any tick the command is the measured position.
    np.testing.assert_array_equal(system.GetOutputPort("arm_position_command").Eval(context), q0)
    from pydrake.systems.analysis import Simulator
    simulator = Simulator(system, context)
    simulator.AdvanceTo(DT / 2)          # the tick at t = 0
    assert PHASES[int(system.GetOutputPort("phase").Eval(context)[0])] == "ALIGN_MOVE"
    assert system.GetOutputPort("contacts").Eval(context) == ()
    # First command of the joint-space move: still at the start (frac 0).
    np.testing.assert_allclose(system.GetOutputPort("arm_position_command").Eval(context), q0)


def test_tilt_normal_mode_is_immune_to_heading_error():
    """A magnetometer heading error that changes after the alignment (e.g. hard iron as the
    pad yaws) rotates the aligned normal about the vertical; the tilt mode takes the heading
    from kinematics and the tilt from the filter, so it keeps the normal exact."""
    class HeadingError(World):
        def sense(self, t, q_cmd):
            u, depth, p_F = super().sense(t, q_cmd)
            err = math.radians(8.0) if t > 3.0 else 0.0     # appears after the alignment
            Rz = np.array([[math.cos(err), -math.sin(err), 0], [math.sin(err), math.cos(err), 0],
                           [0, 0, 1]])
            import dataclasses
            return dataclasses.replace(u, R_NS=Rz @ u.R_NS), depth, p_F

    errors = {}
    for mode in ("aligned", "tilt"):
        cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, normal_mode=mode)
        s, _ = run(ProbeController(PLAN[:3], CartesianArm(), cfg, GEO), HeadingError(sx=0.25))
        errors[mode] = max(angle_deg(c.n_W, World(sx=0.25).normal()) for c in s.contacts)
    # Slope atan(0.25, 0.1) = 15 deg: an 8 deg heading error moves the normal by ~2 deg.
    assert errors["aligned"] > 1.5
    assert errors["tilt"] < 0.01


def test_R_WS_from_tilt_recovers_a_pure_tilt():
    from palpate.systems.probe_controller import R_WS_from_tilt, rotation_between
    R_fk = approach_R_WE(0.4) @ np.asarray(GEO.R_ES)
    T = rotation_between(np.array([0, 0, 1.0]), np.array([0.2, -0.1, 0.97]))
    R_true = T @ R_fk
    np.testing.assert_allclose(R_WS_from_tilt(R_fk, R_true.T @ [0, 0, 1.0]), R_true, atol=1e-12)


def test_surface_higher_than_predicted_is_pressed_not_crashed():
    """A step up the neighbours' slope bound does not predict (a 2 cm block under the last
    probe): contact arrives during the fast approach; the controller presses from there at the
    press speed and records the contact, well under the force limit."""
    plan = plan_lines((0.12, -0.03, 0.20, 0.03), 2, 2)
    last = plan[-1]

    class Step(World):
        def height(self, x, y):
            base = super().height(x, y)
            return base + (0.02 if math.hypot(x - last.x, y - last.y) < 0.01 else 0.0)

    world = Step(sx=0.0, sy=0.0)
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, max_slope_deg=10.0,
                           neighbour_radius_m=0.2)
    s, log = run(ProbeController(plan, CartesianArm(), cfg, GEO), world)
    assert s.phase == "DONE", s.stop_reason
    assert len(s.contacts) == 4 and not s.misses
    c = s.contacts[-1]
    assert abs(c.p_W[2] - world.height(c.p_W[0], c.p_W[1])) < 0.5e-3
    assert s.max_excess_kPa < cfg.max_excess_kPa
    # The last probe went from the fast approach straight into PRESS (no slow DESCEND).
    phases = list(log["phase"])
    k = len(phases) - 1 - phases[::-1].index("PRESS")
    while phases[k] == "PRESS":
        k -= 1
    assert phases[k] in ("MOVE", "ARRIVE")


def test_neighbour_band_is_the_intersection():
    from palpate.systems.contact import Contact
    ctrl = ProbeController(PLAN, CartesianArm(), ControllerConfig(max_slope_deg=45.0))
    s = ctrl.initial_state()
    s.contacts = (Contact(0, 0, [0.10, 0.0, 0.03], [0, 0, 1.0]),
                  Contact(0, 1, [0.12, 0.0, 0.03], [0, 0, 1.0]))
    from palpate.systems.survey_plan import ProbeTarget
    low, high = ctrl.expected_band(s, ProbeTarget(0, 2, 0.13, 0.0))
    # The nearer neighbour (1 cm) binds: 3 cm +- 1 cm.
    assert low == pytest.approx(0.02) and high == pytest.approx(0.04)


def test_knot_interpolation_stays_on_the_line_with_the_real_arm():
    """Joint-space interpolation between IK knots 2 mm apart keeps the face on the commanded
    straight line to within 20 um (chord error, second order in the spacing)."""
    from palpate.diagrams.survey import ArmProbeKinematics

    kin = ArmProbeKinematics()
    ctrl = ProbeController(PLAN, kin, ControllerConfig(ik_knot_m=0.002))
    for a, b in (([0.15, 0.02, 0.07], [0.15, 0.02, 0.01]),
                 ([0.13, -0.02, 0.07], [0.19, 0.03, 0.07])):
        a, b = np.array(a), np.array(b)
        seed = kin.solve(a, np.zeros(4))
        worst = 0.0
        for f in np.linspace(0.0, 1.0, 101):
            p = a + f * (b - a)
            q = ctrl._solve_on_line(a, b, p, seed)
            R_WE, p_WE = kin.forward(q)
            worst = max(worst, float(np.linalg.norm(ctrl.p_WF_nominal(R_WE, p_WE) - p)))
        assert worst < 20e-6, worst


# ---- issue 15: predictive approach, settling, timed and blended paths ----------------------

def test_trapezoid_reaches_the_end_within_its_limits():
    from palpate.systems.probe_motion import Trapezoid

    for length, v, a in ((0.05, 0.15, 1.0), (0.004, 0.15, 1.0), (0.02, 0.1, math.inf)):
        tr = Trapezoid(length, v, a)
        ts = np.linspace(0.0, tr.duration, 2001)
        s = np.array([tr.s_at(t) for t in ts])
        assert s[0] == 0.0 and s[-1] == pytest.approx(length, abs=1e-12)
        speed = np.diff(s) / np.diff(ts)
        assert speed.max() <= v * (1 + 1e-6) and speed.min() >= -1e-12
        if math.isfinite(a):
            # Rest to rest: the time-optimal duration for the limits.
            d_a = v * v / a
            best = 2 * math.sqrt(length / a) if length < d_a else length / v + v / a
            assert tr.duration == pytest.approx(best, rel=1e-9)
            assert np.abs(np.diff(speed) / np.diff(ts)[1:]).max() <= a * 1.01


def test_timed_paths_keep_the_joint_profile_limits():
    """With the joint caps set, no commanded joint moves faster than the cap on any tick (the
    Cartesian arm's joints are the end-effector coordinates: 1 rad per metre)."""
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, joint_speed_limit_rad_s=0.05,
                           joint_accel_limit_rad_s2=0.5)
    s, log = run(ProbeController(PLAN, CartesianArm(), cfg, GEO), World())
    assert s.phase == "DONE", s.stop_reason
    phases = log["phase"][-len(log["q_cmd"]):]
    q = log["q_cmd"]
    v = np.abs(np.diff(q[:, :3], axis=0)) / DT
    moving = np.isin(phases[1:], ("MOVE", "RETRACT"))
    # One tick of slack for the step where a path starts (its first point is where F is).
    assert v[moving].max() <= cfg.joint_speed_limit_rad_s * 1.02


DENSE = plan_lines((0.125, -0.025, 0.175, 0.025), 4, 4)    # 17 x 17 mm, like the 5x5 survey


def test_predictive_approach_is_faster_and_records_the_same_contacts():
    base = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, predict=False)
    fast = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5)
    s0, log0 = run(ProbeController(DENSE, CartesianArm(), base, GEO), World())
    s1, log1 = run(ProbeController(DENSE, CartesianArm(), fast, GEO), World())
    assert s0.phase == s1.phase == "DONE"
    modes = [r.approach for r in s1.probe_log]
    assert modes[:fast.predict_min_contacts] != ["predicted"] * fast.predict_min_contacts
    assert modes.count("predicted") >= 8, modes
    # A plane is predicted exactly: the slow descent is the margin, not the neighbours' band.
    assert len(log1["phase"]) < len(log0["phase"])
    for a, b in zip(s0.contacts, s1.contacts):
        assert np.linalg.norm(a.p_W - b.p_W) < 0.3e-3
        assert angle_deg(a.n_W, b.n_W) < 0.05
    assert s1.max_excess_kPa < fast.max_excess_kPa


@pytest.mark.parametrize("offset_m", [-0.005, -0.015])
def test_surface_higher_than_the_prediction_keeps_the_force_limit(offset_m):
    """The estimate predicting 5 mm (and 15 mm) below the real surface: the pad meets it in the
    slow descent or at the end of the fast approach, presses, records every contact, and the
    barometer never passes the force limit."""
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5, prediction_offset_m=offset_m)
    s, log = run(ProbeController(DENSE, CartesianArm(), cfg, GEO), World())
    assert s.phase == "DONE", s.stop_reason
    assert sum(r.approach == "predicted" for r in s.probe_log) >= 8
    assert s.max_excess_kPa < cfg.max_excess_kPa
    assert len(s.contacts) == len(DENSE), s.misses
    # The compression never went past the force limit's (K_KPA_PER_M: 1 kPa per mm).
    assert log["depth"].max() < cfg.max_excess_kPa / K_KPA_PER_M


def test_dwell_ends_when_settled_and_records_the_settle_time():
    cfg = ControllerConfig(safe_z_m=0.08, calibrate_s=0.5)
    s, _ = run(ProbeController(PLAN, CartesianArm(), cfg, GEO), World())
    assert s.phase == "DONE"
    for c, r in zip(s.contacts, s.probe_log):
        assert c.settle_s == pytest.approx(r.settle_s)
        # The still world settles after the window (the earliest the test can pass), well
        # before the timeout.
        assert cfg.settle_window_s * 0.9 <= c.settle_s < cfg.dwell_max_s
        assert r.settled


def test_rate_of_is_the_least_squares_slope():
    from palpate.systems.probe_controller import rate_of

    hist = tuple((0.02 * i, 1.0 + 3.0 * 0.02 * i) for i in range(10))
    assert rate_of(hist) == pytest.approx(3.0)
    assert rate_of(((0.0, 1.0),)) == 0.0


def test_a_contact_after_a_monitor_condition_of_its_probe_is_tainted():
    """Issue 23 item 4: a probe during which the motion monitor saw its condition hold (here a
    stall threshold below the face's ordinary lag behind its command in a descent, and a
    duration no descent reaches, so no event ends the probe) records its contact as tainted;
    with the default monitor the same survey's contacts are ok."""
    from palpate.systems.motion_monitor import MonitorConfig, MotionMonitor

    twitchy = MotionMonitor(MonitorConfig(stall_m=1e-5, stall_s=1e3))
    tainted, _ = run(ProbeController(PLAN[:2], CartesianArm(), CFG, GEO, monitor=twitchy),
                     World(lag_s=0.05))
    clean, _ = run(ProbeController(PLAN[:2], CartesianArm(), CFG, GEO), World(lag_s=0.05))
    assert tainted.phase == clean.phase == "DONE"
    assert [c.quality for c in tainted.contacts] == ["tainted", "tainted"]
    assert [c.quality for c in clean.contacts] == ["ok", "ok"]


class StepWorld(World):
    """The plane with a 4 mm step up beyond x = x_edge (between the grid's columns)."""

    def __init__(self, x_edge=0.14, **kw):
        super().__init__(sx=0.0, sy=0.0, **kw)
        self.x_edge = x_edge

    def height(self, x, y):
        return super().height(x, y) + (0.004 if x > self.x_edge else 0.0)


class PitchingArm(CartesianArm):
    """The Cartesian arm taking (and recording) a pad pitch: its pad stays pointing down."""

    def __init__(self, x_max=1.0):
        super().__init__(x_max)
        self.pitches = set()

    def solve(self, p_WF, q_near, pitch=0.0):
        self.pitches.add(pitch)
        return super().solve(p_WF, q_near)


def test_follow_ups_probe_between_neighbours_that_disagree():
    from palpate.systems.follow_up import FollowUpPlanner

    world = StepWorld()
    ctrl = ProbeController(PLAN, CartesianArm(), CFG, GEO, follow_up=FollowUpPlanner(3))
    s, _ = run(ctrl, world)
    assert s.phase == "DONE", s.stop_reason
    rec = s.record
    assert rec.follow_up_planned and rec.follow_up_at == 9 and not rec.follow_up_dropped
    added = [tg for tg in rec.added if tg.origin.startswith("follow-up")]
    assert len(added) == len(rec.follow_ups) == 3
    # After the grid, on a line of their own, between the columns at x 0.12 and 0.16 (the
    # step at 0.14 lies between them): a disagreeing pair's at the midpoint (parallel planes),
    # a contact the classes call bridged (the corners, against the others' estimate) shifted
    # 6 mm towards the other side.
    assert all(tg.line == 3 for tg in added)
    assert all(0.12 < tg.x < 0.16 for tg in added)
    assert any(tg.x == pytest.approx(0.14, abs=1e-9) and "disagree" in tg.origin
               for tg in added)
    assert len(s.contacts) == 12
    for c, tg in zip(s.contacts[9:], added):
        assert (c.line, c.index) == (tg.line, tg.index)
        assert abs(c.p_W[2] - world.height(c.p_W[0], c.p_W[1])) < 0.3e-3
    # Nothing to follow up on a plane.
    s, _ = run(ProbeController(PLAN, CartesianArm(), CFG, GEO, follow_up=FollowUpPlanner(3)),
               StepWorld(x_edge=1.0))
    assert s.phase == "DONE" and len(s.contacts) == 9 and s.record.follow_ups == ()


def test_a_pitched_target_turns_the_wrist_at_the_safe_height_and_back():
    from palpate.systems.survey_plan import ProbeTarget

    arm = PitchingArm()
    plan = list(PLAN[:2]) + [ProbeTarget(0, 2, 0.2, -0.03, 0.5, "follow-up 0: test")] + \
        list(PLAN[3:5])
    ctrl = ProbeController(plan, arm, CFG, GEO)
    s, log = run(ctrl, World())
    assert s.phase == "DONE", s.stop_reason
    assert len(s.contacts) == 5 and not s.misses
    assert arm.pitches == {0.0, 0.5}
    assert s.probe_log[2].approach == "pitched"
    # The pitched probe's contact is where its face touched (the world's pad lies flat).
    c = s.contacts[2]
    assert abs(c.p_W[2] - World().height(c.p_W[0], c.p_W[1])) < 0.3e-3
    # The wrist turned only at the safe height: F was there whenever the pitch changed.
    phases = list(log["phase"])
    k = phases.index("ALIGN_MOVE", 10)
    assert log["z_F"][k] == pytest.approx(CFG.safe_z_m, abs=2e-3)
