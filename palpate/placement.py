"""Laying a user's object on the table where the arm can survey it (frame W, metres, degrees).

``palpate simulate --surface-mesh FILE`` with no placement calls :func:`place_object`: the
object rests on a stable face of its convex hull (or, with ``--mesh-rpy``, in the user's
orientation, lowered onto the table), at the spot (``--place X,Y[,YAW]`` or the best one found)
where the pad, facing down, reaches the largest part of its top; the survey region is the
largest rectangle of that reachable top, the safe height clears the object's highest point and
the start pose is the travel pose above the region's centre. Everything chosen is said as a
scenario snippet (:meth:`Placement.snippet`) that reproduces it exactly.

The facts used are computed, not typed in:

- reach (:func:`reach_radii`): the face centre F pointing down reaches an annulus about joint1's
  axis whose radii depend on the height (analytic IK within the joint limits,
  :func:`palpate.systems.arm_ik.reachable_x_intervals`); a probe needs the whole descent from the
  safe height down to the controller's floor, so the annulus is the intersection over it;
- the arm's and the module mount's collision boxes (models/arm.py, models/tactile_module.py)
  along the planned poses against the object's height field (:func:`arm_hits`): the object
  lies on the table, so a box point under the object's top surface is inside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

from palpate.errors import InputError, input_error
from palpate.systems.rotations import rot_y, rot_z, rotation_between, rpy_matrix

CLEARANCE_M = 0.01
"""Least clearance of the pad face over the object's highest point in transit [m]
(as palpate.preflight.CLEARANCE_M)."""
FLOOR_CLEARANCE_M = 0.003
"""The controller's descent floor above the table [m] (ProbePlanner: table_clearance_m)."""
AUTO_MAX_SLOPE_DEG = 20.0
"""Steepest top-surface slope the default region keeps [deg]: where the 24 mm pad still lands
flat enough to tilt onto it rather than slide off."""
FALLBACK_MAX_SLOPE_DEG = 30.0
"""The slope limit tried next when nothing is gentler (a thin rod's crest; the limit of the
mesh benchmark windows, palpate.models.surfaces.MeshSurface)."""
REACH_MARGIN_M = 0.003
"""Kept inside the computed reach annulus by a default region [m] (servo tracking, rounding)."""
ARM_CLEARANCE_M = 0.003
"""Least gap between an arm or mount box and the object's top in a planned pose [m]."""
GRID_M = 0.002
"""Sample spacing of the placement search [m]."""
MIN_TIP_DEG = 0.5
"""A resting face is kept when the object must tip at least this far to roll off it [deg] (a
cylinder on its side, neutral in rolling, tips a few degrees onto the next strip of its hull)."""
MAX_POSES = 6
"""Stable poses tried (the lowest centres of mass first)."""


def _mm_up(v: float) -> float:
    return math.ceil(round(v * 1e3, 6)) / 1e3


def _mm_down(v: float) -> float:
    return math.floor(round(v * 1e3, 6)) / 1e3


# ---- reach ----
def _joint1_xy() -> tuple[float, float]:
    from palpate.models.arm import P_BASE_JOINT1

    return float(P_BASE_JOINT1[0]), float(P_BASE_JOINT1[1])


@functools.lru_cache(maxsize=512)
def _radii_at(z_mm10: int) -> tuple[float, float] | None:
    """(r_min, r_max) [m] about joint1's axis where the face centre F reaches, pointing down, at
    z = z_mm10 / 1e4 m (IK within the joint limits along +x from joint1: a scan at 5 mm, the
    edges bisected to 0.05 mm), None if nowhere."""
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import ik_candidates

    jx, jy = _joint1_xy()
    z = z_mm10 / 1e4

    def ok(r: float) -> bool:
        return any(c.valid for c in ik_candidates((jx + r, jy, z), p_ET=P_EF))

    rs = np.arange(0.0, 0.45, 0.005)
    flags = [ok(float(r)) for r in rs]
    if not any(flags):
        return None
    i0 = flags.index(True)
    i1 = i0
    while i1 + 1 < len(flags) and flags[i1 + 1]:
        i1 += 1

    def edge(r_in: float, r_out: float) -> float:
        while abs(r_out - r_in) > 5e-5:
            mid = 0.5 * (r_in + r_out)
            r_in, r_out = (mid, r_out) if ok(mid) else (r_in, mid)
        return r_in

    lo = float(rs[i0]) if i0 == 0 else edge(float(rs[i0]), float(rs[i0 - 1]))
    hi = float(rs[i1]) if i1 == len(rs) - 1 else edge(float(rs[i1]), float(rs[i1 + 1]))
    return lo, hi


