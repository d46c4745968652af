"""The arm's and the module mount's collision boxes (models/arm.py, models/tactile_module.py)
along planned poses against an object's height field (frame W, metres): the object lies on the
table, so a box point under the object's top surface is inside it."""

from __future__ import annotations

import functools
import math

import numpy as np

from palpate.app.reach import FLOOR_CLEARANCE_M
from palpate.errors import UnreachableError
from palpate.models import arm, tactile_module as tm
from palpate.models.arm import P_BASE_JOINT1
from palpate.models.tactile_module import P_EF, PAD_SIZE, TILT_LIMIT
from palpate.rotations import rot_y, rot_z, rpy_matrix
from palpate.systems.arm_ik import fk_p_WT, solve_probe_ik

ARM_CLEARANCE_M = 0.003
"""Least gap between an arm or mount box and the object's top in a planned pose [m]."""


def _box_points(size, spacing: float = 0.008) -> np.ndarray:
    """Points on the surface of a box of ``size`` centred at the origin, at most ``spacing``
    apart along each edge [m]."""
    axes = [np.linspace(-s / 2, s / 2, max(2, int(math.ceil(s / spacing)) + 1)) for s in size]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    on = np.zeros(len(P), bool)
    for k in range(3):
        on |= np.isclose(np.abs(P[:, k]), size[k] / 2)
    return P[on]


@functools.lru_cache(maxsize=1)
def _arm_boxes() -> tuple:
    """(name, frame, points in that frame) of the arm links', fingers' and module mount's
    collision boxes (models/arm.py, models/tactile_module.py)."""
    out = []
    for name, (size, xyz, rpy) in arm.LINK_BOXES.items():
        P = _box_points(size) @ rpy_matrix(rpy).T + np.asarray(xyz)
        out.append((name, name, P))
    fx = arm.P_LINK5_FINGERS_X + arm.FINGER_SIZE[0] / 2.0
    fy = arm.GRIPPER_HOLD_HALF_WIDTH + arm.FINGER_SIZE[1] / 2.0
    for side, sign in (("left", 1.0), ("right", -1.0)):
        P = _box_points(arm.FINGER_SIZE) + np.array([fx, sign * fy, 0.0])
        out.append((f"gripper_{side}_finger", "link5", P))
    P = _box_points(tm.MOUNT_SIZE) + np.asarray(tm.MOUNT_CENTER_E)
    out.append(("module_mount", "E", P))
    return tuple(out)


def link_frames(q) -> dict[str, np.ndarray]:
    """4x4 poses in W of link1..link5 and E for joint positions ``q`` [rad] (the chain of
    models/arm.py; E agrees with palpate.systems.arm_ik.fk_X_WE)."""
    q1, q2, q3, q4 = (float(v) for v in q)

    def X(R, p):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T

    frames = {"link1": np.eye(4)}
    T = frames["link1"] @ X(rot_z(q1), arm.P_BASE_JOINT1)
    frames["link2"] = T
    T = T @ X(rot_y(q2), arm.P_LINK2_JOINT2)
    frames["link3"] = T
    T = T @ X(rot_y(q3), arm.P_LINK3_JOINT3)
    frames["link4"] = T
    T = T @ X(rot_y(q4), arm.P_LINK4_JOINT4)
    frames["link5"] = T
    frames["E"] = T @ X(np.eye(3), arm.P_LINK5_E)
    return frames


GROUNDED_BOXES = frozenset({"link1", "link2"})
"""Boxes that stand on the table by design (the base and the turntable): never checked against
the table plane, only against the object."""


@functools.lru_cache(maxsize=1)
def _stacked_boxes() -> tuple:
    """The boxes of :func:`_arm_boxes` stacked: (names, frame names, points (n, 3) in their
    frames, the box index of each point)."""
    boxes = _arm_boxes()
    names = tuple(b[0] for b in boxes)
    frames = tuple(b[1] for b in boxes)
    P = np.concatenate([b[2] for b in boxes])
    idx = np.concatenate([np.full(len(b[2]), k) for k, b in enumerate(boxes)])
    return names, frames, P, idx


