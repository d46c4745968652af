"""The survey's probe controller: a state machine over lines of probe targets (thesis ch. 3-5).

Sequence (thesis 3.3.4 and chapter 5):

1. ``ALIGN_MOVE``/``CALIBRATE``: go to the alignment pose (the face centre F above the region's
   start, end effector pointing straight down) and hold still for ``calibrate_s`` so that the
   fusion filter can estimate its gyroscope bias; at the end take the frame alignment
   ``R_WN = R_WS_fk * R_NS^T`` (thesis eqs 3.38-3.39, ``imu_world_aligned``).  The thesis aligns
   with x_E along x_W; we align in the survey's own pointing-down pose, where the pad hangs
   untilted (its tilt springs carry no gravity torque) so the alignment holds exactly the
   orientation the probes use.
2. For each target (line, index, x, y): check reachability of every point of the probe
   (``ProbeKinematics.solve`` raises :class:`~palpate.errors.UnreachableError`) *before moving*;
   an unreachable target is recorded as a miss and skipped.  ``MOVE``: straight-line moves of F
   at ``move_speed_m_s``, first up to ``safe_z_m`` then across, with the constant approach
   orientation (``x_E = -z_W``; yaw follows the target, the only freedom a 4-DOF arm leaves).
   The last waypoint is just above where the contacts already recorded nearby say the
   surface can be (:meth:`ProbeController.expected_band`); without neighbours, the safe height.
   ``ARRIVE``: wait until the measured F is within ``arrive_tol_m`` of the waypoint.
3. ``DESCEND`` at ``descent_speed_m_s`` until the contact detector reports contact; ``PRESS``
   on at ``press_speed_m_s`` until the barometer excess reaches ``press_kPa`` (the soft pad
   needs a little force to lie flat on a slope), then hold.
   No contact down to the floor ``max(table_z + table_clearance, expected_z - max_below)``
   (expected_z: the scenario's, or the lowest the neighbours allow):
   record a miss and go on (never drive into the table).
4. ``DWELL`` at least ``dwell_min_s`` and until the pad is settled (gyroscope norm below
   ``settle_gyro_rad_s`` and the fused normal steady within ``settle_deg`` over
   ``settle_window_s``) or ``dwell_max_s``; then record the contact (the normal averaged over
   the settle window): position from forward
   kinematics carried to the face through the module geometry and the fused tilt,
   ``p_WF = p_WE + R_WE p_EP + R_WS p_PF_S`` with ``R_WS = R_WN R_NS``, and normal
   ``n_W = R_WS[:, 2]``.
5. ``RETRACT`` straight up to ``safe_z_m``; next target; ``DONE`` after the last.

Safety, checked on every tick: pressure over the baseline above ``max_excess_kPa`` (the force
limit) aborts the probe (miss, retract) or, outside a probe, stops; an IMU stream unchanged for
``stale_s`` or non-finite stops; a commanded joint step beyond ``max_joint_step_rad`` stops.
``STOPPED`` holds the measured joint positions and never moves again.

Frames: W base, E end effector, S sensor, F face centre, P pad pivot, N filter earth frame
(docs/ARCHITECTURE.md).  Metres, radians, seconds, kPa.  The pure core is
:class:`ProbeController` (``step(state, inputs) -> state``, no Drake); the Drake wrapper is
:class:`ProbeControllerSystem`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Protocol, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from palpate.errors import UnreachableError, input_error
from palpate.systems.arm_ik import align_world_from_filter
from palpate.systems.contact import Contact
from palpate.systems.motion_monitor import MotionMonitor
from palpate.systems.survey_plan import ProbeTarget


class ProbeKinematics(Protocol):
    """What the controller needs of the arm (implemented over ``palpate.systems.kinematics``)."""

    def solve(self, p_WF: np.ndarray, q_near: np.ndarray) -> np.ndarray:
        """Joint positions (4,) putting the untilted face centre F at ``p_WF`` with the end effector
        pointing straight down; raises UnreachableError naming the target and the limit."""

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WE (3,3), p_WE (3,)) for joint positions q."""