def reach_radii(z_low: float, z_high: float) -> tuple[float, float] | None:
    """(r_min, r_max) [m]: distances from joint1's axis (in the xy plane of W) where the face
    centre, pointing down, reaches every height from ``z_low`` to ``z_high`` [m in W] (checked
    at both ends and every 5 mm between); None if no distance does."""
    zs = [z_low] + [z for z in np.arange(math.ceil(z_low / 0.005) * 0.005, z_high, 0.005)] + \
        [z_high]
    lo, hi = 0.0, math.inf
    for z in zs:
        r = _radii_at(int(round(float(z) * 1e4)))
        if r is None:
            return None
        lo, hi = max(lo, r[0]), min(hi, r[1])
    return (lo, hi) if hi > lo else None


@functools.lru_cache(maxsize=16)
def max_reach_height(table_z: float = 0.0) -> float:
    """The highest travel height [m in W] from which the face, pointing down, still reaches down
    to the controller's floor somewhere (bisection to 0.1 mm, rounded down to the mm)."""
    floor = table_z + FLOOR_CLEARANCE_M
    lo, hi = floor, floor + 0.45
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        if reach_radii(floor, mid) is not None:
            lo = mid
        else:
            hi = mid
    return _mm_down(lo)


# ---- stable resting poses ----
def _rotation_to_down(n: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector ``n`` to -z."""
    t = np.array([0.0, 0.0, -1.0])
    u = n / np.linalg.norm(n)
    if np.linalg.norm(np.cross(u, t)) < 1e-12:
        return np.eye(3) if float(np.dot(u, t)) > 0 else np.diag([1.0, -1.0, -1.0])
    return rotation_between(n, t)


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """Fixed-axis roll, pitch, yaw [deg] with R = Rz(yaw) Ry(pitch) Rx(roll) (at pitch +-90 deg,
    roll 0)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    if abs(float(R[2, 0])) > 1.0 - 1e-9:
        roll = 0.0
        yaw = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    else:
        roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return tuple(math.degrees(a) + 0.0 for a in (roll, pitch, yaw))


SNAP_DEG = 3.0
"""A resting orientation within this of a right-angle one is taken as that one [deg] (a scan
whose faces are nearly square to its axes reads as --mesh-rpy 90,0,0, not -89.7,0.4,0.2)."""


def _snap(R: np.ndarray) -> np.ndarray:
    """The signed permutation matrix nearest R if within SNAP_DEG of it, else R."""
    P = np.zeros((3, 3))
    for i in range(3):
        j = int(np.argmax(np.abs(R[i])))
        P[i, j] = math.copysign(1.0, R[i, j])
    if abs(np.linalg.det(P) - 1.0) > 1e-9 or len({int(np.argmax(np.abs(r))) for r in R}) < 3:
        return R
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(P.T @ R) - 1.0) / 2.0))))
    return P if angle <= SNAP_DEG else R