def arm_hits(surface, q, *, clearance: float = ARM_CLEARANCE_M,
             table_z: float | None = None) -> list[tuple[str, float]]:
    """The arm and mount boxes that come within ``clearance`` of the object's top surface at
    ``q`` (the object lies on the table: a point under its top is inside it) or, with
    ``table_z`` [m, W], of the table plane (every box but :data:`GROUNDED_BOXES`), as (box
    name, depth [m] of the deepest point under the top plus clearance), deepest first.
    ``surface.height(x, y)`` is NaN off the object."""
    names, frame_of, P, idx = _stacked_boxes()
    frames = link_frames(q)
    W = np.empty_like(P)
    for k, frame in enumerate(frame_of):
        T = frames[frame]
        m = idx == k
        W[m] = P[m] @ T[:3, :3].T + T[:3, 3]
    # The object's height under each point and ``clearance`` beside it (a box beside a wall
    # must keep its clearance from the wall too).
    n = len(W)
    d = clearance
    ox = np.array([0.0, d, -d, 0.0, 0.0])
    oy = np.array([0.0, 0.0, 0.0, d, -d])
    z = np.asarray(surface.height((W[:, 0][None, :] + ox[:, None]).ravel(),
                                  (W[:, 1][None, :] + oy[:, None]).ravel()), float)
    z = z.reshape(5, n)
    with np.errstate(invalid="ignore"):
        z = np.where(np.isfinite(z), z, -np.inf).max(axis=0)
        depth = np.where(np.isfinite(z), z + clearance - W[:, 2], -np.inf)
    if table_z is not None:
        grounded = np.isin(idx, [k for k, n in enumerate(names) if n in GROUNDED_BOXES])
        depth = np.where(grounded, depth, np.maximum(depth, table_z + clearance - W[:, 2]))
    worst = np.full(len(names), -np.inf)
    np.maximum.at(worst, idx, depth)
    hits = [(names[k], float(d)) for k, d in enumerate(worst) if d > 0]
    hits.sort(key=lambda h: -h[1])
    return hits


def plan_poses(surface, plan, safe_z: float, q0, *, table_z: float = 0.0,
               move_samples: int = 4) -> list[tuple[str, np.ndarray]]:
    """The poses a survey of ``plan`` passes through (labelled): the start pose, the move from
    it and between probes at the travel height ``safe_z``, each probe's transit point and its
    touch of the object's top (the highest point under the pad) [IK, face down]."""

    half = 0.5 * PAD_SIZE[0]
    poses = [("the start pose servo.q0", np.asarray(q0, float))]
    q = np.asarray(q0, float)
    prev = None
    p_prev = fk_p_WT(q, P_EF)
    for tg in plan:
        above = np.array([tg.x, tg.y, safe_z])
        where = "the move to" if prev is None else "the move from the probe before to"
        for s in np.linspace(0, 1, move_samples + 2)[1:-1]:
            p = (1 - s) * p_prev + s * above
            try:
                q = solve_probe_ik(p, p_ET=P_EF, q_current=q)
            except UnreachableError:      # the reach check names it
                continue
            poses.append((f"{where} probe (line {tg.line}, index {tg.index})", q))
        try:
            q = solve_probe_ik(above, p_ET=P_EF, q_current=q)
            poses.append((f"the transit above probe (line {tg.line}, index {tg.index})", q))
        except UnreachableError:
            pass
        X, Y = np.meshgrid(np.linspace(tg.x - half, tg.x + half, 5),
                           np.linspace(tg.y - half, tg.y + half, 5))
        zt = np.asarray(surface.height(X, Y), float)
        top = float(np.nanmax(zt)) if np.isfinite(zt).any() else table_z
        try:
            qt = solve_probe_ik((tg.x, tg.y, max(top, table_z + FLOOR_CLEARANCE_M)), p_ET=P_EF,
                                q_current=q)
            poses.append((f"the touch of probe (line {tg.line}, index {tg.index})", qt))
        except UnreachableError:
            pass
        p_prev, prev = above, tg
    return poses


