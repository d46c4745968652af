"""Pure numpy kinematics of the OpenMANIPULATOR-X with the tactile module (no Drake).

Frames: W = ``base_link`` (x forward, z up), E = ``end_effector``, S = ``tactile_sensor``
(untilted pad), F = ``pad_face``; N = the Madgwick filter's earth frame (NWU). Units: m, rad.
Joint vector ``q = (joint1, joint2, joint3, joint4)``.

- Forward kinematics (thesis 3.3.3, eq. 3.32): ``X_WE = X_W,link1 * ... * X_link5,E`` with the
  ROBOTIS joint origins of :mod:`palpate.models.arm`. joint1 turns about z_W; joints 2-4 about
  parallel y axes, so ``R_WE = RotZ(q1) RotY(q2 + q3 + q4)``. The end effector's *pitch* is
  ``q2 + q3 + q4``: 0 points x_E forward (horizontal), ``PITCH_DOWN = pi/2`` points it straight
  down (``x_E = -z_W``), the survey's approach.
- Probe inverse kinematics: a point T fixed in E (``p_ET``; default S, or the face centre F) to a
  target ``p_WT`` with a given pitch. Analytic: base yaw ``q1 = atan2(y, x - 0.012)`` (joint1
  sits 0.012 m ahead of the base origin; corrected for a lateral ``p_ET``), then a planar
  two-link solution for the wrist (joint4) with both elbow branches. Candidates outside the
  joint limits are dropped; the one nearest the current configuration wins.
- Frame alignment (thesis 3.3.4, eqs. 3.38-3.39, ``imu_world_aligned``): at the alignment pose,
  ``R_WN = R_WS_fk R_NS^T``; afterwards ``R_WS = R_WN R_NS(t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from palpate.errors import UnreachableError, input_error
from palpate.models.arm import (JOINT_NAMES, P_BASE_JOINT1, P_LINK2_JOINT2, P_LINK3_JOINT3,
                                P_LINK4_JOINT4, P_LINK5_E, Q_LOWER, Q_UPPER)
from palpate.models.tactile_module import P_EF, P_ES, X_EF_nominal, X_ES_nominal
from palpate.rotations import rot_y, rot_z

PITCH_DOWN = math.pi / 2.0
"""End-effector pitch q2 + q3 + q4 [rad] that points x_E straight down (x_E = -z_W)."""
LIMIT_TOL = 1e-9
"""Slack on the joint limits when accepting an IK solution [rad]."""

_J1 = np.array(P_BASE_JOINT1)  # joint1 origin in W
_H2 = P_LINK2_JOINT2[2]  # joint2 height above joint1
_V1 = np.array([P_LINK3_JOINT3[0], P_LINK3_JOINT3[2]])  # joint2 -> joint3, planar (x, z)
_L1 = float(np.hypot(*_V1))
_ALPHA1 = math.atan2(_V1[1], _V1[0])
_L2 = P_LINK4_JOINT4[0]  # joint3 -> joint4 (along x of link4)
_LE = P_LINK5_E[0]  # joint4 -> E (along x of link5)
_LO = tuple(float(v) for v in Q_LOWER)
_HI = tuple(float(v) for v in Q_UPPER)


def _wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def as_joint_vector(q) -> np.ndarray:
    """``q`` as a float 4-vector [rad]; InputError if it is not 4 finite numbers."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise input_error(f"joint positions {q!r} are not 4 finite numbers", where="q",
                          fix="pass (joint1, joint2, joint3, joint4) in radians")
    return q