def stable_orientations(vertices: np.ndarray, *, max_poses: int = MAX_POSES) -> list[dict]:
    """Resting orientations of a rigid object of uniform density filling its convex hull
    (vertices in its own frame, metres): one per hull face (coplanar triangles merged) whose
    centre of mass projects inside it with at least ``MIN_TIP_DEG`` of tipping margin.
    Each: ``R`` (object to W, the face down, yaw aligning the footprint's principal axes with
    x and y), ``com_height`` [m above the face], ``tip_deg``; lowest centre of mass first, poses
    of equal height and footprint counted once. (trimesh's own compute_stable_poses needs
    networkx; this quasi-static rule is the one it starts from.)"""
    import trimesh
    from scipy.spatial import ConvexHull, QhullError

    hull = trimesh.convex.convex_hull(np.asarray(vertices, float))
    com = np.asarray(hull.center_mass, float)
    HV, HF = np.asarray(hull.vertices, float), np.asarray(hull.faces)
    normals = np.asarray(hull.face_normals, float)
    # Faces (vectorised) under which the centre of mass projects: barycentric test in 3-D.
    a, b, c = HV[HF[:, 0]], HV[HF[:, 1]], HV[HF[:, 2]]
    p = com - np.sum((com - a) * normals, axis=1)[:, None] * normals
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 1e-30, d00 * d11 - d01 * d01, np.inf)
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    under = (bv >= 0) & (bw >= 0) & (bv + bw <= 1)
    groups = [list(f) for f in hull.facets]
    seen = {int(i) for f in groups for i in f}
    groups += [[i] for i in range(len(HF)) if i not in seen]
    out: list[dict] = []
    for g in groups:
        if not np.any(under[g]):
            continue
        n = normals[g[0]]
        R = _rotation_to_down(n)
        pts = HV[np.unique(HF[g])] @ R.T
        c = R @ com
        h = float(c[2] - pts[:, 2].min())
        xy = pts[:, :2]
        try:
            ch = ConvexHull(xy)
        except QhullError:   # a degenerate (sliver) face: not a face to rest on
            continue
        d = -(ch.equations[:, :2] @ c[:2] + ch.equations[:, 2])   # inside distances
        margin = float(d.min())
        if margin <= 0 or h <= 0:
            continue
        tip = math.degrees(math.atan2(margin, h))
        if tip < MIN_TIP_DEG:
            continue
        # Yaw: the footprint's principal axes along x and y of W.
        foot = (HV @ R.T)[:, :2]
        foot = foot - foot.mean(axis=0)
        w, V = np.linalg.eigh(foot.T @ foot)
        a = math.atan2(V[1, 1], V[0, 1])           # the long axis
        c_, s_ = math.cos(-a), math.sin(-a)
        R0 = np.array([[c_, -s_, 0], [s_, c_, 0], [0, 0, 1.0]]) @ R
        R = _snap(R0)
        ext = np.ptp(HV @ R.T, axis=0)
        turn = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))
        out.append({"R": R, "com_height": h, "tip_deg": tip, "extent": ext, "turn": turn,
                    "square": R is not R0})
    # Clusters of (nearly) equal centre-of-mass height and footprint, lowest first; of each,
    # the member least turned from the file's own frame (a scan stored upright stays upright
    # rather than upside down; a can on its side rolls onto a square pose).
    out.sort(key=lambda p: p["com_height"])
    clusters: list[list[dict]] = []
    for p in out:
        for c in clusters:
            u = c[0]
            if p["com_height"] - u["com_height"] < 2e-3 and \
                    np.all(np.abs(np.sort(p["extent"]) - np.sort(u["extent"])) < 3e-3):
                c.append(p)
                break
        else:
            clusters.append([p])
    unique = [min(c, key=lambda p: (not p["square"], p["turn"])) for c in clusters[:max_poses]]
    return unique


# ---- the arm's boxes against the object ----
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
    from palpate.models import arm
    from palpate.models import tactile_module as tm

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
    from palpate.models import arm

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


def arm_hits(surface, q, *, clearance: float = ARM_CLEARANCE_M) -> list[tuple[str, float]]:
    """The arm and mount boxes that come within ``clearance`` of the object's top surface at
    ``q`` (the object lies on the table: a point under its top is inside it), as (box name,
    depth [m] of the deepest point under the top plus clearance), deepest first."""
    frames = link_frames(q)
    hits = []
    for name, frame, P in _arm_boxes():
        T = frames[frame]
        W = P @ T[:3, :3].T + T[:3, 3]
        z = np.asarray(surface.height(W[:, 0], W[:, 1]), float)
        with np.errstate(invalid="ignore"):
            depth = np.where(np.isfinite(z), z + clearance - W[:, 2], -np.inf)
        d = float(np.max(depth))
        if d > 0:
            hits.append((name, d))
    hits.sort(key=lambda h: -h[1])
    return hits