@dataclasses.dataclass(frozen=True)
class ModuleGeometry:
    """Where the pad pivots and where its face is (models/tactile_module.py)."""

    p_EP: tuple = (0.022, 0.0, 0.0)      # pivot P in E [m]
    p_PF_S: tuple = (0.0, 0.0, -0.002)   # face centre F from P, in S [m]
    R_ES: tuple = ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))  # RotY(-pi/2)
    # Pad compression along -x_E per kPa of barometer excess [m/kPa] (the module's axial
    # compliance over the barometer's force gain; 0: not compensated).
    compression_m_per_kPa: float = 0.0

    def p_EF(self) -> np.ndarray:
        """Untilted face centre in E."""
        return np.asarray(self.p_EP) + np.asarray(self.R_ES) @ np.asarray(self.p_PF_S)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Survey motion and safety parameters (frame W, SI units)."""

    # Height of the face centre F during transits, in W [m].
    safe_z_m: float = 0.08
    # Expected surface height (None: unknown) [m]; with max_below_m it sets the descent floor.
    expected_z_m: float | None = None
    # Deepest descent below the expected surface before a miss is recorded [m].
    max_below_m: float = 0.02
    # Height of the table top in W [m] and the clearance F always keeps above it [m].
    table_z_m: float = 0.0
    table_clearance_m: float = 0.003
    # Transit speed of F [m/s] and descent speed [m/s] (thesis: descend slowly).
    move_speed_m_s: float = 0.10
    descent_speed_m_s: float = 0.010
    # Arrival tolerance of the measured F at a waypoint [m] and how long to wait for it [s].
    arrive_tol_m: float = 0.003
    arrive_timeout_s: float = 2.0
    # Joint speed of the first (joint-space) move to the alignment pose [rad/s].
    joint_speed_rad_s: float = 0.6
    # Still period at the alignment pose for the gyro-bias calibration [s].
    calibrate_s: float = 1.0
    # Dwell on contact: at least / at most [s], and the settle test.
    dwell_min_s: float = 0.3
    dwell_max_s: float = 1.5
    settle_gyro_rad_s: float = 0.03
    settle_deg: float = 0.3
    settle_window_s: float = 0.2
    # After the first touch the pad is pressed on at press_speed_m_s until the barometer reads
    # press_kPa over its baseline (the soft pad needs a little force to lie flat on a slope,
    # 5 kPa is 2 N at the simulated module's 2.5 kPa/N), then held for the dwell.
    press_kPa: float = 5.0
    press_speed_m_s: float = 0.005
    # Where the recorded normal's heading comes from: "aligned" (thesis 3.3.4: n_W = (R_WN
    # R_NS)[:, 2], heading from the filter, i.e. the magnetometer) or "tilt" (the filter's
    # gravity direction in S for the tilt, the heading from forward kinematics: the pad's
    # compliance tilts it but cannot twist it about z_S, so a hard-iron or heading error of the
    # magnetometer cannot rotate the normal; see normal_from_tilt).
    normal_mode: str = "aligned"
    # Force limit, as barometer pressure over its baseline [kPa].
    max_excess_kPa: float = 8.0
    # Stale-sensor watchdog: the IMU reading unchanged this long stops the survey [s].
    stale_s: float = 0.25
    # Largest joint step between two commands [rad] (a jump means an IK branch switch).
    max_joint_step_rad: float = 0.1
    # Steepest slope the survey expects [deg] and the radius within which a recorded contact
    # predicts the next one's height [m]: the pad moves fast down to the highest predicted
    # height + approach_clearance_m, then descends slowly (no neighbour: slowly from safe_z_m).
    max_slope_deg: float = 40.0
    neighbour_radius_m: float = 0.05
    approach_clearance_m: float = 0.004
    # Knot spacing of the joint-space interpolation of straight-line moves [m] (one IK solve
    # per knot instead of per tick).
    ik_knot_m: float = 0.002
    # Points checked along each descent for reachability before moving.
    reach_samples: int = 5

    def __post_init__(self):
        where = "probe controller config"
        for name in ("move_speed_m_s", "descent_speed_m_s", "arrive_tol_m", "arrive_timeout_s",
                     "dwell_max_s", "settle_gyro_rad_s", "settle_deg", "settle_window_s",
                     "max_excess_kPa", "stale_s", "max_joint_step_rad", "max_below_m",
                     "joint_speed_rad_s", "press_kPa", "press_speed_m_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise input_error(f"{name} is {v!r}", where=where, fix=f"set {name} > 0")
        for name in ("calibrate_s", "dwell_min_s", "table_clearance_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise input_error(f"{name} is {v!r}", where=where, fix=f"set {name} >= 0")
        if self.normal_mode not in ("aligned", "tilt"):
            raise input_error(f"normal_mode is {self.normal_mode!r}", where=where,
                              fix='use "aligned" or "tilt"')
        if self.dwell_min_s > self.dwell_max_s:
            raise input_error(f"dwell_min_s {self.dwell_min_s} > dwell_max_s {self.dwell_max_s}",
                              where=where, fix="set dwell_min_s <= dwell_max_s")
        if self.press_kPa >= self.max_excess_kPa:
            raise input_error(f"press_kPa {self.press_kPa} is not below max_excess_kPa "
                              f"{self.max_excess_kPa}", where=where,
                              fix="press with less than the force limit")
        if self.safe_z_m <= self.table_z_m + self.table_clearance_m:
            raise input_error(f"safe_z_m {self.safe_z_m} is not above the table "
                              f"({self.table_z_m} + clearance {self.table_clearance_m})",
                              where=where, fix="raise safe_z_m above the surface")


@dataclasses.dataclass(frozen=True)
class ProbeInputs:
    """One tick's measurements."""

    t: float
    q: np.ndarray               # measured joint positions (4,) [rad]
    R_WE: np.ndarray            # forward kinematics of q (3,3)
    p_WE: np.ndarray            # (3,) [m]
    R_NS: np.ndarray            # fused orientation of S in N (3,3)
    gyro_S: np.ndarray          # w_WS_S (3,) [rad/s]
    accel_S: np.ndarray         # specific force (3,) [m/s^2] (watchdog only)
    in_contact: bool            # contact detector
    excess_kPa: float           # barometer over its baseline [kPa]


