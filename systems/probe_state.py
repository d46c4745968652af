"""The probe controller's data: its configuration, one tick's inputs, the phases and the state
it keeps in the Drake Context (split by concern), the records it produces, and the small
orientation helpers they share.  The logic is :mod:`palpate.systems.probe_controller`.

Frames: W base, E end effector, S sensor, F face centre, P pad pivot, N filter earth frame
(docs/ARCHITECTURE.md).  Metres, radians, seconds, kPa.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
from typing import NamedTuple

import numpy as np

from palpate.checks import check_nonnegative, check_positive
from palpate.errors import input_error
from palpate.systems.probe_motion import PathMove
from palpate.systems.quaternion import to_rotation_matrix
from palpate.rotations import rotation_between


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
    # barometer's rate [kPa/s] (a least-squares slope; 2 kPa/s is ~4x its noise's over 0.2 s,
    # ~2x over the 0.12 s window: 7 samples of the 50 Hz barometer).  Issue 23: a 0.12 s window
    # (0.2 s before) ends the dwell 0.06 s sooner with the normal error and RMSE within 5 % on
    # the benchmark surfaces (docs/survey.md).
    dwell_min_s: float = 0.1
    dwell_max_s: float = 1.0
    settle_gyro_rad_s: float = 0.03
    settle_deg: float = 0.3
    settle_window_s: float = 0.12
    settle_kPa_s: float = 2.0
    # After the first touch the pad is pressed on at press_speed_m_s until the barometer reads
    # press_kPa over its baseline (the soft pad needs a little force to lie flat on a slope,
    # 5 kPa is 2 N at the simulated module's 2.5 kPa/N), then held for the dwell.
    # The press runs at press_speed_max_m_s and slows linearly over the last press_slow_kPa to
    # press_speed_m_s (small overshoot of the press force).
    press_kPa: float = 5.0
    press_speed_m_s: float = 0.004
    press_speed_max_m_s: float = 0.014
    press_slow_kPa: float = 3.0
    # Where the recorded normal's heading comes from: "aligned" (thesis 3.3.4: n_W = (R_WN
    # R_NS)[:, 2], heading from the filter, i.e. the magnetometer) or "tilt" (the filter's
    # gravity direction in S for the tilt, the heading from forward kinematics: the pad's
    # compliance tilts it but cannot twist it about z_S, so a hard-iron or heading error of the
    # magnetometer cannot rotate the normal; see normal_from_tilt).
    normal_mode: str = "aligned"
    # Force limit, as barometer pressure over its baseline [kPa].
    max_excess_kPa: float = 8.0
    # Stale-sensor watchdog: no new IMU frame this long stops the survey [s] (a new frame: its
    # sequence number or time stamp changed, where the stream gives them; else its values).
    stale_s: float = 0.25
    # Frozen readings: new frames whose values have not changed this long are named in the
    # survey's diagnoses (a sensor stuck behind a live microcontroller), not a stop [s].
    frozen_s: float = 5.0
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
    # (tests: -0.005 predicts 5 mm below the real surface).  Issue 23: from 2 contacts and up
    # to a 3 mm std (3 and 1.5 mm before; the margin, 3 std, then grows to 9 mm): on the
    # workspace benchmark's 20 mm grids the second and third probe of a survey and the start of
    # each line were in the slope cones' band (up to 21 mm of slow descent); the prediction
    # errs there by under 0.5 std (surface higher than predicted by at most 0.5 mm).
    predict: bool = True
    predict_min_contacts: int = 2
    predict_max_std_m: float = 0.003
    predict_margin_m: float = 0.005
    predict_k_std: float = 3.0
    prediction_offset_m: float = 0.0
    # Blended retract + travel: lift lift_m off the contact, then straight to the next approach
    # point when that line keeps travel_clearance_m over the surface's upper bound (checked at
    # clearance_samples points), else over a travel height that does; never above safe_z_m.
    blend: bool = True
    lift_m: float = 0.003
    # The blended path's last stretch straight down onto the approach point [m].
    approach_vertical_m: float = 0.003
    # The smooth hop (issue 23): from the top of the lift a curve leaving straight up and
    # arriving straight down above the approach point (systems/joint_timing.py hop_curve), so
    # the path need not stop at its corners; its control points raised each of hop_rise times
    # the hop's length in (x, y) over its ends (then higher until it clears the surface); the
    # fastest of those and the cornered path is taken.
    smooth_hop: bool = True
    hop_rise: tuple = (0.4, 0.7, 1.0)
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
        check_positive(self, (
            "move_speed_m_s", "descent_speed_m_s", "arrive_tol_m", "arrive_timeout_s",
            "dwell_max_s", "settle_gyro_rad_s", "settle_deg", "settle_window_s", "max_excess_kPa",
            "stale_s", "frozen_s", "max_joint_step_rad", "max_below_m", "joint_speed_rad_s",
            "press_kPa",
            "press_speed_m_s", "move_accel_m_s2", "joint_speed_limit_rad_s",
            "joint_accel_limit_rad_s2", "press_speed_max_m_s", "press_slow_kPa", "settle_kPa_s",
            "predict_max_std_m", "predict_margin_m"), where=where, allow_inf=True)
        check_nonnegative(self, ("calibrate_s", "dwell_min_s", "table_clearance_m", "lift_m",
                                 "approach_vertical_m", "travel_clearance_m", "predict_k_std"),
                          where=where)
        rise = tuple(self.hop_rise)
        if not all(isinstance(k, (int, float)) and math.isfinite(k) and k > 0 for k in rise):
            raise input_error(f"hop_rise is {self.hop_rise!r}", where=where,
                              fix="give a tuple of rises > 0 (times the hop's length), e.g. "
                                  "(0.4, 0.7, 1.0), or set smooth_hop False")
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
    imu_frame: tuple | None = None  # (sequence number, stamp [s]) of the newest IMU frame


@dataclasses.dataclass(frozen=True)
class Miss:
    """A probe that gave no contact: its place and why."""

    line: int
    index: int
    reason: str
    t: float
    # "unreachable", "no_contact", "blocked", "force_limit", "contact_lost" ("" if unknown).
    kind: str = ""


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


def _freeze(value) -> None:
    """Make every numpy array reachable from ``value`` (through tuples, dataclasses and plain
    objects' attributes, e.g. a PathMove's points and spline) read-only, in place. A group
    (_ReadOnlyValues) is skipped: its fields were frozen when they were assigned."""
    if isinstance(value, _SCALARS) or isinstance(value, _ReadOnlyValues):
        return
    if type(value) is np.ndarray:
        value.flags.writeable = False
    elif isinstance(value, tuple):
        for item in value:
            _freeze(item)
    elif hasattr(value, "__dict__") and not isinstance(value, _NOT_VALUES):
        for item in vars(value).values():
            _freeze(item)


_SCALARS = (type(None), bool, int, float, str, enum.Enum)
_SCALAR_TYPES = frozenset((type(None), bool, int, float, str))
_NOT_VALUES = (type, types.ModuleType, types.FunctionType, types.MethodType)


class _ReadOnlyValues:
    """A field assigned on one of ProbeState's groups has its arrays made read-only, so that the
    Context's states can share them (ProbeState.__deepcopy__): an in-place write raises instead
    of changing another copy. Assignment itself is free: each copy has its own groups."""

    def __setattr__(self, name, value):
        if type(value) not in _SCALAR_TYPES:       # the common case, without a call
            _freeze(value)
        object.__setattr__(self, name, value)


@dataclasses.dataclass
class Motion(_ReadOnlyValues):
    """The current commanded motion of F (frame W): a straight-line polyline (``MOVE``,
    ``RETRACT``, and the descent's start point) or the first joint-space move."""

    path: PathMove | None = None         # the timed polyline being followed (MOVE, RETRACT)
    seg_from: np.ndarray | None = None   # the point F is commanded at (descent, press), or the
    #                                      end of the last path (ARRIVE's target) [m]
    seg_t0: float = 0.0                  # time of seg_from [s]
    line_top: np.ndarray | None = None   # top of the vertical line of a descent [m]
    last_p_F: tuple | None = None        # (t, measured p_WF) at the last ARRIVE tick
    then: Phase | None = None            # phase after ARRIVE (CALIBRATE or DESCEND)
    q_from: np.ndarray | None = None     # joint-space alignment move [rad]
    q_goal: np.ndarray | None = None
    align_duration: float = 0.0          # [s]
    pitch: float = 0.0                   # the pad pitch the arm holds (IK of every move) [rad]


@dataclasses.dataclass
class ProbeProgress(_ReadOnlyValues):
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
    max_residual_rad: float = 0.0        # largest joint residual vs the servo model [rad]
    safety_events: tuple = ()            # ("kind: sentence", ...) seen during this probe
    safety: tuple = ()                   # safety events (kinds) during this probe: a contact
    #                                      recorded after one is "tainted" (issue 23 item 4)


@dataclasses.dataclass
class Watchdog(_ReadOnlyValues):
    """The stale-IMU watchdog's memory."""

    last_imu: tuple | None = None        # (gyro_S..., accel_S...) of the last new IMU sample
    last_imu_change_t: float = 0.0
    last_frame: tuple | None = None      # (seq, stamp) of the last new IMU frame
    last_frame_t: float = 0.0
    frozen: str = ""                     # the frozen-readings diagnosis ("" : none seen)
    monitor: object = None               # MotionMonitor state (systems/motion_monitor.py)


@dataclasses.dataclass
class Record(_ReadOnlyValues):
    """What the survey has produced so far (only ever grows)."""

    contacts: tuple = ()
    misses: tuple = ()
    probe_log: tuple = ()                # ProbeRecord per recorded contact
    max_excess_kPa: float = 0.0          # over the whole run
    stop_reason: str = ""
    R_WN: np.ndarray | None = None       # alignment of the filter's earth frame N in W
    # Adaptive probing (empty without a planner): targets added online after the plan, the GP
    # hyperparameters the planner warm-starts from, the contact count at its last search,
    # (t, reason, target, predicted RMS [m]) per decision, and why it stopped.
    added: tuple = ()
    adaptive_hyper: object | None = None
    adaptive_refit_at: int | None = None
    adaptive_log: tuple = ()
    adaptive_stop: str = ""
    # Follow-up probes (issue 33; empty without a follow-up planner): whether they have been
    # planned, the contact count then (the survey before them), the targets added (their
    # ProbeTargets are in ``added`` too, ``origin`` "follow-up ..."), the planner's FollowUp
    # per target and the sentences of those dropped (no pitch reaches them).
    follow_up_planned: bool = False
    follow_up_at: int = 0
    follow_ups: tuple = ()
    follow_up_dropped: tuple = ()


def _forward(group: str, name: str):
    """A read-write property of ProbeState that forwards to ``self.<group>.<name>``."""
    def get(self):
        return getattr(getattr(self, group), name)

    def put(self, value):
        setattr(getattr(self, group), name, value)
    return property(get, put, doc=f"``{group}.{name}``")


@dataclasses.dataclass
class ProbeState(_ReadOnlyValues):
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
        s = _shallow(self)
        # Straight into __dict__: the groups' values are frozen already (_ReadOnlyValues).
        s.__dict__.update(motion=_shallow(self.motion), probe=_shallow(self.probe),
                          watchdog=_shallow(self.watchdog), record=_shallow(self.record))
        return s

    def __deepcopy__(self, memo):
        """A deep copy that shares only what cannot change: the groups are new objects (a field
        assigned on the copy never reaches this state), and their values are scalars, tuples,
        frozen records (Contact, Miss, ProbeRecord, PathMove, MonitorState) and numpy arrays
        made read-only when they were assigned (_ReadOnlyValues). Drake clones the abstract
        state twice per update; copying every array and contact instead would cost ~0.7-1.3 ms
        per clone, 7-13 s of the default survey's 9506 clones (measured on its states)."""
        new = self.copy()
        memo[id(self)] = new
        return new


def _shallow(obj):
    """``copy.copy`` of a plain (``__dict__``) dataclass instance, without the reduce protocol
    (the controller copies its state's groups at every tick)."""
    new = object.__new__(type(obj))
    new.__dict__.update(obj.__dict__)
    return new


def approach_R_WE(yaw: float) -> np.ndarray:
    """R_WE pointing straight down (x_E = -z_W) with base yaw ``yaw`` (y_E horizontal)."""
    c, s = math.cos(yaw), math.sin(yaw)
    x_E = np.array([0.0, 0.0, -1.0])
    y_E = np.array([-s, c, 0.0])
    z_E = np.cross(x_E, y_E)
    return np.column_stack([x_E, y_E, z_E])


def quat_to_R(q) -> np.ndarray:
    """Rotation matrix of a quaternion w-x-y-z (normalised first; identity for a zero or
    non-finite one, e.g. the filter's output before its first sample):
    :func:`palpate.systems.quaternion.to_rotation_matrix` otherwise."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        # The control tick's case, on Python floats (the arithmetic of to_rotation_matrix's
        # one-quaternion path, bit for bit: the norm is numpy's, sqrt(q . q)).
        n = float(q.dot(q))
        if not math.isfinite(n) or n == 0.0:
            return np.eye(3)
        w, x, y, z = (q / math.sqrt(n)).tolist()
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
    n = float(np.sum(q * q))
    if not np.isfinite(n) or n == 0.0:
        return np.eye(3)
    return to_rotation_matrix(q)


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
    # Issue 23: the largest joint residual against the servo model during the probe [rad] and
    # the safety events seen during it ("kind: sentence", ...; empty: none). A contact whose
    # probe saw one (e.g. a mount or finger pushing the arm while the pad also touches) is not
    # a clean contact.
    max_residual_rad: float = 0.0
    safety_events: tuple = ()


def rate_of(history) -> float:
    """Least-squares slope of ((t, value), ...) [value/s] (0 with fewer than 2 samples)."""
    n = len(history)
    if n < 2:
        return 0.0
    tm = sum(t for t, _ in history) / n
    vm = sum(v for _, v in history) / n
    den = sum((t - tm) ** 2 for t, _ in history)
    return 0.0 if den <= 0.0 else sum((t - tm) * (v - vm) for t, v in history) / den