def plan_poses(surface, plan, safe_z: float, q0, *, table_z: float = 0.0,
               move_samples: int = 4) -> list[tuple[str, np.ndarray]]:
    """The poses a survey of ``plan`` passes through (labelled): the start pose, the move from
    it and between probes at the travel height ``safe_z``, each probe's transit point and its
    touch of the object's top (the highest point under the pad) [IK, face down]."""
    from palpate.models.tactile_module import P_EF, PAD_SIZE
    from palpate.systems.arm_ik import solve_probe_ik

    from palpate.errors import UnreachableError
    from palpate.systems.arm_ik import fk_p_WT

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


# ---- the placement ----
@dataclasses.dataclass(frozen=True)
class Placement:
    """What :func:`place_object` chose (W, metres, degrees)."""

    mesh: str
    scale: float
    rpy_deg: tuple[float, float, float]
    xyz: tuple[float, float, float]          # the mesh origin in W (scenario surface.mesh_xyz)
    centre: tuple[float, float]              # the footprint's bounding-box centre in W
    top_z: float                             # the object's highest point [m]
    region: tuple[float, float, float, float]
    safe_height_m: float
    q0: tuple[float, float, float, float]
    how: str                                 # a sentence: how the pose was chosen

    def snippet(self) -> str:
        """A scenario YAML snippet that reproduces this placement exactly."""
        f = ", ".join
        return (f"surface:\n  mesh: {self.mesh}\n  mesh_scale: {self.scale:g}\n"
                f"  mesh_rpy_deg: [{f(f'{v:.2f}' for v in self.rpy_deg)}]\n"
                f"  mesh_xyz: [{f(f'{v:.5f}' for v in self.xyz)}]\n"
                f"survey:\n  region: [{f(f'{v:.3f}' for v in self.region)}]\n"
                f"  safe_height_m: {self.safe_height_m:.3f}\n"
                f"servo:\n  q0: [{f(f'{v:.4f}' for v in self.q0)}]\n")


def _surface(path, rpy, scale, xyz, max_slope=AUTO_MAX_SLOPE_DEG):
    from palpate.models.surfaces.mesh import MeshSurface

    return MeshSurface(path, rpy_deg=rpy, scale=scale, xyz=xyz, window=(0, 0, 1e-3, 1e-3),
                       check_window=False, max_slope_deg=max_slope)


def _lowered_xyz(path, rpy, scale, xy, table_z) -> tuple[float, float, float]:
    """The mesh origin putting the footprint's bounding-box centre at ``xy`` and the lowest
    point on the table (z rounded up to 10 um: never into the table)."""
    s = _surface(path, rpy, scale, (0.0, 0.0, 0.0))
    x0, y0, z0, x1, y1, _ = s.bounds
    ox = round(xy[0] - 0.5 * (x0 + x1), 5)
    oy = round(xy[1] - 0.5 * (y0 + y1), 5)
    oz = math.ceil((table_z - z0) * 1e5) / 1e5
    return ox, oy, oz


@dataclasses.dataclass
class _Candidate:
    rpy: tuple
    xyz: tuple
    region: tuple
    area: float
    top_z: float
    safe_z: float
    surface: object = None


def _pad_on(hit: np.ndarray) -> np.ndarray:
    """Samples (``GRID_M`` apart) where the whole pad face centred there is over the object."""
    from scipy import ndimage

    from palpate.models.tactile_module import PAD_SIZE

    k = int(round(0.5 * PAD_SIZE[0] / GRID_M))
    return ndimage.minimum_filter(hit.astype(np.uint8), size=2 * k + 1, mode="constant",
                                  cval=0).astype(bool)