@dataclasses.dataclass(frozen=True)
class Miss:
    """A probe that gave no contact: its place and why."""

    line: int
    index: int
    reason: str
    t: float
    # "unreachable", "no_contact", "blocked", "force_limit", "contact_lost" ("" if unknown).
    kind: str = ""


@dataclasses.dataclass
class ProbeState:
    """Everything the controller remembers (copied each step; holds data only)."""

    phase: str = "START"
    target: int = -1                     # index into the plan
    phase_t0: float = 0.0
    q_cmd: np.ndarray | None = None
    waypoints: list = dataclasses.field(default_factory=list)   # remaining [p_WF (3,)] of a move
    seg_from: np.ndarray | None = None
    seg_t0: float = 0.0
    seg_speed: float = 0.0
    next_phase: str = ""
    descent_floor_z: float = 0.0
    R_WN: np.ndarray | None = None
    contacts: tuple = ()
    misses: tuple = ()
    stop_reason: str = ""
    last_imu: tuple | None = None        # (gyro_S, accel_S) of the last new IMU sample
    last_imu_change_t: float = 0.0
    normal_history: list = dataclasses.field(default_factory=list)   # [(t, n_W)]
    probe_max_excess: float = 0.0
    max_excess_kPa: float = 0.0          # over the whole run
    probe_log: tuple = ()                # (line, index, t_contact, t_record, max_excess) per probe
    t_contact: float = float("nan")
    monitor: object = None               # MotionMonitor state (systems/motion_monitor.py)

    def __deepcopy__(self, memo):
        # step() never mutates a field in place (it assigns new arrays, lists and tuples), so a
        # shallow copy is a full copy; Drake clones the abstract state on every update.
        return copy.copy(self)

    q_from: np.ndarray | None = None     # joint-space alignment move
    q_goal: np.ndarray | None = None
    align_duration: float = 0.0


PHASES = ("START", "ALIGN_MOVE", "CALIBRATE", "MOVE", "ARRIVE", "DESCEND", "PRESS", "DWELL",
          "RETRACT", "DONE", "STOPPED")
"""Phase names; ``PHASES.index(phase)`` is the numeric code logged in the streams."""


def approach_R_WE(yaw: float) -> np.ndarray:
    """R_WE pointing straight down (x_E = -z_W) with base yaw ``yaw`` (y_E horizontal)."""
    c, s = math.cos(yaw), math.sin(yaw)
    x_E = np.array([0.0, 0.0, -1.0])
    y_E = np.array([-s, c, 0.0])
    z_E = np.cross(x_E, y_E)
    return np.column_stack([x_E, y_E, z_E])


def quat_to_R(q) -> np.ndarray:
    """Rotation matrix of a quaternion w-x-y-z (normalised first; identity for a zero one)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not np.isfinite(n) or n == 0.0:
        return np.eye(3)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b (Rodrigues)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1.0 + 1e-12:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def R_WS_from_tilt(R_WS_fk: np.ndarray, up_S: np.ndarray) -> np.ndarray:
    """The sensor orientation whose up direction in S is ``up_S`` (from the filter) and which
    differs from the untilted forward-kinematics orientation ``R_WS_fk`` by a pure tilt (no
    twist about the vertical): R_WS = Rot(R_WS_fk up_S -> z_W) R_WS_fk."""
    return rotation_between(R_WS_fk @ up_S, np.array([0.0, 0.0, 1.0])) @ R_WS_fk


def _floats(v) -> list[float]:
    """A small vector as a list of Python floats."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between unit vectors [deg]."""
    # Scalar arithmetic: called for every sample of the settle window at every control tick.
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    cx, cy, cz = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return math.degrees(math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                                   a0 * b0 + a1 * b1 + a2 * b2))