def _as_point(p, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise input_error(f"{p!r} is not 3 finite numbers", where=name,
                          fix="pass a point (x, y, z) in metres")
    return p


# ---- forward kinematics ------------------------------------------------------------------------
def fk_X_WE(q) -> np.ndarray:
    """Pose of E in W for joint positions ``q`` [rad], as a 4x4 homogeneous matrix [m]
    (thesis eq. 3.32 with ROBOTIS's joint origins)."""
    q1, q2, q3, q4 = as_joint_vector(q)
    R1 = rot_z(q1)
    p = _J1 + R1 @ np.array([0.0, 0.0, _H2])
    R = R1 @ rot_y(q2)
    p = p + R @ np.array(P_LINK3_JOINT3)
    R = R @ rot_y(q3)
    p = p + R @ np.array(P_LINK4_JOINT4)
    R = R @ rot_y(q4)
    p = p + R @ np.array(P_LINK5_E)
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def fk_X_WS(q) -> np.ndarray:
    """Pose of S (untilted pad) in W, 4x4 [m]: ``X_WE X_ES`` (thesis eq. 3.36)."""
    return fk_X_WE(q) @ X_ES_nominal()


def fk_X_WF(q) -> np.ndarray:
    """Pose of the face centre F (untilted pad, axes of S) in W, 4x4 [m]."""
    return fk_X_WE(q) @ X_EF_nominal()


def fk_p_WT(q, p_ET=P_ES) -> np.ndarray:
    """Position in W of the point T fixed in E at ``p_ET`` [m]."""
    X = fk_X_WE(q)
    return X[:3, :3] @ _as_point(p_ET, "p_ET") + X[:3, 3]


def pitch_of(q) -> float:
    """End-effector pitch ``q2 + q3 + q4`` [rad] (``PITCH_DOWN`` = x_E straight down)."""
    q = as_joint_vector(q)
    return float(q[1] + q[2] + q[3])


# ---- inverse kinematics ------------------------------------------------------------------------
@dataclass(frozen=True)
class IkCandidate:
    """One analytic IK branch: ``q`` [rad] (None if geometrically impossible), the branch
    labels, and why it was rejected (empty if it is a valid solution)."""

    q: np.ndarray | None
    shoulder: str  # "front" (yaw toward the target) or "back" (yaw turned by pi)
    elbow: str  # "up" or "down"
    reason: str
    violation: float  # worst joint-limit excess [rad] (inf if no q)

    @property
    def valid(self) -> bool:
        return self.q is not None and not self.reason


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.4f}" for v in p) + ")"


def ik_candidates(p_WT, *, p_ET=P_ES, pitch: float = PITCH_DOWN,
                  q1_if_on_axis: float = 0.0) -> list[IkCandidate]:
    """All analytic IK branches (2 shoulder x 2 elbow) putting the point T (``p_ET`` in E) at
    ``p_WT`` [m] with end-effector pitch ``pitch`` [rad]; each marked valid or not (reach,
    joint limits). ``q1_if_on_axis`` is the yaw used when T's target lies on joint1's axis."""
    return _candidates(p_WT, p_ET, pitch, q1_if_on_axis, explain=True)