def _region_on(surface, safe_z, table_z, *, margin=REACH_MARGIN_M):
    """(region, area) of the largest rectangle of the object's gentle top that the face reaches
    from ``safe_z`` down (None, 0 if none), frame W."""
    from palpate.models.surfaces.height_field import largest_rectangle

    radii = reach_radii(table_z + FLOOR_CLEARANCE_M, safe_z)
    if radii is None:
        return None, 0.0
    jx, jy = _joint1_xy()
    x0, y0, _, x1, y1, _ = surface.bounds
    xs = np.arange(x0, x1 + 0.5 * GRID_M, GRID_M)
    ys = np.arange(y0, y1 + 0.5 * GRID_M, GRID_M)
    X, Y = np.meshgrid(xs, ys)
    good, hit, _ = surface._good_samples(X, Y)
    r = np.hypot(X - jx, Y - jy)
    ok = good & _pad_on(hit) & (r >= radii[0] + margin) & (r <= radii[1] - margin)
    if not ok.any():
        return None, 0.0
    r0, c0, r1, c1 = largest_rectangle(ok)
    if r1 < r0:
        return None, 0.0
    m = 0.001
    region = (_mm_up(xs[c0] + m), _mm_up(ys[r0] + m), _mm_down(xs[c1] - m), _mm_down(ys[r1] - m))
    if region[2] - region[0] < 0.002 or region[3] - region[1] < 0.002:
        return None, 0.0
    return region, (region[2] - region[0]) * (region[3] - region[1])


def _search(path, scale, rpy, table_z, place, max_slope=AUTO_MAX_SLOPE_DEG
            ) -> tuple[_Candidate | None, str]:
    """The best spot for the object in orientation ``rpy`` (or at ``place``), its top's
    slopes under ``max_slope`` [deg], with the reason when there is none."""
    base = _surface(path, rpy, scale, (0.0, 0.0, 0.0), max_slope)
    x0, y0, z0, x1, y1, z1 = base.bounds
    height = z1 - z0
    top = table_z + height
    safe_z = _mm_up(top + CLEARANCE_M + 2e-5)     # + the lowering's rounding (10 um up)
    zmax = max_reach_height(table_z)
    if safe_z > zmax:
        return None, (f"its top ({top:.3f} m) needs a travel height of {safe_z:.3f} m, above the "
                      f"highest height ({zmax:.3f} m) from which the pad, facing down, reaches "
                      f"down to the table anywhere")
    radii = reach_radii(table_z + FLOOR_CLEARANCE_M, safe_z)
    jx, jy = _joint1_xy()
    if place is not None:
        xs = [place[0]]
        ys = [place[1]]
    else:
        from palpate.models import arm

        size, xyz, _ = arm.LINK_BOXES["link1"]
        front = xyz[0] + size[0] / 2 + 0.01          # keep the footprint ahead of the base
        half = 0.5 * (x1 - x0)
        lo = max(jx + radii[0] - half, front + half)
        hi = jx + radii[1] + half
        xs = list(np.arange(lo, max(hi, lo) + 1e-9, 0.005))
        ys = [jy]
    best = None
    # Score each spot by the reachable share of the gentle top (fast), then the rectangle.
    gx = np.arange(x0, x1 + 0.5 * GRID_M, GRID_M)
    gy = np.arange(y0, y1 + 0.5 * GRID_M, GRID_M)
    GX, GY = np.meshgrid(gx, gy)
    good, hit, _ = base._good_samples(GX, GY)
    good = good & _pad_on(hit)
    cx0, cy0 = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    scored = []
    for cx in xs:
        for cy in ys:
            r = np.hypot(GX - cx0 + cx - jx, GY - cy0 + cy - jy)
            n = int(np.sum(good & (r >= radii[0] + REACH_MARGIN_M) &
                           (r <= radii[1] - REACH_MARGIN_M)))
            scored.append((n, -abs(cx - (jx + 0.5 * (radii[0] + radii[1]))), cx, cy))
    scored.sort(reverse=True)
    for n, _, cx, cy in scored[:3]:
        if n == 0:
            break
        xyz = _lowered_xyz(path, rpy, scale, (cx, cy), table_z)
        s = _surface(path, rpy, scale, xyz, max_slope)
        region, area = _region_on(s, safe_z, table_z)
        if region is not None and (best is None or area > best.area):
            best = _Candidate(tuple(rpy), xyz, region, area, float(s.bounds[5]), safe_z, s)
    if best is None:
        where = (f"at ({place[0]:.3f}, {place[1]:.3f})" if place is not None else "anywhere")
        return None, (f"no part of its top with slopes under {max_slope:g} deg is "
                      f"within the pad's reach (radius {radii[0]:.3f}..{radii[1]:.3f} m about "
                      f"joint1 at a travel height of {safe_z:.3f} m) {where}")
    return best, ""


def _describe_rpy(rpy) -> str:
    return ",".join(f"{v + 0.0:g}" for v in (round(a, 2) for a in rpy))