class ProbeController:
    """Pure survey state machine: ``state = controller.step(state, inputs)``.

    Args:
        plan: probe targets in visiting order (``palpate.systems.survey_plan.plan_lines``).
        kinematics: the arm (:class:`ProbeKinematics`).
        config: motion and safety limits.
        geometry: the module's pivot and face (``models/tactile_module.py``).
        align_xy: (x, y) of F at the alignment pose [m] (default: the first target).
        monitor: collision detection from joint tracking and stalled descents
            (:class:`~palpate.systems.motion_monitor.MotionMonitor`, default limits).
    """

    def __init__(self, plan: Sequence[ProbeTarget], kinematics: ProbeKinematics,
                 config: ControllerConfig = ControllerConfig(),
                 geometry: ModuleGeometry = ModuleGeometry(), align_xy=None,
                 monitor: MotionMonitor | None = None):
        if not plan:
            raise input_error("the survey plan is empty", where="probe controller",
                              fix="give at least one probe target")
        self.plan = tuple(plan)
        self.kin = kinematics
        self.cfg = config
        self.geo = geometry
        self.monitor = monitor if monitor is not None else MotionMonitor()
        self._p_EP = np.asarray(geometry.p_EP, dtype=float)
        self._p_PF_S = np.asarray(geometry.p_PF_S, dtype=float)
        self._R_ES = np.asarray(geometry.R_ES, dtype=float)
        self._p_EF = geometry.p_EF()
        self._line_key, self._knots = None, {}   # memo of _solve_on_line (a pure function)
        first = self.plan[0]
        self.align_xy = np.asarray(align_xy if align_xy is not None else (first.x, first.y), float)

    # ---- geometry --------------------------------------------------------------------------
    def p_WF_nominal(self, R_WE, p_WE) -> np.ndarray:
        """Untilted face centre in W from an end-effector pose."""
        return p_WE + R_WE @ self._p_EF

    def R_WS_fk(self, R_WE) -> np.ndarray:
        """Untilted sensor orientation from the end-effector orientation."""
        return R_WE @ self._R_ES

    def contact_point(self, R_WE, p_WE, R_WS, excess_kPa: float = 0.0) -> np.ndarray:
        """Face centre with the pad tilted to R_WS and compressed by ``excess_kPa`` times
        ``compression_m_per_kPa`` along -x_E: p_WE + R_WE (p_EP - d x_E) + R_WS p_PF_S."""
        d = self.geo.compression_m_per_kPa * max(float(excess_kPa), 0.0)
        return p_WE + R_WE @ (self._p_EP - np.array([d, 0.0, 0.0])) + R_WS @ self._p_PF_S

    def floor_z(self) -> float:
        c = self.cfg
        floor = c.table_z_m + c.table_clearance_m
        if c.expected_z_m is not None:
            floor = max(floor, c.expected_z_m - c.max_below_m)
        return floor

    # ---- helpers -----------------------------------------------------------------------------
    def _begin_move(self, s: ProbeState, t, p_from, waypoints, speed, next_phase, phase="MOVE"):
        s.phase, s.phase_t0 = phase, t
        s.seg_from = np.asarray(p_from, float)
        s.waypoints = [np.asarray(w, float) for w in waypoints]
        s.seg_t0, s.seg_speed, s.next_phase = t, speed, next_phase

    def _solve_on_line(self, a: np.ndarray, b: np.ndarray, p: np.ndarray, seed) -> np.ndarray:
        """IK of the point p on the straight line a -> b: joint-space interpolation between IK
        solutions at knots every ``ik_knot_m`` along the line (memoised per line).  The chord
        error of that interpolation is second order in the knot spacing (microns at 2 mm),
        and it replaces one IK solve per tick by one per knot."""
        d = b - a
        length = float(np.linalg.norm(d))
        h = self.cfg.ik_knot_m
        if length <= 0.0 or h <= 0.0:
            return np.asarray(self.kin.solve(p, seed), float)
        n = max(1, int(math.ceil(length / h)))
        u = float(np.clip(np.dot(p - a, d) / (length * length), 0.0, 1.0)) * n
        k = min(int(u), n - 1)
        key = (a.tobytes(), b.tobytes())
        if key != self._line_key:
            self._line_key, self._knots = key, {}
        q = []
        for j in (k, k + 1):
            if j not in self._knots:
                near = self._knots.get(j - 1, self._knots.get(j + 1, seed))
                self._knots[j] = np.asarray(self.kin.solve(a + d * (j / n), near), float)
            q.append(self._knots[j])
        w = u - k
        return (1.0 - w) * q[0] + w * q[1]

    def _command(self, s: ProbeState, p_WF, q_meas, line=None) -> str | None:
        """Set q_cmd to put F at p_WF (on the straight ``line`` (a, b) when given); returns a
        stop reason or None."""
        seed = s.q_cmd if s.q_cmd is not None else q_meas
        try:
            if line is not None:
                q = self._solve_on_line(line[0], line[1], np.asarray(p_WF, float), seed)
            else:
                q = np.asarray(self.kin.solve(np.asarray(p_WF, float), seed), float)
        except UnreachableError as e:
            return f"unreachable during motion: {e}"
        if s.q_cmd is not None and np.max(np.abs(q - s.q_cmd)) > self.cfg.max_joint_step_rad:
            return (f"joint step {np.max(np.abs(q - s.q_cmd)):.3f} rad exceeds "
                    f"max_joint_step_rad {self.cfg.max_joint_step_rad}")
        s.q_cmd = q
        return None

    def _advance_segment(self, s: ProbeState, t) -> tuple[np.ndarray, bool]:
        """Point of the current straight-line move at time t, and whether all waypoints are done."""
        while s.waypoints:
            goal = s.waypoints[0]
            length = float(np.linalg.norm(goal - s.seg_from))
            duration = length / s.seg_speed
            if t - s.seg_t0 < duration:
                frac = (t - s.seg_t0) / duration if duration > 0 else 1.0
                return s.seg_from + frac * (goal - s.seg_from), False
            s.seg_t0 += duration
            s.seg_from = goal
            s.waypoints = s.waypoints[1:]
        return s.seg_from, True

    def _stop(self, s: ProbeState, t, q_meas, reason: str) -> ProbeState:
        s.phase, s.phase_t0, s.stop_reason = "STOPPED", t, reason
        s.q_cmd = np.array(q_meas, float)
        s.waypoints = []
        return s

    def _miss(self, s: ProbeState, t, reason: str, kind: str = ""):
        tg = self.plan[s.target]
        s.misses = s.misses + (Miss(tg.line, tg.index, reason, t, kind),)

    def _watch_motion(self, s: ProbeState, t, q_meas, p_F, excess) -> ProbeState | None:
        """The motion monitor's hook: a blocked descent is a miss (retract, next probe), a
        tracking error in transit stops the survey; None when nothing happened."""
        if s.q_cmd is None:
            return None
        R_WE_c, p_WE_c = self.kin.forward(s.q_cmd)
        z_cmd = float(self.p_WF_nominal(np.asarray(R_WE_c), np.asarray(p_WE_c))[2])
        s.monitor, event = self.monitor.check(
            s.monitor, t=t, phase=s.phase, q_cmd=_floats(s.q_cmd), q_meas=_floats(q_meas),
            z_cmd=z_cmd, z_meas=float(p_F[2]), excess_kPa=excess)
        if event is None:
            return None
        tg = self.plan[s.target] if 0 <= s.target < len(self.plan) else None
        where = f"probe (line {tg.line}, index {tg.index}): " if tg is not None else ""
        if event.kind == "blocked" and s.phase == "DESCEND":
            self._miss(s, t, event.describe(), kind="blocked")
            self._begin_move(s, t, p_F, [np.array([p_F[0], p_F[1], self.cfg.safe_z_m])],
                             self.cfg.move_speed_m_s, "NEXT", phase="RETRACT")
            s.q_cmd = np.array(q_meas, float)    # stop pushing: hold where the arm is
            return s
        return self._stop(s, t, q_meas, f"{where}{event.describe()} in phase {s.phase}")

    def _check_reachable(self, tg: ProbeTarget, q_near) -> str | None:
        """Solve IK for the transit point and along the whole descent; None if all reachable."""
        c = self.cfg
        zs = np.linspace(c.safe_z_m, self.floor_z(), max(2, c.reach_samples))
        q = np.asarray(q_near, float)
        try:
            for z in zs:
                q = self.kin.solve(np.array([tg.x, tg.y, z]), q)
        except UnreachableError as e:
            return f"unreachable: {e}"
        return None

    def expected_band(self, s: ProbeState, tg: ProbeTarget) -> tuple[float, float] | None:
        """Where the surface can be at ``tg`` given the contacts so far: each neighbour within
        ``neighbour_radius_m`` bounds it to its own height +- distance * tan(max_slope_deg).
        Returns (z_low, z_high) [m], the intersection of those bounds, or None without
        neighbours."""
        c = self.cfg
        slope = math.tan(math.radians(c.max_slope_deg))
        lows, highs = [], []
        for k in s.contacts:
            d = math.hypot(k.p_W[0] - tg.x, k.p_W[1] - tg.y)
            if d <= c.neighbour_radius_m:
                lows.append(k.p_W[2] - slope * d)
                highs.append(k.p_W[2] + slope * d)
        if not highs:
            return None
        # Every neighbour's cone must hold: the band is their intersection; if they disagree
        # (the slope bound was wrong somewhere) fall back to their union.
        low, high = max(lows), min(highs)
        if low > high:
            low, high = min(lows), max(highs)
        return low, high

    def _start_next_target(self, s: ProbeState, t, p_F, q_meas) -> ProbeState:
        c = self.cfg
        while True:
            s.target += 1
            if s.target >= len(self.plan):
                s.phase, s.phase_t0 = "DONE", t
                return s
            tg = self.plan[s.target]
            reason = self._check_reachable(tg, s.q_cmd if s.q_cmd is not None else q_meas)
            if reason is None:
                break
            self._miss(s, t, reason, kind="unreachable")
        # Fast down to just above where the neighbours say the surface can be, then slowly.
        floor = self.floor_z()
        slow_from = c.safe_z_m
        band = self.expected_band(s, tg)
        if band is not None:
            floor = max(floor, band[0] - c.max_below_m)
            slow_from = min(c.safe_z_m, band[1] + c.approach_clearance_m)
        s.descent_floor_z = floor
        start = np.asarray(p_F, float)
        ways = []
        if start[2] < c.safe_z_m - 1e-9:
            ways.append(np.array([start[0], start[1], c.safe_z_m]))
        ways.append(np.array([tg.x, tg.y, c.safe_z_m]))
        if slow_from < c.safe_z_m - 1e-9:
            ways.append(np.array([tg.x, tg.y, slow_from]))
        s.probe_max_excess = 0.0
        s.t_contact = float("nan")
        self._begin_move(s, t, start, ways, c.move_speed_m_s, "DESCEND")
        return s

    # ---- the state machine -------------------------------------------------------------------
    def initial_state(self) -> ProbeState:
        return ProbeState()

    def done(self, s: ProbeState) -> bool:
        return s.phase in ("DONE", "STOPPED")

    def step(self, state: ProbeState, u: ProbeInputs) -> ProbeState:
        """One control tick at time ``u.t``; returns the new state (``state`` is not modified)."""
        s = copy.copy(state)
        c, t = self.cfg, u.t
        q_meas = np.asarray(u.q, float)
        if s.phase == "STOPPED":
            return s
        if s.phase == "DONE":
            return s

        # ---- watchdogs (every phase) -----------------------------------------------------
        # Scalar checks (this runs at every control tick): the IMU sample as a tuple of floats.
        imu = tuple(_floats(u.gyro_S)) + tuple(_floats(u.accel_S))
        if not all(map(math.isfinite, imu)) or not all(map(math.isfinite, _floats(q_meas))):
            return self._stop(s, t, np.where(np.isfinite(q_meas), q_meas, 0.0)
                              if s.q_cmd is None else s.q_cmd,
                              f"non-finite sensor reading at t={t:.3f} s")
        if s.last_imu is None or imu != s.last_imu:
            s.last_imu, s.last_imu_change_t = imu, t
        elif t - s.last_imu_change_t > c.stale_s:
            return self._stop(s, t, q_meas, f"stale IMU: no new sample for "
                              f"{t - s.last_imu_change_t:.3f} s (> stale_s {c.stale_s} s)")
        excess = float(u.excess_kPa)
        s.max_excess_kPa = max(s.max_excess_kPa, excess)
        s.probe_max_excess = max(s.probe_max_excess, excess)
        R_WE, p_WE = np.asarray(u.R_WE, float), np.asarray(u.p_WE, float)
        p_F = self.p_WF_nominal(R_WE, p_WE)
        if excess > c.max_excess_kPa:
            if s.phase in ("DESCEND", "PRESS", "DWELL"):
                self._miss(s, t, f"force limit: pressure {excess:.2f} kPa over baseline "
                                 f"> max_excess_kPa {c.max_excess_kPa}", kind="force_limit")
                self._begin_move(s, t, p_F, [np.array([p_F[0], p_F[1], c.safe_z_m])],
                                 c.move_speed_m_s, "NEXT", phase="RETRACT")
            elif s.phase != "RETRACT":
                return self._stop(s, t, q_meas, f"unexpected contact: pressure {excess:.2f} kPa "
                                  f"over baseline in phase {s.phase}")

        if s.phase in ("MOVE", "ARRIVE", "RETRACT", "DESCEND"):
            watched = self._watch_motion(s, t, q_meas, p_F, excess)
            if watched is not None:
                return watched

        if s.phase == "START":
            above = np.array([self.align_xy[0], self.align_xy[1], c.safe_z_m])
            try:
                q_goal = np.asarray(self.kin.solve(above, q_meas), float)
            except UnreachableError as e:
                return self._stop(s, t, q_meas, f"alignment pose unreachable: {e}")
            # Joint-space move from wherever the arm starts (it may not point down yet).
            s.phase, s.phase_t0 = "ALIGN_MOVE", t
            s.q_from, s.q_goal = q_meas.copy(), q_goal
            s.seg_from, s.next_phase = above, "CALIBRATE"
            s.align_duration = float(np.max(np.abs(q_goal - q_meas))) / c.joint_speed_rad_s

        if s.phase == "ALIGN_MOVE":
            frac = 1.0 if s.align_duration <= 0 else min(1.0, (t - s.phase_t0) / s.align_duration)
            s.q_cmd = s.q_from + frac * (s.q_goal - s.q_from)
            if frac >= 1.0:
                s.phase, s.phase_t0 = "ARRIVE", t
            return s

        if s.phase in ("MOVE", "ARRIVE") and s.next_phase == "DESCEND" and u.in_contact:
            descending = (s.phase == "ARRIVE" or (len(s.waypoints) == 1
                                                   and s.waypoints[0][2] < s.seg_from[2] - 1e-9))
            if not descending:
                return self._stop(s, t, q_meas, f"unexpected contact in transit at "
                                  f"{np.round(p_F, 4)} m (above the safe height's surface?)")
            # The surface is higher than the neighbours predicted: press from here.
            here, _ = self._advance_segment(s, t) if s.phase == "MOVE" else (s.seg_from, True)
            s.phase, s.t_contact, s.waypoints = "PRESS", t, []
            s.seg_from, s.seg_t0 = np.asarray(here, float), t
            return s

        if s.phase in ("MOVE", "RETRACT"):
            p, finished = self._advance_segment(s, t)
            line = (s.seg_from, s.waypoints[0]) if s.waypoints else None
            reason = self._command(s, p, q_meas, line)
            if reason:
                return self._stop(s, t, q_meas, reason)
            if finished:
                s.phase_t0 = t
                if s.next_phase == "NEXT":
                    return self._start_next_target(s, t, s.seg_from, q_meas)
                s.phase = "ARRIVE"
            return s

        if s.phase == "ARRIVE":
            err = float(np.linalg.norm(p_F - s.seg_from))
            if err <= c.arrive_tol_m:
                s.phase, s.phase_t0 = s.next_phase, t
                if s.phase == "DESCEND":
                    s.seg_t0 = t
            elif t - s.phase_t0 > c.arrive_timeout_s:
                return self._stop(s, t, q_meas, f"arm did not reach {np.round(s.seg_from, 4)} m "
                                  f"within {c.arrive_timeout_s} s (off by {err * 1000:.1f} mm)")
            return s

        if s.phase == "CALIBRATE":
            if t - s.phase_t0 >= c.calibrate_s:
                # Thesis eq. 3.39 (imu_world_aligned): R_WN = R_WS_fk R_NS^T.
                s.R_WN = align_world_from_filter(self.R_WS_fk(R_WE), np.asarray(u.R_NS, float))
                return self._start_next_target(s, t, p_F, q_meas)
            return s

        if s.phase in ("DESCEND", "PRESS"):
            if s.phase == "DESCEND" and u.in_contact:
                s.phase, s.t_contact = "PRESS", t
            if s.phase == "PRESS" and excess >= c.press_kPa:
                # Pressed enough for the soft pad to settle onto the surface: hold here.
                s.phase, s.phase_t0 = "DWELL", t
                s.normal_history = []
                return s
            speed = c.descent_speed_m_s if s.phase == "DESCEND" else c.press_speed_m_s
            if s.phase == "PRESS" and s.t_contact == t and s.seg_t0 != t:
                s.seg_from = np.array([s.seg_from[0], s.seg_from[1],
                                       s.seg_from[2] - c.descent_speed_m_s * (t - s.seg_t0)])
                s.seg_t0 = t
            z = s.seg_from[2] - speed * (t - s.seg_t0)
            if s.phase == "PRESS" and z <= s.descent_floor_z:
                s.phase, s.phase_t0 = "DWELL", t
                s.normal_history = []
                return s
            if z <= s.descent_floor_z:
                if p_F[2] - s.descent_floor_z > self.monitor.cfg.stall_m:
                    self._miss(s, t, f"the pad stopped at z = {p_F[2]:.4f} m (commanded "
                                     f"{s.descent_floor_z:.4f} m) with no pressure: blocked",
                               kind="blocked")
                else:
                    self._miss(s, t, f"no contact down to z = {s.descent_floor_z:.4f} m",
                               kind="no_contact")
                self._begin_move(s, t, np.array([s.seg_from[0], s.seg_from[1], z]),
                                 [np.array([s.seg_from[0], s.seg_from[1], c.safe_z_m])],
                                 c.move_speed_m_s, "NEXT", phase="RETRACT")
                return s
            bottom = np.array([s.seg_from[0], s.seg_from[1], s.descent_floor_z])
            reason = self._command(s, np.array([s.seg_from[0], s.seg_from[1], z]), q_meas,
                                   (s.seg_from, bottom))
            if reason:
                return self._stop(s, t, q_meas, reason)
            return s

        if s.phase == "DWELL":
            if c.normal_mode == "aligned":
                R_WS = s.R_WN @ np.asarray(u.R_NS, float)
            else:   # the filter's up direction in S: z_N expressed in S
                R_WS = R_WS_from_tilt(self.R_WS_fk(R_WE), np.asarray(u.R_NS, float)[2, :])
            n_W = R_WS[:, 2]
            s.normal_history = [(tt, n) for tt, n in s.normal_history
                                if t - tt <= c.settle_window_s] + [(t, n_W)]
            dt_in = t - s.phase_t0
            steady = (len(s.normal_history) > 1
                      and t - s.normal_history[0][0] >= 0.9 * c.settle_window_s
                      and max(angle_deg(n, n_W) for _, n in s.normal_history) <= c.settle_deg)
            still = float(np.linalg.norm(u.gyro_S)) < c.settle_gyro_rad_s
            if not u.in_contact and dt_in > 0.05:
                self._miss(s, t, "contact lost during dwell", kind="contact_lost")
            elif dt_in >= c.dwell_max_s or (dt_in >= c.dwell_min_s and steady and still):
                tg = self.plan[s.target]
                # The normal: the mean over the settle window (averages the filter's noise).
                n = np.mean([v for _, v in s.normal_history], axis=0)
                n = n / np.linalg.norm(n)
                R_WS = rotation_between(n_W, n) @ R_WS
                p = self.contact_point(R_WE, p_WE, R_WS, excess)
                s.contacts = s.contacts + (Contact(tg.line, tg.index, p, n, t),)
                s.probe_log = s.probe_log + ((tg.line, tg.index, s.t_contact, t,
                                              s.probe_max_excess),)
            else:
                return s
            self._begin_move(s, t, p_F, [np.array([p_F[0], p_F[1], c.safe_z_m])],
                             c.move_speed_m_s, "NEXT", phase="RETRACT")
            return s
        return s