def first_arm_hit(surface, plan, safe_z, q0, *, table_z=0.0):
    """(label, box, depth) of the first planned pose where an arm or mount box meets the
    object (see :func:`arm_hits`), or None."""
    for label, q in plan_poses(surface, plan, safe_z, q0, table_z=table_z):
        hits = arm_hits(surface, q)
        if hits:
            return label, hits[0][0], hits[0][1]
    return None


def pad_yaw(x: float, y: float) -> float:
    """The yaw [rad] about z_W of the pad's square face over (x, y) with the end effector
    pointing down: joint1's, atan2(y, x - 0.012) (docs/ARCHITECTURE.md)."""
    return math.atan2(y - P_BASE_JOINT1[1], x - P_BASE_JOINT1[0])


def _footprint(x: float, y: float, half: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` x ``n`` points of the square of half side ``half`` about (x, y), turned by the
    pad's yaw there (:func:`pad_yaw`) [m, W]."""
    u = np.linspace(-half, half, n)
    U, V = np.meshgrid(u, u)
    c, s = math.cos(pad_yaw(x, y)), math.sin(pad_yaw(x, y))
    return x + c * U - s * V, y + s * U + c * V


def touch_heights(surface, x: float, y: float, *, table_z: float = 0.0, n: int = 7
                  ) -> tuple[float, float]:
    """(lowest, highest) height [m, W] of the object or the table under the footprint of the
    pad face centred at (x, y), facing down (``n`` x ``n`` samples of its square face, turned
    with the arm's yaw; NaN off the object is the table)."""
    X, Y = _footprint(x, y, 0.5 * PAD_SIZE[0], n)
    z = np.asarray(surface.height(X, Y), float)
    z = np.where(np.isfinite(z), np.maximum(z, table_z), table_z)
    return float(np.min(z)), float(np.max(z))


CENTRE_SUPPORT_M = 0.003
"""Half side of the square about the face centre whose highest point the pad comes to rest on
(the pad's rubber and the servos' tracking round a sharper edge off; checked in the simulator on
a scanned box's rounded edge: clean 3 mm past it, the mount on the box 10 mm past it) [m]."""


def lowest_face_height(surface, x: float, y: float, *, table_z: float = 0.0) -> float:
    """The lowest the face centre F of a pad centred at (x, y), facing down, can go before it
    is stopped [m, W]. The pad first meets the highest point under its footprint and tilts
    about it as the arm goes on down, up to the module's tilt limit (``TILT_LIMIT``: F then
    lies the half diagonal times its sine below that point): with the object under its centre
    (:data:`CENTRE_SUPPORT_M`) it comes to rest on it, no lower; with its centre beyond an
    edge it may slip off the edge, down to the lowest surface under the footprint (a pad
    beside a wall goes down to the table)."""
    lo, hi = touch_heights(surface, x, y, table_z=table_z)
    half_diagonal = 0.5 * math.hypot(PAD_SIZE[0], PAD_SIZE[1])
    tipped = hi - half_diagonal * math.sin(TILT_LIMIT)
    X, Y = _footprint(x, y, CENTRE_SUPPORT_M, 3)
    zc = np.asarray(surface.height(X, Y), float)
    if np.isfinite(zc).any() and float(np.nanmax(zc)) > table_z:
        return max(float(np.nanmax(zc)), table_z, tipped)
    return lo


def probe_poses(surface, tg, p_from, q_from, safe_z: float, *, table_z: float = 0.0,
                press_m: float = 0.002, spacing_m: float = 0.01
                ) -> tuple[list[tuple[str, np.ndarray]], np.ndarray, np.ndarray]:
    """The poses one probe ``tg`` passes through, from the face centre F at ``p_from`` (W) with
    joints ``q_from`` [rad]: up to the travel height ``safe_z`` (the lift), across to above the
    probe (the hop), straight down to the lowest the face can go there
    (:func:`lowest_face_height`; the descent) and ``press_m`` further (the press: the pad compressed
    and the controller's stop), sampled every ``spacing_m`` [m] (IK, face down, seeded from the
    pose before).  Returns (labelled poses, F above the probe at the travel height, its joints
    there); raises UnreachableError when a point is out of reach."""
    name = f"probe (line {tg.line}, index {tg.index})"
    p_from = np.asarray(p_from, float)
    above = np.array([tg.x, tg.y, safe_z])
    top = lowest_face_height(surface, tg.x, tg.y, table_z=table_z)
    bottom = np.array([tg.x, tg.y, top - press_m])
    up = np.array([p_from[0], p_from[1], max(safe_z, p_from[2])])
    legs = ((f"the lift before {name}", p_from, up), (f"the hop to {name}", up, above),
            (f"the descent of {name}", above, bottom + [0, 0, press_m]),
            (f"the press of {name}", bottom + [0, 0, press_m], bottom))
    poses, q = [], np.asarray(q_from, float)
    q_above = None
    for label, a, b in legs:
        n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / spacing_m)))
        for k in range(1, n + 1):
            q = solve_probe_ik(a + (b - a) * (k / n), p_ET=P_EF, q_current=q)
            poses.append((label, q))
        if label.startswith("the hop"):
            q_above = q
    if q_above is None:
        q_above = q
    return poses, above, q_above


TOUCH_CLEARANCE_M = 0.001
"""Least gap between an arm or mount box and the object or the table on a probe's descent and
press [m]: the pad is at the surface there, so the gap is the geometry's own (the lowest
point of the descent is already the worst case, :func:`lowest_face_height`)."""


def probe_hit(surface, tg, p_from, q_from, safe_z: float, *, table_z: float = 0.0,
              press_m: float = 0.002, clearance: float = ARM_CLEARANCE_M,
              touch_clearance: float = TOUCH_CLEARANCE_M):
    """(label, box, depth [m]) of the first pose of probe ``tg``'s moves (:func:`probe_poses`)
    where an arm, finger or mount box comes within ``clearance`` (on the lift and the hop) or
    ``touch_clearance`` (on the descent and the press) of the object or the table, or None;
    with F above the probe at the travel height and its joints there (the next probe's
    start).  Raises UnreachableError as :func:`probe_poses`."""
    poses, above, q_above = probe_poses(surface, tg, p_from, q_from, safe_z, table_z=table_z,
                                        press_m=press_m)
    for label, q in poses:
        c = touch_clearance if label.startswith(("the descent", "the press")) else clearance
        hits = arm_hits(surface, q, clearance=c, table_z=table_z)
        if hits:
            return (label, hits[0][0], hits[0][1]), above, q_above
    return None, above, q_above


class OnObject:
    """A height field that is NaN off the object: an analytic truth surface exists over its own
    region only (``contains``); a mesh surface is NaN off its footprint already (frame W,
    metres)."""

    def __init__(self, surface):
        self._s = surface

    def height(self, x, y):
        # Off its region an analytic surface's formula may divide by zero (a sphere cap's
        # edge): those heights are replaced by NaN, so their warnings mean nothing.
        with np.errstate(all="ignore"):
            z = np.asarray(self._s.height(x, y), float)
        if hasattr(self._s, "bounds") or not hasattr(self._s, "contains"):
            return z
        return np.where(self._s.contains(x, y), z, np.nan)


class BoxTop:
    """Deploy's stand-in for the mesh: the object is a block over ``region`` (x0, y0, x1, y1)
    grown by ``margin_m`` whose top is at ``top_z`` (the scout's highest touch) [m, W], the
    table elsewhere (NaN)."""

    def __init__(self, region, top_z: float, margin_m: float = 0.0):
        x0, y0, x1, y1 = (float(v) for v in region)
        self.box = (x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m)
        self.top_z = float(top_z)

    def height(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        a, b, c, d = self.box
        inside = (x >= a) & (x <= c) & (y >= b) & (y <= d)
        return np.where(inside, self.top_z, np.nan)


class TableOnly:
    """Deploy's stand-in before scouting: the object's extent and height unknown, only the
    table is checked (``unknown_object``: no probe is judged to land on the table)."""

    unknown_object = True

    def height(self, x, y):
        return np.full(np.broadcast(np.asarray(x, float), np.asarray(y, float)).shape, np.nan)
