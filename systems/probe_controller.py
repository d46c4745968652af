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

Structure: the phases are the :class:`Phase` enum and each has one handler
(``ProbeController._on_<phase>``, dispatched by ``_HANDLERS``) after the checks every tick runs
(:meth:`ProbeController._watch`, :meth:`ProbeController._force_limit`).  The state
(:class:`ProbeState`, abstract state in the Drake Context) is split by concern: the current
``motion``, the ``probe`` in progress, the ``watchdog``'s memory and the ``record`` of what the
survey produced.

Frames: W base, E end effector, S sensor, F face centre, P pad pivot, N filter earth frame
(docs/ARCHITECTURE.md).  Metres, radians, seconds, kPa.  The pure core is
:class:`ProbeController` (``step(state, inputs) -> state``, no Drake); the Drake wrapper is
:class:`ProbeControllerSystem`.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import math
from typing import NamedTuple, Protocol, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from palpate.errors import UnreachableError, input_error
from palpate.systems.arm_ik import align_world_from_filter
from palpate.systems.contact import Contact
from palpate.systems.probe_motion import (PathMove, fit_predictor, footprint,
                                          joint_rate_per_metre, predict_under_pad)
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
    # Transit speed and acceleration of F [m/s, m/s^2] (inf: constant speed) and the contact
    # speed of the final descent [m/s] (docs/survey.md: the safe approach speed bound).
    move_speed_m_s: float = 0.15
    move_accel_m_s2: float = 1.0
    descent_speed_m_s: float = 0.010
    # Joint speed and acceleration the timed paths may use [rad/s, rad/s^2] (a share of the
    # XM430 Profile Velocity / Acceleration, so the servos' profile follows; inf: no cap).
    joint_speed_limit_rad_s: float = math.inf
    joint_accel_limit_rad_s2: float = math.inf
    # Arrival tolerance of the measured F at a waypoint [m] and how long to wait for it [s].
    arrive_tol_m: float = 0.003
    arrive_timeout_s: float = 2.0
    # Joint speed of the first (joint-space) move to the alignment pose [rad/s].
    joint_speed_rad_s: float = 0.6
    # Still period at the alignment pose for the gyro-bias calibration [s].
    calibrate_s: float = 1.0
    # Dwell on contact until settled: at least / at most (the timeout) [s], and the settle
    # test over the last settle_window_s: gyroscope norm, fused normal spread [deg] and the
    # barometer's rate [kPa/s] (a least-squares slope; 2 kPa/s is ~4x its noise's over 0.2 s).
    dwell_min_s: float = 0.1
    dwell_max_s: float = 1.0
    settle_gyro_rad_s: float = 0.03
    settle_deg: float = 0.3
    settle_window_s: float = 0.2
    settle_kPa_s: float = 2.0
    # After the first touch the pad is pressed on at press_speed_m_s until the barometer reads
    # press_kPa over its baseline (the soft pad needs a little force to lie flat on a slope,
    # 5 kPa is 2 N at the simulated module's 2.5 kPa/N), then held for the dwell.
    # The press runs at press_speed_max_m_s and slows linearly over the last press_slow_kPa to
    # press_speed_m_s (small overshoot of the press force).
    press_kPa: float = 5.0
    press_speed_m_s: float = 0.004
    press_speed_max_m_s: float = 0.016
    press_slow_kPa: float = 2.5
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
    # Predictive approach: with at least predict_min_contacts contacts and the estimate's std at
    # the target under predict_max_std_m, the fast approach ends at its prediction + max(margin,
    # k std) instead of above the neighbours' band.  prediction_offset_m shifts the prediction
    # (tests: -0.005 predicts 5 mm below the real surface).
    predict: bool = True
    predict_min_contacts: int = 3
    predict_max_std_m: float = 0.0015
    predict_margin_m: float = 0.005
    predict_k_std: float = 3.0
    prediction_offset_m: float = 0.0
    # Blended retract + travel: lift lift_m off the contact, then straight to the next approach
    # point when that line keeps travel_clearance_m over the surface's upper bound (checked at
    # clearance_samples points), else over a travel height that does; never above safe_z_m.
    blend: bool = True
    lift_m: float = 0.003
    # Half the pad face's edge [m] (the clearance and the prediction look under the whole face).
    pad_half_width_m: float = 0.012
    travel_clearance_m: float = 0.004
    clearance_samples: int = 7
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
                     "joint_speed_rad_s", "press_kPa", "press_speed_m_s", "move_accel_m_s2",
                     "joint_speed_limit_rad_s", "joint_accel_limit_rad_s2", "press_speed_max_m_s",
                     "press_slow_kPa", "settle_kPa_s", "predict_max_std_m", "predict_margin_m"):
            v = getattr(self, name)
            if not (v > 0 and not math.isnan(v)):
                raise input_error(f"{name} is {v!r}", where=where, fix=f"set {name} > 0")
        for name in ("calibrate_s", "dwell_min_s", "table_clearance_m", "lift_m",
                     "travel_clearance_m", "predict_k_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise input_error(f"{name} is {v!r}", where=where, fix=f"set {name} >= 0")
        if self.normal_mode not in ("aligned", "tilt"):
            raise input_error(f"normal_mode is {self.normal_mode!r}", where=where,
                              fix='use "aligned" or "tilt"')
        if self.press_speed_m_s > self.press_speed_max_m_s:
            raise input_error(f"press_speed_m_s {self.press_speed_m_s} > press_speed_max_m_s "
                              f"{self.press_speed_max_m_s}", where=where,
                              fix="set press_speed_m_s <= press_speed_max_m_s")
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


class Phase(enum.StrEnum):
    """The controller's phases; ``phase.code`` (its position here) is the number logged in the
    streams.  A StrEnum: ``Phase.DONE == "DONE"``, and it serialises as its name."""

    START = "START"
    ALIGN_MOVE = "ALIGN_MOVE"
    CALIBRATE = "CALIBRATE"
    MOVE = "MOVE"
    ARRIVE = "ARRIVE"
    DESCEND = "DESCEND"
    PRESS = "PRESS"
    DWELL = "DWELL"
    RETRACT = "RETRACT"
    DONE = "DONE"
    STOPPED = "STOPPED"

    @property
    def code(self) -> int:
        return _PHASE_CODES[self]


_PHASE_CODES = {p: i for i, p in enumerate(Phase)}
PHASES = tuple(p.value for p in Phase)
"""Phase names; ``PHASES.index(phase)`` (= ``Phase(phase).code``) is the numeric code logged in
the streams."""


@dataclasses.dataclass
class Motion:
    """The current commanded motion of F (frame W): a straight-line polyline (``MOVE``,
    ``RETRACT``, and the descent's start point) or the first joint-space move."""

    path: PathMove | None = None         # the timed polyline being followed (MOVE, RETRACT)
    seg_from: np.ndarray | None = None   # the point F is commanded at (descent, press), or the
    #                                      end of the last path (ARRIVE's target) [m]
    seg_t0: float = 0.0                  # time of seg_from [s]
    line_top: np.ndarray | None = None   # top of the vertical line of a descent [m]
    then: Phase | None = None            # phase after ARRIVE (CALIBRATE or DESCEND)
    q_from: np.ndarray | None = None     # joint-space alignment move [rad]
    q_goal: np.ndarray | None = None
    align_duration: float = 0.0          # [s]


@dataclasses.dataclass
class ProbeProgress:
    """The probe in progress (reset when a target starts)."""

    target: int = -1                     # index into the plan
    descent_floor_z: float = 0.0         # no contact down to here: a miss [m, W]
    t_contact: float = float("nan")      # first touch [s]
    max_excess_kPa: float = 0.0          # largest barometer excess during this probe
    normal_history: tuple = ()           # ((t, n_W), ...) over the settle window
    pressure_history: tuple = ()         # ((t, excess_kPa), ...) over the settle window
    approach: str = ""                   # "predicted", "neighbours" or "safe height"
    blended: bool = False                # on a blended path from the last contact
    cautious: bool = False               # re-approached from the safe height, no prediction
    predicted_z: float = float("nan")    # the estimate's height at the target [m]
    predicted_std: float = float("nan")  # and its posterior std [m]


@dataclasses.dataclass
class Watchdog:
    """The stale-IMU watchdog's memory."""

    last_imu: tuple | None = None        # (gyro_S..., accel_S...) of the last new IMU sample
    last_imu_change_t: float = 0.0


@dataclasses.dataclass
class Record:
    """What the survey has produced so far (only ever grows)."""

    contacts: tuple = ()
    misses: tuple = ()
    probe_log: tuple = ()                # ProbeRecord per recorded contact
    max_excess_kPa: float = 0.0          # over the whole run
    stop_reason: str = ""
    R_WN: np.ndarray | None = None       # alignment of the filter's earth frame N in W


def _forward(group: str, name: str):
    """A read-write property of ProbeState that forwards to ``self.<group>.<name>``."""
    def get(self):
        return getattr(getattr(self, group), name)

    def put(self, value):
        setattr(getattr(self, group), name, value)
    return property(get, put, doc=f"``{group}.{name}``")


@dataclasses.dataclass
class ProbeState:
    """Everything the controller remembers, split by concern; held in the Drake Context
    (abstract state) and copied by :meth:`ProbeController.step`, which never mutates a
    field in place (it assigns new arrays and tuples)."""

    phase: Phase = Phase.START
    phase_t0: float = 0.0
    q_cmd: np.ndarray | None = None      # the joint command [rad] (None: not yet commanded)
    motion: Motion = dataclasses.field(default_factory=Motion)
    probe: ProbeProgress = dataclasses.field(default_factory=ProbeProgress)
    watchdog: Watchdog = dataclasses.field(default_factory=Watchdog)
    record: Record = dataclasses.field(default_factory=Record)

    contacts = _forward("record", "contacts")
    misses = _forward("record", "misses")
    probe_log = _forward("record", "probe_log")
    max_excess_kPa = _forward("record", "max_excess_kPa")
    stop_reason = _forward("record", "stop_reason")
    R_WN = _forward("record", "R_WN")
    target = _forward("probe", "target")

    def copy(self) -> "ProbeState":
        """A copy whose groups can be assigned to without touching this one."""
        s = copy.copy(self)
        s.motion, s.probe = copy.copy(self.motion), copy.copy(self.probe)
        s.watchdog, s.record = copy.copy(self.watchdog), copy.copy(self.record)
        return s

    def __deepcopy__(self, memo):
        # Fields are never mutated in place, so copying the groups is a full copy; Drake clones
        # the abstract state on every update.
        return self.copy()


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


class ProbeRecord(NamedTuple):
    """One recorded probe's timing (``ProbeState.probe_log``); times in s, heights in m (W)."""

    line: int
    index: int
    t_contact: float          # contact detected
    t_record: float           # contact recorded (end of the dwell)
    max_excess_kPa: float     # largest barometer excess during the probe
    settle_s: float           # dwell until settled (or the timeout)
    settled: bool             # False: the dwell ended on its timeout
    approach: str             # "predicted", "neighbours" or "safe height"
    predicted_z: float        # the estimate's height at the target (NaN: none)
    predicted_std: float


def rate_of(history) -> float:
    """Least-squares slope of ((t, value), ...) [value/s] (0 with fewer than 2 samples)."""
    n = len(history)
    if n < 2:
        return 0.0
    tm = sum(t for t, _ in history) / n
    vm = sum(v for _, v in history) / n
    den = sum((t - tm) ** 2 for t, _ in history)
    return 0.0 if den <= 0.0 else sum((t - tm) * (v - vm) for t, v in history) / den


class ProbeController:
    """Pure survey state machine: ``state = controller.step(state, inputs)``.

    Args:
        plan: probe targets in visiting order (``palpate.systems.survey_plan.plan_lines``).
        kinematics: the arm (:class:`ProbeKinematics`).
        config: motion and safety limits.
        geometry: the module's pivot and face (``models/tactile_module.py``).
        align_xy: (x, y) of F at the alignment pose [m] (default: the first target).
    """

    def __init__(self, plan: Sequence[ProbeTarget], kinematics: ProbeKinematics,
                 config: ControllerConfig = ControllerConfig(),
                 geometry: ModuleGeometry = ModuleGeometry(), align_xy=None):
        if not plan:
            raise input_error("the survey plan is empty", where="probe controller",
                              fix="give at least one probe target")
        self.plan = tuple(plan)
        self.kin = kinematics
        self.cfg = config
        self.geo = geometry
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
    def _begin_move(self, s: ProbeState, t, p_from, waypoints, then: Phase | None,
                    phase: Phase = Phase.MOVE, q_seed=None):
        """Start a timed polyline of F (W) from ``p_from`` through ``waypoints`` (one trapezoid
        over its length, capped by the transit limits and the joints' profile limits).  ``MOVE``
        goes on to ``ARRIVE`` and then ``then``; ``RETRACT`` with ``then`` None goes on to the
        next target, with ``then`` DESCEND it is a blended lift that becomes ``MOVE``."""
        c = self.cfg
        points = [np.asarray(p_from, float)] + [np.asarray(w, float) for w in waypoints]
        v, a = c.move_speed_m_s, c.move_accel_m_s2
        if math.isfinite(c.joint_speed_limit_rad_s) or math.isfinite(c.joint_accel_limit_rad_s2):
            seed = q_seed if q_seed is not None else s.q_cmd
            try:
                qs = []
                for pt in points:
                    seed = np.asarray(self.kin.solve(pt, seed), float)
                    qs.append(seed)
                r = joint_rate_per_metre(qs, points)
            except UnreachableError:
                r = 0.0            # the move itself stops with the reason when it gets there
            if r > 0.0:
                v = min(v, c.joint_speed_limit_rad_s / r)
                a = min(a, c.joint_accel_limit_rad_s2 / r)
        s.phase, s.phase_t0 = phase, t
        m = s.motion
        m.path = PathMove.make(points, t, v, a)
        m.seg_from, m.seg_t0, m.then = points[-1], t, then

    def _retract(self, s: ProbeState, t, p_from):
        """Straight up to the safe height, then the next target."""
        c = self.cfg
        p_from = np.asarray(p_from, float)
        self._begin_move(s, t, p_from, [np.array([p_from[0], p_from[1], c.safe_z_m])],
                         None, phase=Phase.RETRACT)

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

    def _advance_segment(self, s: ProbeState, t) -> tuple[np.ndarray, int, bool]:
        """Point of the current path at time t, its segment, and whether it is finished."""
        return s.motion.path.at(t)

    def _stop(self, s: ProbeState, t, q_meas, reason: str) -> ProbeState:
        s.phase, s.phase_t0, s.stop_reason = Phase.STOPPED, t, reason
        s.q_cmd = np.array(q_meas, float)
        s.motion.path = None
        return s

    def _miss(self, s: ProbeState, t, reason: str):
        tg = self.plan[s.probe.target]
        s.misses = s.misses + (Miss(tg.line, tg.index, reason, t),)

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

    def predictor(self, s: ProbeState):
        """The estimate the approach predicts from (:func:`~palpate.systems.probe_motion.
        fit_predictor` over the contacts so far), or None: prediction off or too few
        contacts."""
        c = self.cfg
        if not c.predict or len(s.contacts) < max(2, c.predict_min_contacts):
            return None
        return fit_predictor(s.contacts)

    def prediction(self, gp, x: float, y: float) -> tuple[float, float] | None:
        """(z [m], std [m]): the highest surface the estimate predicts under the pad face
        centred at (x, y) (plus the config's test offset), or None: no estimate, or unsure
        (std over ``predict_max_std_m``)."""
        c = self.cfg
        if gp is None:
            return None
        z, sd, _ = predict_under_pad(gp, x, y, c.pad_half_width_m)
        if not (math.isfinite(z) and math.isfinite(sd)) or sd > c.predict_max_std_m:
            return None
        return z + c.prediction_offset_m, sd

    def _surface_upper(self, s: ProbeState, gp, x: float, y: float) -> float:
        """The highest the surface can be under the pad face centred at (x, y) [m, W] as far
        as the controller knows: the estimate's mean + k std when it is sure, else the
        neighbours' slope cones (at the face's corners), else the safe height."""
        c = self.cfg
        pred = self.prediction(gp, x, y)
        if pred is not None:
            _, _, upper = predict_under_pad(gp, x, y, c.pad_half_width_m)
            return upper + c.prediction_offset_m
        highs = []
        for fx, fy in zip(*footprint(x, y, c.pad_half_width_m)):
            band = self.expected_band(s, ProbeTarget(-1, -1, float(fx), float(fy)))
            if band is None:
                return c.safe_z_m
            highs.append(band[1])
        return max(highs)

    def _start_next_target(self, s: ProbeState, t, p_F, q_meas,
                           from_contact: bool = False) -> ProbeState:
        """Plan the next reachable target: its descent floor, where the fast approach ends
        (the estimate's prediction plus a margin from its uncertainty; else the neighbours'
        band; else the safe height) and the path there (blended from the contact just recorded
        when ``from_contact``: lift, then straight to the approach point if that clears the
        surface's upper bound, else over a travel height about the object)."""
        c = self.cfg
        while True:
            s.probe = ProbeProgress(target=s.probe.target + 1)
            if s.probe.target >= len(self.plan):
                s.phase, s.phase_t0 = Phase.DONE, t
                return s
            tg = self.plan[s.probe.target]
            reason = self._check_reachable(tg, s.q_cmd if s.q_cmd is not None else q_meas)
            if reason is None:
                break
            self._miss(s, t, reason)
        gp = self.predictor(s)
        approach = self._plan_approach(s, tg, gp)
        start = np.asarray(p_F, float)
        if from_contact and c.blend:
            lift = np.array([start[0], start[1], min(start[2] + c.lift_m, c.safe_z_m)])
            fs = np.linspace(0.0, 1.0, max(2, c.clearance_samples))
            uppers = [self._surface_upper(s, gp, *(lift[:2] + f * (approach[:2] - lift[:2])))
                      for f in fs]
            clear = all(lift[2] + f * (approach[2] - lift[2]) >= u + c.travel_clearance_m
                        for f, u in zip(fs[1:-1], uppers[1:-1]))
            ways = [lift]
            if not clear:
                zt = min(c.safe_z_m, max(max(uppers) + c.travel_clearance_m, lift[2]))
                if zt > lift[2] + 1e-9:
                    ways.append(np.array([lift[0], lift[1], zt]))
                ways.append(np.array([tg.x, tg.y, max(zt, approach[2])]))
            if clear or approach[2] < ways[-1][2] - 1e-9:
                ways.append(approach)
            s.probe.blended = True
            self._begin_move(s, t, start, ways, Phase.DESCEND, phase=Phase.RETRACT)
            return s
        self._path_over_safe_height(s, t, start, approach, Phase.MOVE)
        return s

    def _plan_approach(self, s: ProbeState, tg: ProbeTarget, gp) -> np.ndarray:
        """Set the probe's descent floor and approach mode; returns where the fast approach
        ends (p_WF [m]): the estimate ``gp``'s prediction + max(margin, k std) when it is sure,
        else just above the neighbours' band, else the safe height."""
        c = self.cfg
        floor = self.floor_z()
        slow_from, mode = c.safe_z_m, "safe height"
        band = self.expected_band(s, tg)
        if band is not None:
            floor = max(floor, band[0] - c.max_below_m)
            slow_from, mode = min(c.safe_z_m, band[1] + c.approach_clearance_m), "neighbours"
        pred = self.prediction(gp, tg.x, tg.y)
        if pred is not None:
            z, sd = pred
            s.probe.predicted_z, s.probe.predicted_std = z, sd
            z_fast = z + max(c.predict_margin_m, c.predict_k_std * sd)
            if z_fast < slow_from:
                slow_from, mode = z_fast, "predicted"
        slow_from = max(slow_from, floor + c.approach_clearance_m)
        s.probe.descent_floor_z, s.probe.approach = floor, mode
        return np.array([tg.x, tg.y, min(slow_from, c.safe_z_m)])

    def _reapproach(self, s: ProbeState, t, here) -> ProbeState:
        """A blended path touched something before its final descent: the surface is not where
        the estimate said.  Lift to the safe height and approach this target as the first
        probes do (neighbours' band, no prediction)."""
        tg = self.plan[s.probe.target]
        s.probe.cautious, s.probe.blended = True, False
        s.probe.predicted_z = s.probe.predicted_std = float("nan")
        approach = self._plan_approach(s, tg, None)
        self._path_over_safe_height(s, t, np.asarray(here, float), approach, Phase.RETRACT)
        return s

    def _path_over_safe_height(self, s: ProbeState, t, start, approach, phase: Phase):
        """Up to the safe height, across, down to ``approach`` (the path of the first probes)."""
        c = self.cfg
        ways = []
        if start[2] < c.safe_z_m - 1e-9:
            ways.append(np.array([start[0], start[1], c.safe_z_m]))
        ways.append(np.array([approach[0], approach[1], c.safe_z_m]))
        if approach[2] < c.safe_z_m - 1e-9:
            ways.append(approach)
        self._begin_move(s, t, start, ways, Phase.DESCEND, phase=phase)

    # ---- the state machine -------------------------------------------------------------------
    def initial_state(self) -> ProbeState:
        return ProbeState()

    def done(self, s: ProbeState) -> bool:
        return s.phase in (Phase.DONE, Phase.STOPPED)

    def step(self, state: ProbeState, u: ProbeInputs) -> ProbeState:
        """One control tick at time ``u.t``; returns the new state (``state`` is not modified).

        The watchdogs and the force limit run first, in every phase; then the handler of the
        phase (``_HANDLERS``)."""
        if state.phase in (Phase.DONE, Phase.STOPPED):
            return state
        s = state.copy()
        t = u.t
        q_meas = np.asarray(u.q, float)
        stopped = self._watch(s, u, q_meas)
        if stopped is not None:
            return stopped
        R_WE, p_WE = np.asarray(u.R_WE, float), np.asarray(u.p_WE, float)
        tick = _Tick(u, q_meas, R_WE, p_WE, self.p_WF_nominal(R_WE, p_WE), float(u.excess_kPa))
        stopped = self._force_limit(s, tick)
        if stopped is not None:
            return stopped
        return self._HANDLERS[s.phase](self, s, tick)

    # ---- checks of every tick ----------------------------------------------------------------
    def _watch(self, s: ProbeState, u: ProbeInputs, q_meas) -> ProbeState | None:
        """Non-finite and stale sensor readings: the stopped state, or None."""
        c, t, w = self.cfg, u.t, s.watchdog
        # Scalar checks (this runs at every control tick): the IMU sample as a tuple of floats.
        imu = tuple(_floats(u.gyro_S)) + tuple(_floats(u.accel_S))
        if not all(map(math.isfinite, imu)) or not all(map(math.isfinite, _floats(q_meas))):
            return self._stop(s, t, np.where(np.isfinite(q_meas), q_meas, 0.0)
                              if s.q_cmd is None else s.q_cmd,
                              f"non-finite sensor reading at t={t:.3f} s")
        if w.last_imu is None or imu != w.last_imu:
            w.last_imu, w.last_imu_change_t = imu, t
        elif t - w.last_imu_change_t > c.stale_s:
            return self._stop(s, t, q_meas, f"stale IMU: no new sample for "
                              f"{t - w.last_imu_change_t:.3f} s (> stale_s {c.stale_s} s)")
        return None

    def _force_limit(self, s: ProbeState, k: "_Tick") -> ProbeState | None:
        """Track the largest excess; over the limit abort the probe (and retract) or, outside
        a probe, stop.  Returns the stopped state or None."""
        c, t = self.cfg, k.u.t
        s.max_excess_kPa = max(s.max_excess_kPa, k.excess)
        s.probe.max_excess_kPa = max(s.probe.max_excess_kPa, k.excess)
        if k.excess > c.max_excess_kPa:
            if s.phase in (Phase.DESCEND, Phase.PRESS, Phase.DWELL):
                self._miss(s, t, f"force limit: pressure {k.excess:.2f} kPa over baseline "
                                 f"> max_excess_kPa {c.max_excess_kPa}")
                self._retract(s, t, k.p_F)
            elif s.phase != Phase.RETRACT:
                return self._stop(s, t, k.q_meas, f"unexpected contact: pressure "
                                  f"{k.excess:.2f} kPa over baseline in phase {s.phase}")
        return None

    # ---- one handler per phase ---------------------------------------------------------------
    def _on_start(self, s: ProbeState, k: "_Tick") -> ProbeState:
        c, t = self.cfg, k.u.t
        above = np.array([self.align_xy[0], self.align_xy[1], c.safe_z_m])
        try:
            q_goal = np.asarray(self.kin.solve(above, k.q_meas), float)
        except UnreachableError as e:
            return self._stop(s, t, k.q_meas, f"alignment pose unreachable: {e}")
        # Joint-space move from wherever the arm starts (it may not point down yet).
        s.phase, s.phase_t0 = Phase.ALIGN_MOVE, t
        s.motion = Motion(seg_from=above, then=Phase.CALIBRATE, q_from=k.q_meas.copy(),
                          q_goal=q_goal, align_duration=float(np.max(np.abs(q_goal - k.q_meas)))
                          / c.joint_speed_rad_s)
        return self._on_align_move(s, k)

    def _on_align_move(self, s: ProbeState, k: "_Tick") -> ProbeState:
        m, t = s.motion, k.u.t
        frac = 1.0 if m.align_duration <= 0 else min(1.0, (t - s.phase_t0) / m.align_duration)
        s.q_cmd = m.q_from + frac * (m.q_goal - m.q_from)
        if frac >= 1.0:
            s.phase, s.phase_t0 = Phase.ARRIVE, t
        return s

    def _on_calibrate(self, s: ProbeState, k: "_Tick") -> ProbeState:
        t = k.u.t
        if t - s.phase_t0 >= self.cfg.calibrate_s:
            # Thesis eq. 3.39 (imu_world_aligned): R_WN = R_WS_fk R_NS^T.
            s.R_WN = align_world_from_filter(self.R_WS_fk(k.R_WE), np.asarray(k.u.R_NS, float))
            return self._start_next_target(s, t, k.p_F, k.q_meas)
        return s

    def _touched_on_approach(self, s: ProbeState, k: "_Tick") -> ProbeState | None:
        """Contact while moving to (or waiting above) a probe: on the final way down the surface
        is higher than predicted, so press from here; elsewhere, stop."""
        m, t = s.motion, k.u.t
        if m.then != Phase.DESCEND or not k.u.in_contact:
            return None
        if s.phase == Phase.ARRIVE:
            here = m.seg_from
        else:
            here, seg, finished = self._advance_segment(s, t)
            pts = m.path.points
            last = len(pts) - 2
            d = pts[-1] - pts[-2] if len(pts) > 1 else np.zeros(3)
            final_down = finished or (seg == last and d[2] < -1e-9
                                      and math.hypot(d[0], d[1]) < 1e-3)
            if not final_down and s.probe.blended and s.phase == Phase.MOVE:
                return self._reapproach(s, t, here)
            if not final_down:
                return self._stop(s, t, k.q_meas, f"unexpected contact in transit at "
                                  f"{np.round(k.p_F, 4)} m (above the safe height's surface?)")
        s.phase, s.probe.t_contact, m.path = Phase.PRESS, t, None
        m.seg_from, m.seg_t0 = np.asarray(here, float), t
        m.line_top = m.seg_from
        return s

    def _follow_line(self, s: ProbeState, k: "_Tick") -> tuple[ProbeState | None, int, bool]:
        """Command the current point of the path; (stopped state or None, segment, finished)."""
        m = s.motion
        p, seg, finished = self._advance_segment(s, k.u.t)
        pts = m.path.points
        line = (pts[seg], pts[seg + 1]) if len(pts) > 1 else None
        reason = self._command(s, p, k.q_meas, line)
        if reason:
            return self._stop(s, k.u.t, k.q_meas, reason), seg, True
        return None, seg, finished

    def _on_move(self, s: ProbeState, k: "_Tick") -> ProbeState:
        touched = self._touched_on_approach(s, k)
        if touched is not None:
            return touched
        stopped, _, finished = self._follow_line(s, k)
        if stopped is not None:
            return stopped
        if finished:
            s.phase, s.phase_t0 = Phase.ARRIVE, k.u.t
        return s

    def _on_retract(self, s: ProbeState, k: "_Tick") -> ProbeState:
        """Up from the surface: straight to the safe height and on to the next target (after a
        miss or an abort), or the lift of a blended path, which becomes ``MOVE`` once the pad
        is off the surface (contact is expected until then)."""
        stopped, seg, finished = self._follow_line(s, k)
        if stopped is not None:
            return stopped
        t, m = k.u.t, s.motion
        if m.then is None:
            if finished:
                s.phase_t0 = t
                return self._start_next_target(s, t, m.seg_from, k.q_meas)
            return s
        if finished:
            s.phase, s.phase_t0 = Phase.ARRIVE, t
        elif seg >= 1 and not k.u.in_contact:
            s.phase, s.phase_t0 = Phase.MOVE, t
        return s

    def _on_arrive(self, s: ProbeState, k: "_Tick") -> ProbeState:
        touched = self._touched_on_approach(s, k)
        if touched is not None:
            return touched
        c, t, m = self.cfg, k.u.t, s.motion
        err = float(np.linalg.norm(k.p_F - m.seg_from))
        if err <= c.arrive_tol_m:
            s.phase, s.phase_t0 = m.then, t
            if s.phase == Phase.DESCEND:
                m.seg_t0, m.line_top = t, m.seg_from
        elif t - s.phase_t0 > c.arrive_timeout_s:
            return self._stop(s, t, k.q_meas, f"arm did not reach {np.round(m.seg_from, 4)} m "
                              f"within {c.arrive_timeout_s} s (off by {err * 1000:.1f} mm)")
        return s

    def _on_descend(self, s: ProbeState, k: "_Tick") -> ProbeState:
        if k.u.in_contact:
            s.phase, s.probe.t_contact = Phase.PRESS, k.u.t
            return self._on_press(s, k)
        return self._lower(s, k, self.cfg.descent_speed_m_s)

    def press_speed(self, excess_kPa: float) -> float:
        """Press speed [m/s] at a barometer excess: ``press_speed_max_m_s`` far from
        ``press_kPa``, falling linearly over the last ``press_slow_kPa`` to ``press_speed_m_s``
        (the pad is met fast and reaches the press force slowly: small overshoot)."""
        c = self.cfg
        left = (c.press_kPa - float(excess_kPa)) / c.press_slow_kPa
        return c.press_speed_m_s + (c.press_speed_max_m_s - c.press_speed_m_s) * min(
            1.0, max(0.0, left))

    def _on_press(self, s: ProbeState, k: "_Tick") -> ProbeState:
        c = self.cfg
        if k.excess >= c.press_kPa:
            # Pressed enough for the soft pad to settle onto the surface: hold here.
            return self._begin_dwell(s, k.u.t)
        return self._lower(s, k, self.press_speed(k.excess))

    def _lower(self, s: ProbeState, k: "_Tick", speed: float) -> ProbeState:
        """Move F straight down from ``motion.seg_from`` at ``speed`` since ``seg_t0`` towards
        the descent floor: at the floor a press dwells, a descent records a miss and retracts."""
        t, m, floor = k.u.t, s.motion, s.probe.descent_floor_z
        z = m.seg_from[2] - speed * (t - m.seg_t0)
        here = np.array([m.seg_from[0], m.seg_from[1], z])
        m.seg_from, m.seg_t0 = here, t
        if z <= floor:
            if s.phase == Phase.PRESS:
                return self._begin_dwell(s, t)
            self._miss(s, t, f"no contact down to z = {floor:.4f} m")
            self._retract(s, t, here)
            return s
        top = m.line_top if m.line_top is not None else here
        reason = self._command(s, here, k.q_meas, (top, np.array([top[0], top[1], floor])))
        if reason:
            return self._stop(s, t, k.q_meas, reason)
        return s

    def _begin_dwell(self, s: ProbeState, t) -> ProbeState:
        s.phase, s.phase_t0 = Phase.DWELL, t
        s.probe.normal_history = s.probe.pressure_history = ()
        return s

    def _on_dwell(self, s: ProbeState, k: "_Tick") -> ProbeState:
        """Hold until settled: over the last ``settle_window_s`` the fused normal within
        ``settle_deg``, the barometer's rate under ``settle_kPa_s`` and the gyroscope under
        ``settle_gyro_rad_s`` (after at least ``dwell_min_s``), or ``dwell_max_s`` at most;
        then record the contact with its settle time and lift towards the next target."""
        c, t, u, p = self.cfg, k.u.t, k.u, s.probe
        if c.normal_mode == "aligned":
            R_WS = s.R_WN @ np.asarray(u.R_NS, float)
        else:   # the filter's up direction in S: z_N expressed in S
            R_WS = R_WS_from_tilt(self.R_WS_fk(k.R_WE), np.asarray(u.R_NS, float)[2, :])
        n_W = R_WS[:, 2]
        w = c.settle_window_s
        p.normal_history = tuple((tt, n) for tt, n in p.normal_history
                                 if t - tt <= w) + ((t, n_W),)
        p.pressure_history = tuple((tt, e) for tt, e in p.pressure_history
                                   if t - tt <= w) + ((t, k.excess),)
        dt_in = t - s.phase_t0
        full = len(p.normal_history) > 1 and t - p.normal_history[0][0] >= 0.9 * w
        steady = full and max(angle_deg(n, n_W) for _, n in p.normal_history) <= c.settle_deg
        still = float(np.linalg.norm(u.gyro_S)) < c.settle_gyro_rad_s
        calm = full and abs(rate_of(p.pressure_history)) <= c.settle_kPa_s
        if not u.in_contact and dt_in > 0.05:
            self._miss(s, t, "contact lost during dwell")
            self._retract(s, t, k.p_F)
            return s
        if not (dt_in >= c.dwell_max_s or (dt_in >= c.dwell_min_s and steady and still
                                            and calm)):
            return s
        tg = self.plan[p.target]
        # The normal: the mean over the settle window (averages the filter's noise).
        n = np.mean([v for _, v in p.normal_history], axis=0)
        n = n / np.linalg.norm(n)
        R_WS = rotation_between(n_W, n) @ R_WS
        point = self.contact_point(k.R_WE, k.p_WE, R_WS, k.excess)
        s.contacts = s.contacts + (Contact(tg.line, tg.index, point, n, t, settle_s=dt_in),)
        s.probe_log = s.probe_log + (ProbeRecord(
            tg.line, tg.index, p.t_contact, t, p.max_excess_kPa, dt_in,
            dt_in < c.dwell_max_s, p.approach, p.predicted_z, p.predicted_std),)
        if c.blend:
            return self._start_next_target(s, t, k.p_F, k.q_meas, from_contact=True)
        self._retract(s, t, k.p_F)
        return s

    def _on_end(self, s: ProbeState, k: "_Tick") -> ProbeState:
        return s

    _HANDLERS = {
        Phase.START: _on_start, Phase.ALIGN_MOVE: _on_align_move,
        Phase.CALIBRATE: _on_calibrate, Phase.MOVE: _on_move, Phase.ARRIVE: _on_arrive,
        Phase.DESCEND: _on_descend, Phase.PRESS: _on_press, Phase.DWELL: _on_dwell,
        Phase.RETRACT: _on_retract, Phase.DONE: _on_end, Phase.STOPPED: _on_end,
    }


@dataclasses.dataclass(frozen=True)
class _Tick:
    """One tick's inputs with what every handler derives from them (frame W)."""

    u: ProbeInputs
    q_meas: np.ndarray      # measured joints (4,) [rad]
    R_WE: np.ndarray
    p_WE: np.ndarray
    p_F: np.ndarray         # untilted face centre from forward kinematics [m]
    excess: float           # barometer excess [kPa]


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
                0, float(Phase(self.probe_state(ctx).phase).code)),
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