class ProbeControllerSystem(LeafSystem):
    """Drake wrapper of :class:`ProbeController`, ticking every ``period_s``.

    Input ports:
        arm_position_measured (4,) [rad]; X_WE (abstract RigidTransform, from ArmKinematics);
        q_NS (4,) fused orientation of S in N, quaternion w-x-y-z (the MadgwickFilter output);
        imu_gyro_S (3,) [rad/s]; imu_accel_S (3,) [m/s^2];
        in_contact (1,) and pressure_excess_kPa (1,) from the ContactDetector.
    Output ports:
        arm_position_command (4,) [rad] (the measured positions until the first tick);
        contacts (abstract tuple of Contact, all recorded so far);
        status (abstract ProbeState: phase, misses, stop reason, alignment R_WN);
        phase (1,): index of the phase in PHASES (for the streams).
    """

    def __init__(self, controller: ProbeController, period_s: float = 0.01):
        super().__init__()
        self.controller = controller
        self._q = self.DeclareVectorInputPort("arm_position_measured", 4)
        self._X_WE = self.DeclareAbstractInputPort("X_WE", AbstractValue.Make(RigidTransform()))
        self._q_NS = self.DeclareVectorInputPort("q_NS", 4)
        self._gyro = self.DeclareVectorInputPort("imu_gyro_S", 3)
        self._accel = self.DeclareVectorInputPort("imu_accel_S", 3)
        self._contact = self.DeclareVectorInputPort("in_contact", 1)
        self._excess = self.DeclareVectorInputPort("pressure_excess_kPa", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(controller.initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "arm_position_command", 4, self._calc_command,
            prerequisites_of_calc={self.abstract_state_ticket(self._state),
                                   self.input_port_ticket(self._q.get_index())})
        self.DeclareAbstractOutputPort(
            "contacts", lambda: AbstractValue.Make(()), self._calc_contacts,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(ProbeState()), self._calc_status,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "phase", 1, lambda ctx, out: out.SetAtIndex(
                0, float(PHASES.index(self.probe_state(ctx).phase))),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def probe_state(self, context) -> ProbeState:
        return context.get_abstract_state(self._state).get_value()

    def _R_NS_value(self, context) -> np.ndarray:
        return quat_to_R(self._q_NS.Eval(context))

    def _inputs(self, context) -> ProbeInputs:
        X_WE = self._X_WE.Eval(context)
        return ProbeInputs(
            t=context.get_time(), q=self._q.Eval(context),
            R_WE=X_WE.rotation().matrix(), p_WE=X_WE.translation(),
            R_NS=self._R_NS_value(context), gyro_S=self._gyro.Eval(context),
            accel_S=self._accel.Eval(context), in_contact=bool(self._contact.Eval(context)[0] > 0.5),
            excess_kPa=float(self._excess.Eval(context)[0]))

    def _update(self, context, state):
        new = self.controller.step(self.probe_state(context), self._inputs(context))
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def _calc_command(self, context, output):
        s = self.probe_state(context)
        output.SetFromVector(s.q_cmd if s.q_cmd is not None else self._q.Eval(context))

    def _calc_contacts(self, context, output):
        output.set_value(tuple(self.probe_state(context).contacts))

    def _calc_status(self, context, output):
        output.set_value(self.probe_state(context))
