"""An object's stable resting poses on the table: the faces of its convex hull it rests on
without tipping, as rotations of the mesh (frame W; roll-pitch-yaw in degrees)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from palpate.errors import input_error
from palpate.rotations import rotation_between

MIN_TIP_DEG = 0.5
"""A resting face is kept when the object must tip at least this far to roll off it [deg] (a
cylinder on its side, neutral in rolling, tips a few degrees onto the next strip of its hull)."""
MAX_POSES = 6
"""Stable poses tried (the lowest centres of mass first)."""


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


def stable_orientations(vertices: np.ndarray, *, max_poses: int = MAX_POSES,
                        where: str = "the mesh") -> list[dict]:
    """Resting orientations of a rigid object of uniform density filling its convex hull
    (vertices in its own frame, metres): one per hull face (coplanar triangles merged) whose
    centre of mass projects inside it with at least ``MIN_TIP_DEG`` of tipping margin.
    Each: ``R`` (object to W, the face down, yaw aligning the footprint's principal axes with
    x and y), ``com_height`` [m above the face], ``tip_deg``; lowest centre of mass first, poses
    of equal height and footprint counted once. (trimesh's own compute_stable_poses needs
    networkx; this quasi-static rule is the one it starts from.)"""

    # Optional weight: trimesh (with networkx, ~0.4 s CPU to import) only for a mesh.
    import trimesh

    V = np.asarray(vertices, float)
    fix = ("give --mesh-rpy R,P,Y to place it as it is, or a mesh that encloses a volume "
           "(a closed object)")
    if len(V) < 4 or not np.isfinite(V).all():
        raise input_error(f"the mesh has {len(V)} usable vertices: no volume to rest on",
                          where=where, fix=fix)
    centred = V - V.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 0 or sv[-1] <= 1e-9 * sv[0]:
        what = ("all its vertices are one point" if sv[0] <= 0 else
                "all its vertices lie on one line" if sv[1] <= 1e-9 * sv[0] else
                "all its vertices lie in one plane (a flat sheet)")
        raise input_error(f"{what}: it has no volume, so no face to rest it on", where=where,
                          fix=fix)
    try:
        hull = trimesh.convex.convex_hull(V)
    except QhullError as error:  # nearly degenerate beyond the rank test
        raise input_error(f"its convex hull cannot be made ({str(error).splitlines()[0]})",
                          where=where, fix=fix) from None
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


SUPPORT_TOL_M = 0.0005
"""Vertices within this of the lowest one are what the object stands on as stored [m] (a
scan's flat bottom is flat to about this)."""


def centre_of_mass(vertices: np.ndarray, faces=None) -> np.ndarray:
    """The object's centre of mass in its own frame [m]: of the solid a closed mesh bounds
    (uniform density), of the surface itself for an open mesh (a thin shell of uniform
    thickness: a scanned bowl's wall), of the convex hull when there are no faces."""
    # Optional weight: trimesh (with networkx, ~0.4 s CPU to import) only for a mesh.
    import trimesh

    V = np.asarray(vertices, float)
    if faces is not None and len(faces):
        mesh = trimesh.Trimesh(V, np.asarray(faces), process=False)
        if mesh.is_watertight and abs(float(mesh.volume)) > 1e-12:
            return np.asarray(mesh.center_mass, float)
        area = np.asarray(mesh.area_faces, float)
        if area.sum() > 0:
            return (np.asarray(mesh.triangles_center, float) * area[:, None]).sum(0) / area.sum()
    return np.asarray(trimesh.convex.convex_hull(V).center_mass, float)


def own_pose(vertices: np.ndarray, faces=None) -> tuple[dict | None, str]:
    """The object as stored (frame W up = its own +z), if that is a stable resting pose on the
    table: (pose, "") with the pose as :func:`stable_orientations` gives them (``R`` identity,
    ``own`` True), else (None, the reason in words). Stable: it stands on three or more points
    (the vertices within SUPPORT_TOL_M of its lowest) whose convex hull holds the centre of
    mass (:func:`centre_of_mass`) with at least MIN_TIP_DEG of tipping margin."""
    V = np.asarray(vertices, float)
    z0 = float(V[:, 2].min())
    feet = V[V[:, 2] <= z0 + SUPPORT_TOL_M][:, :2]
    com = centre_of_mass(V, faces)
    h = float(com[2] - z0)
    try:
        hull = ConvexHull(feet)
    except (QhullError, ValueError):
        return None, ("as stored it stands on a point or an edge (nothing flat under it), so "
                      "it would roll or tip over")
    margin = float((-(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2])).min())
    if margin <= 0 or h <= 0:
        return None, ("as stored its centre of mass is outside what it stands on, so it would "
                      "tip over")
    tip = math.degrees(math.atan2(margin, h))
    if tip < MIN_TIP_DEG:
        return None, f"as stored it would tip over at {tip:.1f} deg"
    return {"R": np.eye(3), "com_height": h, "tip_deg": tip, "extent": np.ptp(V, axis=0),
            "turn": 0.0, "square": True, "own": True}, ""


def resting_poses(vertices: np.ndarray, faces=None, *, max_poses: int = MAX_POSES,
                  where: str = "the mesh") -> tuple[list[dict], str]:
    """The poses to try, in order, and why the stored one is not among them ("" when it is):
    the object as stored first when it is stable there (:func:`own_pose`: a bowl given upright
    stays upright, a can given standing stands), then :func:`stable_orientations` (the stored
    pose not repeated). Each pose has ``how``, a phrase saying how it rests."""
    # The stable faces first: a mesh with no volume is refused there with a sentence.
    others = stable_orientations(vertices, max_poses=max_poses, where=where)
    own, why = own_pose(vertices, faces)
    out = []
    if own is not None:
        own["how"] = (f"as stored (its own pose is a stable resting pose, tipping margin "
                      f"{own['tip_deg']:.0f} deg)")
        out.append(own)
        # The same face down (turned about the vertical only) is the stored pose again.
        others = [p for p in others if float(p["R"][2, 2]) < math.cos(math.radians(1.0))]
    for k, p in enumerate(others):
        p["how"] = (f"resting on a stable face (pose {k + 1} of {len(others)} by height of the "
                    f"centre of mass, tipping margin {p['tip_deg']:.0f} deg)")
        out.append(p)
    return out, why