def place_object(mesh, *, scale: float = 1.0, rpy_deg=None, place=None, table_z: float = 0.0,
                 lines: int = 3, points: int = 3) -> Placement:
    """Lay the object of ``mesh`` on the table where the arm surveys the largest part of its top
    (see the module doc). ``rpy_deg``: keep that orientation (only lowered onto the table);
    None: try its stable resting faces. ``place``: (x, y) or (x, y, yaw_deg) of the footprint's
    centre in W instead of the best spot (yaw turns the object about the vertical).
    Raises InputError saying why nothing works, with the reachable heights and, for an
    orientation that is too tall, one that is not."""
    from palpate.models.surfaces.mesh import rotation_rpy
    from palpate.systems.arm_ik import solve_probe_ik
    from palpate.models.tactile_module import P_EF
    from palpate.systems.survey_plan import plan_lines

    path = str(Path(mesh))
    yaw = float(place[2]) if place is not None and len(place) > 2 else 0.0
    if rpy_deg is not None:
        R = rot_z(math.radians(yaw)) @ rotation_rpy(rpy_deg)
        orientations = [(rpy_of(R), "in the orientation given (--mesh-rpy), lowered onto the "
                                    "table")]
    else:
        from palpate.models.surfaces.mesh_files import read_mesh_cached

        V, _ = read_mesh_cached(Path(path))
        poses = stable_orientations(scale * V)
        orientations = []
        for k, p in enumerate(poses):
            R = rot_z(math.radians(yaw)) @ p["R"]
            rpy = tuple(round(a, 2) for a in rpy_of(R))
            orientations.append((rpy, f"resting on a stable face (pose {k + 1} of {len(poses)} "
                                      f"by height of the centre of mass, tipping margin "
                                      f"{p['tip_deg']:.0f} deg)"))
    reasons = []
    zmax = max_reach_height(table_z)
    for rpy, how in orientations:
        for slope in (AUTO_MAX_SLOPE_DEG, FALLBACK_MAX_SLOPE_DEG):
            cand, why = _search(path, scale, rpy, table_z, place, slope)
            if cand is not None or "travel height" in why and "above the highest" in why:
                break
        if cand is None:
            reasons.append((rpy, why))
            continue
        plan = plan_lines(cand.region, max(lines, 2), max(points, 2))
        cx, cy = 0.5 * (cand.region[0] + cand.region[2]), 0.5 * (cand.region[1] + cand.region[3])
        q0 = solve_probe_ik((cx, cy, cand.safe_z), p_ET=P_EF)
        hit = first_arm_hit(cand.surface, plan, cand.safe_z, q0, table_z=table_z)
        if hit is not None:
            reasons.append((rpy, f"{hit[1]} would meet it in {hit[0]}"))
            continue
        b = cand.surface.bounds
        return Placement(mesh=path, scale=float(scale), rpy_deg=tuple(rpy), xyz=cand.xyz,
                         centre=(round(0.5 * (b[0] + b[3]), 4) + 0.0,
                                 round(0.5 * (b[1] + b[4]), 4) + 0.0),
                         top_z=cand.top_z, region=cand.region,
                         safe_height_m=round(cand.safe_z - table_z, 3),
                         q0=tuple(round(float(v), 4) for v in q0), how=how)
    detail = " | ".join(f"--mesh-rpy {_describe_rpy(r)}: {w}" for r, w in reasons) or \
        "no stable resting face found"
    fix = (f"the pad, facing down, reaches heights from {table_z + FLOOR_CLEARANCE_M:.3f} to "
           f"{zmax:.3f} m; ")
    kw = dict(scale=scale, table_z=table_z, lines=lines, points=points)
    other = None
    if place is not None:        # the same orientation elsewhere
        try:
            other = place_object(mesh, rpy_deg=rpy_deg, place=None, **kw)
            fix += (f"place it where the arm reaches: --place {other.centre[0]:.3f},"
                    f"{other.centre[1]:.3f} (or no --place: palpate chooses the spot)")
        except InputError:
            other = None
    if other is None and (rpy_deg is not None or place is not None):
        try:
            other = place_object(mesh, rpy_deg=None, place=None, **kw)
            fix += (f"lay it down as palpate would: give --mesh-rpy "
                    f"{_describe_rpy(other.rpy_deg)} instead, with no --place (or no --mesh-rpy "
                    f"at all)")
        except InputError:
            other = None
    if other is None:
        fix += "no resting face of this object fits: scale it down (--mesh-scale) or give a " \
               "smaller object"
    raise input_error(f"the object cannot be surveyed as placed: {detail}",
                      where=f"--surface-mesh {Path(path).name}", fix=fix)


