"""Issue 23: moves timed in joint space within the servos' profile, and a motion monitor that
knows what the servo does (systems/joint_timing.py, systems/motion_monitor.py ServoModel, the
probe planner's time law).

The servo below is the station's own profile model (systems/servo.py TrapezoidProfile, re-planned
from its present desired state at every new goal, as DynamixelProfile does), read back one tick
late and quantised to the encoder's ticks: the arm the real station and the simulation have."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.diagrams.survey import ArmProbeKinematics, MONITOR_WITH_SERVO_MODEL
from palpate.systems.motion_monitor import MonitorConfig, MotionMonitor, ServoModel
from palpate.systems.probe_controller import ControllerConfig, ProbeController
from palpate.systems.probe_motion import PathMove
from palpate.systems.servo import profile_limits, quantise_position, TrapezoidProfile
from palpate.systems.survey_plan import plan_lines

V_SERVO, A_SERVO = profile_limits(60, 20)          # the station's XM430 profile (hardware/config)
SHARE = 0.8
DT = 0.01
# The placement: 3x3 over x 0.14..0.20, y -0.04..0.04 at travel height 0.075 m.
FAR = plan_lines((0.14, -0.04, 0.20, 0.04), 3, 3)
FAR_CFG = ControllerConfig(safe_z_m=0.075, calibrate_s=0.5,
                           joint_speed_limit_rad_s=SHARE * V_SERVO,
                           joint_accel_limit_rad_s2=SHARE * A_SERVO)


class Servo:
    """The station's profile model on a command stream: re-plans at every new goal from its
    present desired (q, v); ``read`` is the position one bus period earlier, quantised."""

    def __init__(self, q0, blocked=None):
        self.plan = [TrapezoidProfile(q, 0.0, q, V_SERVO, A_SERVO) for q in q0]
        self.t_plan, self.goal = 0.0, list(q0)
        self.q_prev = np.array(q0, float)
        self.blocked = blocked            # (t, joint): the joint stops there (an obstacle)
        self.hold = None

    def step(self, t, q_cmd):
        q_now = np.array([p.at(t - self.t_plan)[0] for p in self.plan])
        if self.blocked is not None and t >= self.blocked[0]:
            j = self.blocked[1]
            self.hold = q_now[j] if self.hold is None else self.hold
            q_now[j] = self.hold
        read = quantise_position(self.q_prev)
        self.q_prev = q_now
        if list(q_cmd) != self.goal:
            qv = [p.at(t - self.t_plan) for p in self.plan]
            self.plan = [TrapezoidProfile(q, v, g, V_SERVO, A_SERVO)
                         for (q, v), g in zip(qv, q_cmd)]
            self.t_plan, self.goal = t, list(q_cmd)
        return read


def _far_transit_points():
    """The move to the second line of the far survey: up from the last probe of line 0 to the
    travel height, across, and down to the first target of line 1 (issue 23's phantom stop)."""
    last, first = FAR[2], FAR[3]
    z = FAR_CFG.safe_z_m
    return [np.array([last.x, last.y, 0.04]), np.array([last.x, last.y, z]),
            np.array([first.x, first.y, z]), np.array([first.x, first.y, 0.05])]


def _commands(ctrl, path, q0, exact=False):
    """The controller's commands along ``path`` every tick (``exact``: IK of every point
    instead of the controller's joint-space interpolation between IK knots 2 mm apart, whose
    small velocity steps at the knots would dominate 10 ms second differences)."""
    ts = np.arange(0.0, path.end_time + 0.5, DT)
    q, out = np.asarray(q0, float), []
    for t in ts:
        p, seg, _ = path.at(t)
        if exact:
            q = np.asarray(ctrl.kin.solve(p, q), float)
        else:
            q = ctrl._solve_on_line(path.points[seg], path.points[seg + 1], p, q)
        out.append(q)
    return ts, np.array(out)


def test_far_transit_keeps_every_joint_within_the_profile_share_and_on_the_path():
    kin = ArmProbeKinematics()
    ctrl = ProbeController(FAR, kin, FAR_CFG)
    pts = _far_transit_points()
    q0 = kin.solve(pts[0], np.zeros(4))
    law = ctrl.time_law(pts, q0)
    path = PathMove.timed(pts, 0.0, law)
    ts, q = _commands(ctrl, path, q0, exact=True)
    v = np.diff(q, axis=0) / DT
    acc = np.diff(v, axis=0) / DT
    # The commanded joints, sampled at the control period: within the share of the profile
    # (2 % on the speed, 10 % on the acceleration for the 10 ms finite differences).
    assert np.abs(v).max() <= FAR_CFG.joint_speed_limit_rad_s * 1.02
    assert np.abs(acc).max() <= FAR_CFG.joint_accel_limit_rad_s2 * 1.1
    # And the servo (the full profile) follows it: it re-plans a stop at every new goal, so it
    # trails a goal moving at v by its stopping distance v^2 / (2 a) and the read-back tick,
    # never more (nothing saturates), and it is at the end 0.1 s after the command.
    servo = Servo(q0)
    lags = np.array([np.abs(servo.step(t, c) - c) for t, c in zip(ts, q)])
    vmax = np.abs(v).max(axis=0)
    bound = vmax ** 2 / (2 * A_SERVO) + 2 * DT * vmax + 2e-3
    assert np.all(lags.max(axis=0) <= bound), (lags.max(axis=0), bound)
    assert np.abs(lags[ts > path.end_time + 0.1]).max() < 2e-3
    # The Cartesian path is kept: every commanded pose is on the polyline (up, across, down).
    for c in q[:: 5]:
        R, p_E = kin.forward(c)
        p = ctrl.p_WF_nominal(np.asarray(R), np.asarray(p_E))
        d = min(_dist_to_segment(p, a, b) for a, b in zip(pts[:-1], pts[1:]))
        assert d < 2e-4, (p, d)
    # The old law (one trapezoid over the path, capped by the chord's joint rate) asked more.
    old = PathMove.make(pts, 0.0, FAR_CFG.move_speed_m_s, FAR_CFG.move_accel_m_s2)
    _, q_old = _commands(ctrl, old, q0)
    v_old = np.abs(np.diff(q_old, axis=0) / DT).max()
    assert v_old > 1.2 * V_SERVO


def test_smooth_hop_clears_the_surface_needs_no_stop_and_stays_within_the_profile():
    # Issue 23's smooth hop at the far placement: from the top of a 3 mm lift over one probe to
    # 3 mm above the next approach point, 30 mm on in x and 8 mm higher.  Each candidate curve
    # keeps the travel clearance over the surface's upper bound, leaves straight up and
    # arrives straight down onto the approach point; timed without a stop it is faster than the
    # cornered path over the same height, keeps every commanded joint within the profile share
    # and on the curve at constant orientation, and the servo model follows it as it follows a
    # straight move.
    kin = ArmProbeKinematics()
    ctrl = ProbeController(FAR, kin, FAR_CFG)
    c = FAR_CFG
    start = np.array([0.15, 0.0, 0.030])
    lift = start + [0.0, 0.0, c.lift_m]
    approach = np.array([0.18, 0.0, 0.038])
    end = approach + [0.0, 0.0, c.approach_vertical_m]
    fs = np.linspace(0.0, 1.0, c.clearance_samples)
    # The surface's upper bound along the way (at the target under the approach point, as the
    # planner's approach point is over it).
    uppers = 0.030 + 0.006 * fs
    hops = ctrl.smooth_hops(lift, end, approach, fs, uppers)
    assert len(hops) == len(c.hop_rise)
    q0 = kin.solve(start, np.zeros(4))
    cornered = ctrl.timed_path([start, lift, [lift[0], lift[1], 0.05], [end[0], end[1], 0.05],
                                approach], q0)[0].duration
    for ways in hops:
        pts = np.array([start] + list(ways))
        assert np.allclose(pts[-1], approach) and np.allclose(pts[-2], end)
        f = (pts[:, 0] - lift[0]) / (end[0] - lift[0])
        inner = (f >= fs[1]) & (f <= fs[-2])     # from the first to the last check point
        need = np.interp(f[inner], fs, uppers) + c.travel_clearance_m
        assert np.all(pts[inner, 2] >= need - 1e-4)
        assert pts[:, 2].max() <= c.safe_z_m
        d = np.diff(pts, axis=0)
        assert d[1][2] > 0.99 * np.linalg.norm(d[1]) and d[-2][2] < -0.99 * np.linalg.norm(d[-2])
        law, vertices, table = ctrl.timed_path(list(pts), q0, smooth=True)
        assert law.sdot[-1] == 0.0 and law.duration < 0.9 * cornered
        path = PathMove.timed(vertices, 0.0, law, table)
        # What the controller commands every tick: the joints' spline through the samples.
        ts = np.arange(0.0, law.duration, DT)
        q = np.array([path.q_at(t) for t in ts])
        v = np.diff(q, axis=0) / DT
        acc = np.diff(v, axis=0) / DT
        assert np.abs(v).max() <= c.joint_speed_limit_rad_s * 1.02
        assert np.abs(acc).max() <= c.joint_accel_limit_rad_s2 * 1.1
        # On the sampled curve (within its chords' sagitta) and at constant orientation.
        for cmd in q[::3]:
            R, p_E = kin.forward(cmd)
            p = ctrl.p_WF_nominal(np.asarray(R), np.asarray(p_E))
            assert min(_dist_to_segment(p, a, b) for a, b in zip(pts[:-1], pts[1:])) < 1e-4
            assert np.asarray(R)[:, 0] @ [0.0, 0.0, -1.0] > 1.0 - 1e-6
        servo = Servo(q0)
        lags = np.array([np.abs(servo.step(t, cmd) - cmd) for t, cmd in zip(ts, q)])
        vmax = np.abs(v).max(axis=0)
        assert np.all(lags.max(axis=0) <= vmax ** 2 / (2 * A_SERVO) + 2 * DT * vmax + 2e-3)


def _dist_to_segment(p, a, b):
    d = b - a
    w = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + w * d)))