def _candidates(p_WT, p_ET, pitch: float, q1_if_on_axis: float, *, explain: bool
                ) -> list[IkCandidate]:
    """:func:`ik_candidates`; with ``explain`` False an invalid branch's reason is only a
    marker (the same branches, q and validity, without formatting the sentences: the
    controller solves IK many times per probe and needs the reasons only when none is valid)."""
    p_WT = _as_point(p_WT, "p_WT")
    a, b, c = (float(v) for v in _as_point(p_ET, "p_ET"))
    d = [float(v) for v in p_WT - _J1]
    rho2 = d[0] ** 2 + d[1] ** 2
    out: list[IkCandidate] = []
    if rho2 < b * b - 1e-18:
        for sh in ("front", "back"):
            for el in ("up", "down"):
                out.append(IkCandidate(None, sh, el,
                                       f"the target is {math.sqrt(rho2):.4f} m from joint1's "
                                       f"axis, closer than the point's lateral offset "
                                       f"{abs(b):.4f} m", math.inf))
        return out
    X_abs = math.sqrt(max(rho2 - b * b, 0.0))
    # Wrist (joint4) offset from T, planar in link2's (x, z) after yaw.
    u, w = _LE + a, c
    cp, sp = math.cos(pitch), math.sin(pitch)
    off_x, off_z = u * cp + w * sp, -u * sp + w * cp
    for shoulder, X in (("front", X_abs), ("back", -X_abs)):
        if rho2 < 1e-24 and b == 0.0:
            q1 = q1_if_on_axis if shoulder == "front" else _wrap(q1_if_on_axis + math.pi)
        else:
            q1 = _wrap(math.atan2(d[1], d[0]) - math.atan2(b, X))
        Wx = X - off_x
        Wz = d[2] - _H2 - off_z
        r = math.hypot(Wx, Wz)
        D = (r * r - _L1 * _L1 - _L2 * _L2) / (2.0 * _L1 * _L2)
        if abs(D) > 1.0 + 1e-12:
            why = (f"out of reach: the wrist (joint4) would be {r:.4f} m from joint2, "
                   f"outside [{abs(_L1 - _L2):.4f}, {_L1 + _L2:.4f}] m")
            for elbow in ("up", "down"):
                out.append(IkCandidate(None, shoulder, elbow, why, math.inf))
            continue
        D = min(1.0, max(-1.0, D))
        psi = math.atan2(Wz, Wx)
        for elbow, sign in (("up", 1.0), ("down", -1.0)):
            q3 = _wrap(sign * math.acos(D) - _ALPHA1)
            beta = math.atan2(_L1 * math.sin(_ALPHA1) - _L2 * math.sin(q3),
                              _L1 * math.cos(_ALPHA1) + _L2 * math.cos(q3))
            q2 = _wrap(beta - psi)
            q4 = _wrap(pitch - q2 - q3)
            qs = (q1, q2, q3, q4)
            over = [max(_LO[i] - qs[i], qs[i] - _HI[i]) for i in range(4)]
            if not explain:
                reason = "joint limit" if any(o > LIMIT_TOL for o in over) else ""
            else:
                reason = "; ".join(
                    f"{JOINT_NAMES[i]} = {qs[i]:.4f} rad "
                    + (f"below its lower limit {_LO[i]:.4f}" if qs[i] < _LO[i]
                       else f"above its upper limit {_HI[i]:.4f}")
                    for i in range(4) if over[i] > LIMIT_TOL)
            out.append(IkCandidate(np.array(qs), shoulder, elbow, reason, max(max(over), 0.0)))
    return out


def ik_solutions(p_WT, *, p_ET=P_ES, pitch: float = PITCH_DOWN, q_current=None) -> list:
    """Valid IK solutions (4-vectors [rad]) for T at ``p_WT``, nearest ``q_current`` first."""
    qc = np.zeros(4) if q_current is None else as_joint_vector(q_current)
    cands = ik_candidates(p_WT, p_ET=p_ET, pitch=pitch, q1_if_on_axis=float(qc[0]))
    sols = [c.q for c in cands if c.valid]
    sols.sort(key=lambda q: float(np.linalg.norm(q - qc)))
    return sols


def solve_probe_ik(p_WT, *, p_ET=P_ES, pitch: float = PITCH_DOWN, q_current=None) -> np.ndarray:
    """Joint positions [rad] putting the point T fixed in E (``p_ET`` [m]; default the sensor
    origin S, ``P_EF`` for the face centre) at ``p_WT`` [m] in W with end-effector pitch
    ``pitch`` [rad] (default x_E straight down). Of the valid elbow/shoulder branches, the one
    nearest ``q_current`` (default zeros) in joint space.

    Raises :class:`palpate.errors.UnreachableError` naming the target, and why: out of reach,
    or which joint's limit every branch would violate.
    """
    p_WT = _as_point(p_WT, "p_WT")
    qc = np.zeros(4) if q_current is None else as_joint_vector(q_current)
    valid = [c.q for c in _candidates(p_WT, p_ET, pitch, float(qc[0]), explain=False)
             if c.valid]
    if valid:
        return min(valid, key=lambda q: float(np.linalg.norm(q - qc)))
    cands = ik_candidates(p_WT, p_ET=p_ET, pitch=pitch, q1_if_on_axis=float(qc[0]))
    target = (f"target p_WT = {_fmt(p_WT)} m for the point p_ET = {_fmt(_as_point(p_ET, 'p_ET'))}"
              f" m of the end effector at pitch {pitch:.4f} rad")
    # Prefer the reason of the branch nearest feasibility; fall back to the reach message.
    with_q = [c for c in cands if c.q is not None]
    if with_q:
        best = min(with_q, key=lambda c: c.violation)
        front = [c for c in with_q if c.shoulder == "front"]
        details = "; ".join(f"{c.shoulder} shoulder, elbow {c.elbow}: {c.reason}"
                            for c in (front or with_q))
        raise UnreachableError(
            f"{target} is unreachable: every branch within reach violates a joint limit "
            f"(nearest: {best.shoulder} shoulder, elbow {best.elbow}: {best.reason}). "
            f"Branches: {details}. Move the target or change the pitch.")
    raise UnreachableError(f"{target} is unreachable: {cands[0].reason}. "
                           "Move the target closer to the arm or change the pitch.")