__all__ = ["Placement", "arm_hits", "first_arm_hit", "link_frames", "max_reach_height",
           "place_object", "plan_poses", "reach_radii", "rpy_of", "stable_orientations"]


# ---- the command's default placement ----
def needs_placement(scenario) -> bool:
    """A user mesh with no placement of its own (no surface.mesh_xyz, no surface.centre)."""
    s = scenario.surface
    return bool(s.mesh) and not s.mesh_xyz and not s.centre


def apply_placement(scenario, *, place=None, rpy_given: bool = False,
                    region_given: bool = False, safe_given: bool = False) -> list[str]:
    """Place the scenario's mesh by :func:`place_object` (in place: surface.mesh_xyz and
    mesh_rpy_deg; survey.region, safe_height_m and servo.q0 unless given) and return the lines
    to print: how it was chosen and the scenario snippet that keeps it. Does nothing (returns
    []) when the mesh has a placement of its own and no ``place``."""
    from palpate.diagrams.scenario import ServoConfig, SurveyConfig
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import solve_probe_ik

    s, v = scenario.surface, scenario.survey
    if place is None and not needs_placement(scenario):
        return []
    if place is not None and (s.mesh_xyz or s.centre):
        raise input_error("--place and an explicit placement (--mesh-xyz, surface.mesh_xyz or "
                          "surface.centre) both given", where="--place",
                          fix="give one of them: --place X,Y[,YAW] lays the object on the table "
                              "there, --mesh-xyz puts its origin exactly")
    rpy = tuple(s.mesh_rpy_deg) if rpy_given else None
    p = place_object(s.mesh, scale=s.mesh_scale, rpy_deg=rpy, place=place,
                     table_z=scenario.table.top_z, lines=v.lines, points=v.points)
    s.mesh_rpy_deg = [float(a) for a in p.rpy_deg]
    s.mesh_xyz = [float(a) for a in p.xyz]
    if not region_given and list(v.region) == SurveyConfig().region:
        v.region = [float(a) for a in p.region]
    if not safe_given and v.safe_height_m == SurveyConfig().safe_height_m:
        v.safe_height_m = max(float(p.safe_height_m), 0.0)
    if list(scenario.servo.q0) == ServoConfig().q0:
        x0, y0, x1, y1 = v.region
        q0 = solve_probe_ik((0.5 * (x0 + x1), 0.5 * (y0 + y1),
                             scenario.table.top_z + v.safe_height_m), p_ET=P_EF)
        scenario.servo.q0 = [round(float(a), 4) for a in q0]
    kept = dataclasses.replace(p, region=tuple(v.region), safe_height_m=v.safe_height_m,
                               q0=tuple(scenario.servo.q0))
    cx, cy = (round(float(v), 3) + 0.0 for v in p.centre)
    return [f"placement: {Path(p.mesh).name} {p.how}, its footprint centred at "
            f"({cx:.3f}, {cy:.3f}) m, top at z = {p.top_z:.3f} m; to keep "
            f"this, put in a --scenario file:", kept.snippet().rstrip()]


def suggest_region(surface, table_z: float = 0.0):
    """(region, safe height above the table) [m, W]: the largest reachable gentle rectangle of a
    placed mesh's top, with the travel height that clears it, or None."""
    surface = _surface(surface.path, surface.rpy_deg, surface.scale,
                       tuple(float(v) for v in surface.p_WO))
    z_top = float(surface.bounds[5])
    safe = _mm_up(z_top + CLEARANCE_M)
    if safe > max_reach_height(table_z):
        return None
    region, _ = _region_on(surface, safe, table_z)
    if region is None:
        return None
    return region, round(safe - table_z, 3)