def _monitor_run(monitor, ts, q_cmd, servo, phase="MOVE"):
    """The monitor as the controller runs it: at each tick, with the command the servo has
    been executing since the last tick and the position read back in that cycle."""
    s, events, last = None, [], q_cmd[0]
    for t, c in zip(ts, q_cmd):
        q_meas = servo.step(t, c)
        s, e = monitor.check(s, t=t, phase=phase, q_cmd=last, q_meas=q_meas, z_cmd=0.07,
                             z_meas=0.07, excess_kPa=0.0)
        last = c
        if e is not None:
            events.append(e)
    return events


def test_servo_lag_is_no_collision_but_a_blocked_joint_is_named_within_50_ms():
    kin = ArmProbeKinematics()
    ctrl = ProbeController(FAR, kin, FAR_CFG)
    pts = _far_transit_points()
    q0 = kin.solve(pts[0], np.zeros(4))
    # The command: one Cartesian trapezoid at 0.15 m/s, 1 m/s^2 asks joint3 for more
    # than its profile; the servo lags it by tenths of a radian.
    old = PathMove.make(pts, 0.0, 0.15, 1.0)
    ts, q = _commands(ctrl, old, q0)
    raw = MotionMonitor(MonitorConfig(track_rad=0.04, track_s=0.02))
    assert _monitor_run(raw, ts, q, Servo(q0)), "the raw-command monitor sees a phantom collision"
    model = ServoModel(V_SERVO, A_SERVO)
    monitor = MotionMonitor(MONITOR_WITH_SERVO_MODEL, model)
    assert not _monitor_run(monitor, ts, q, Servo(q0))
    # Scripted collisions: each joint in turn stopped by an obstacle (a link, the gripper or
    # the mount against the object) halfway through the joint-space-timed move.
    law = ctrl.time_law(pts, q0)
    ts, q = _commands(ctrl, PathMove.timed(pts, 0.0, law), q0)
    free = Servo(q0)
    speed = []
    for t, c in zip(ts, q):
        free.step(t, c)
        speed.append([abs(p.at(t - free.t_plan)[1]) for p in free.plan])
    speed = np.array(speed)
    for joint in (1, 2, 3):
        # Hit when the servo turns the joint fastest: the latency is about two ticks plus the
        # time to fall 0.02 rad behind, 0.02 rad / speed (a slowly turning joint takes longer).
        k = int(np.argmax(speed[:, joint]))
        assert speed[k, joint] >= 0.7, speed[k, joint]
        t_hit = ts[k]
        events = _monitor_run(monitor, ts, q, Servo(q0, blocked=(t_hit, joint)))
        assert events and events[0].kind == "tracking", joint
        # The read-back tick, the fall behind by 0.02 rad at >= 0.7 rad/s, the second tick
        # over the limit: within 50 ms.
        latency = events[0].t - t_hit
        fall = DT * math.ceil(0.02 / speed[k, joint] / DT)
        assert latency <= 2 * DT + fall + 1e-9 and latency <= 0.05 + 1e-9, (joint, latency)
        assert "servo model" in events[0].describe()