# ---- reachable region --------------------------------------------------------------------------
def reachable_x_intervals(y: float, z: float, *, p_ET=P_EF, pitch: float = PITCH_DOWN,
                          x_min: float = -0.45, x_max: float = 0.45, step: float = 5e-4,
                          tol: float = 1e-6) -> list[tuple[float, float]]:
    """The x intervals [m] (in W, at fixed ``y``, ``z``) where the point T (default the face
    centre F) is reachable with pitch ``pitch`` within the joint limits: a scan at ``step``
    with each edge refined by bisection to ``tol``. Collisions are not considered."""

    def ok(x: float) -> bool:
        return any(c.valid for c in ik_candidates((x, y, z), p_ET=p_ET, pitch=pitch))

    def edge(x_in: float, x_out: float) -> float:
        while abs(x_out - x_in) > tol:
            mid = 0.5 * (x_in + x_out)
            if ok(mid):
                x_in = mid
            else:
                x_out = mid
        return x_in

    xs = np.arange(x_min, x_max + 0.5 * step, step)
    flags = [ok(float(x)) for x in xs]
    intervals = []
    start = None
    for i, f in enumerate(flags):
        if f and start is None:
            start = float(xs[0]) if i == 0 else edge(float(xs[i]), float(xs[i - 1]))
        if start is not None and (not f or i == len(xs) - 1):
            end = float(xs[i]) if f else edge(float(xs[i - 1]), float(xs[i]))
            intervals.append((start, end))
            start = None
    return intervals


# ---- frame alignment (thesis 3.3.4) ------------------------------------------------------------
def _as_rotation(R, name: str) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise input_error(f"{name} is not a finite 3x3 matrix", where=name,
                          fix="pass a rotation matrix")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(R) < 0.0:
        raise input_error(f"{name} is not a rotation (|R^T R - I| = {err:.2e}, "
                          f"det = {np.linalg.det(R):.4f})", where=name,
                          fix="pass an orthonormal matrix with determinant +1")
    return R


def _project_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    M = U @ Vt
    if np.linalg.det(M) < 0.0:
        U[:, -1] *= -1.0
        M = U @ Vt
    return M


def align_world_from_filter(R_WS_fk, R_NS) -> np.ndarray:
    """``R_WN`` [3x3] mapping the filter's earth frame N to W, from the sensor's orientation in
    W by forward kinematics at the alignment pose (``R_WS_fk``) and the filter's estimate there
    (``R_NS``): ``R_WN = R_WS_fk R_NS^T`` (thesis eq. 3.39, ``imu_world_aligned``, with eq. 3.38's
    conjugate). Re-orthonormalised against rounding."""
    R_WS = _as_rotation(R_WS_fk, "R_WS_fk")
    R_NS = _as_rotation(R_NS, "R_NS")
    return _project_rotation(R_WS @ R_NS.T)


def apply_alignment(R_WN, R_NS) -> np.ndarray:
    """Sensor orientation in W from the filter's ``R_NS``: ``R_WS = R_WN R_NS`` [3x3]."""
    return _as_rotation(R_WN, "R_WN") @ _as_rotation(R_NS, "R_NS")


def aligned_normal_W(R_WN, R_NS) -> np.ndarray:
    """Outward surface normal in W when the pad lies flat: ``n_W = (R_WN R_NS)[:, 2]`` (z_S)."""
    return apply_alignment(R_WN, R_NS)[:, 2].copy()


__all__ = [
    "PITCH_DOWN", "P_ES", "P_EF", "IkCandidate", "as_joint_vector",
    "fk_X_WE", "fk_X_WS", "fk_X_WF", "fk_p_WT", "pitch_of", "ik_candidates", "ik_solutions",
    "solve_probe_ik", "reachable_x_intervals", "align_world_from_filter", "apply_alignment",
    "aligned_normal_W",
]