@pytest.mark.slow
@pytest.mark.parametrize("surface", ["tilted_plane", "concave_dip"])
def test_far_survey_has_no_phantom_collision_stop(surface):
    """Issue 23's reproduction: a 3x3 survey over x 0.14..0.20 m, y -0.04..0.04 m at travel
    height 0.075 m, the object centred under it.  Before: the move to the second line (timed by
    one Cartesian trapezoid) asked joint3 for more than its profile, the monitor compared the
    lagging joint with the raw command and stopped the survey with 'collision: joint3 lags its
    command by 0.31 rad with no pressure' after 3 contacts, although nothing touched.  Now every
    probe is recorded, nothing but the pad touched, and the joints stay within a few mrad of
    the servo model."""
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey

    scenario = Scenario()
    scenario.surface.name = surface
    scenario.surface.centre = [0.17, 0.0]
    scenario.survey.lines = scenario.survey.points = 3
    scenario.survey.region = [0.14, -0.04, 0.20, 0.04]
    scenario.survey.safe_height_m = 0.075
    result = run_survey(scenario)
    assert result.status.phase == "DONE", result.status.stop_reason
    assert len(result.contacts) == 9 and not result.misses
    worst = max(r.max_residual_rad for r in result.status.probe_log)
    assert worst < 0.5 * MONITOR_WITH_SERVO_MODEL.track_rad, worst
    assert not any(r.safety_events for r in result.status.probe_log)


class _BranchyArm:
    """A kinematics whose IK switches branch (joint 3 flips sign) for x > 0.16 m: the nearest
    solution cannot follow, as at a joint limit near the edge of the reach."""

    def solve(self, p_WF, q_near):
        p = np.asarray(p_WF, float)
        if p[0] > 0.25:
            from palpate.errors import UnreachableError
            raise UnreachableError(f"target {p} beyond reach (x > 0.25 m)")
        return np.array([p[1], p[0], 0.5 if p[0] <= 0.16 else -0.5, p[2]])

    def forward(self, q):
        return np.eye(3), np.array([q[1], q[0], q[3]])


def test_whole_plan_check_refuses_a_branch_switch_naming_the_probe_and_notes_unreachable():
    cfg = ControllerConfig(safe_z_m=0.08)
    ok = ProbeController(plan_lines((0.12, -0.02, 0.15, 0.02), 2, 2), _BranchyArm(), cfg)
    assert ok.check_plan(np.zeros(4)) == ([], [])
    bad = ProbeController(plan_lines((0.12, -0.02, 0.20, 0.02), 2, 2), _BranchyArm(), cfg)
    refusals, _ = bad.check_plan(np.zeros(4))
    assert refusals and "probe (line 0, index 1)" in refusals[0]
    assert "joint3 would jump 1.000 rad" in refusals[0] and "survey.region" in refusals[0]
    far = ProbeController(plan_lines((0.17, -0.02, 0.26, 0.02), 2, 2), _BranchyArm(), cfg)
    refusals, notes = far.check_plan(np.zeros(4))
    assert not refusals and len(notes) == 2          # x = 0.26 m: both probes of that column
    assert all("unreachable and will be a miss" in n for n in notes)
