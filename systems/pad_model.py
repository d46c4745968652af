"""The pad measurement model: what a contact of the 24 mm pad face says about the surface.

Frames: W (``base_link``, x forward, z up), metres. A contact records the pad face's centre c
(forward kinematics, the fused tilt, the compression) and the face's outward normal n; the face
plane is P(x) = c_z + g . (x - c_xy) with slope g = (-n_x/n_z, -n_y/n_z). The face is the
24 x 24 mm square of :mod:`palpate.models.tactile_module`, its edges along the arm's yaw
(the approach keeps y_E horizontal, yaw = atan2(y, x) of the target).

Two regimes (derived in docs/surface.md, "The pad measurement model"):

- *conforming*: the soft layer touches over the whole footprint; with pressure proportional to
  the indentation and no moment about the pivot, P is the least-squares plane of the surface
  over the footprint (a linear functional of the surface: height and slope are footprint
  averages; the Gaussian-footprint GP kernel of :class:`~palpate.systems.gp_surface.GPHyper`);
- *bridging*: the indentation the contact force allows (tens of micrometres for the simulated
  layer) is smaller than the surface's departure from a plane over the footprint, so the face
  rests on the surface's highest points: the surface lies below P over the footprint and
  touches it at a point (convex relief: the touch point, millimetres from c when the tilt
  springs hold the pad back) or along an edge / at several points (concave relief, a rim).

:func:`touch_points` finds where a face plane rests on a given height field (the argmax of
f - P over the footprint) and how far the face floats above it at its centre;
:func:`bridging_flags` marks the contacts whose face does not rest at its centre;
:func:`footprint_normal_error` predicts the normal error of each contact from where its face
rests on an estimate (the contact quality's ``bridged`` test).
:func:`tilt_offset_touch_points` moves a contact to the touch point the tilt springs predict
(the stylus-ball compensation of a CMM, for the pad). What was measured with them on simulated
surveys, and what is not done yet (the regime detection in the survey, calibration), is in
docs/surface.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from palpate.models.tactile_module import PAD_SIZE


@dataclasses.dataclass(frozen=True)
class PadModel:
    """Parameters of the pad measurement model (calibrate with ``palpate calibrate pad``).

    Attributes:
        half_side_m: half the face's edge [m] (the footprint the touch point can lie in).
        lattice: samples per footprint side for the touch-point search.
        gap_threshold_m: a contact bridges when the estimate lies more than this below the face
            at its centre [m].
        offset_threshold_m: ... or when its touch point is farther than this from the centre [m].
        footprint_m: Gaussian footprint std of the conforming regime [m] (the square face's
            edge / sqrt(12) when it conforms fully; 0 for a point contact).
    """

    half_side_m: float = 0.5 * PAD_SIZE[0]
    lattice: int = 13
    gap_threshold_m: float = 1e-4
    offset_threshold_m: float = 2e-3
    footprint_m: float = 0.0


def face_plane_slopes(n_W) -> np.ndarray:
    """Slopes (N, 2) of the face planes with outward normals n_W (N, 3), W."""
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    return -n_W[:, :2] / n_W[:, 2:3]


def footprint_points(p_W, model: PadModel = PadModel()) -> np.ndarray:
    """(N, k*k, 2) xy of a k x k lattice over each contact's square footprint (centre p_W's xy,
    edges along the yaw atan2(y, x)), W [m]. The lattice is in the horizontal projection (the
    face's tilt shortens it by cos(tilt), under 1.5 % below 10 degrees)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    s = np.linspace(-model.half_side_m, model.half_side_m, model.lattice)
    U, V = np.meshgrid(s, s)
    yaw = np.arctan2(p_W[:, 1], p_W[:, 0])
    c, sn = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    u, v = U.ravel()[None, :], V.ravel()[None, :]
    x = p_W[:, 0:1] + c * u - sn * v
    y = p_W[:, 1:2] + sn * u + c * v
    return np.stack([x, y], -1)


def touch_points(p_W, n_W, height, model: PadModel = PadModel()):
    """Where each face plane rests on the surface ``height(x, y)`` (W, metres): the footprint
    point maximising height - P. Returns (q_W (N, 3) on the face planes, gap_centre (N,) =
    P(c) - height(c), excess (N,) = max(height - P) over the footprint)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    g = face_plane_slopes(n_W)
    pts = footprint_points(p_W, model)                         # (N, K, 2)
    z = np.asarray(height(pts[..., 0], pts[..., 1]), float)    # (N, K)
    plane = p_W[:, 2:3] + np.einsum("nk,nmk->nm", g, pts - p_W[:, None, :2])
    d = np.where(np.isfinite(z), z - plane, -np.inf)
    k = np.argmax(d, axis=1)
    rows = np.arange(len(p_W))
    q = np.column_stack([pts[rows, k], plane[rows, k]])
    centre = np.asarray(height(p_W[:, 0], p_W[:, 1]), float)
    return q, p_W[:, 2] - centre, d[rows, k]


def tilt_offset_touch_points(p_W, n_W, arm_m: float) -> np.ndarray:
    """Touch points of a bridging pad held back by its tilt springs (W, metres): a single touch
    point in equilibrium sits where the contact force's moment about the pivot balances the
    springs, F |e| = k_t theta, uphill of the face centre: e = -arm_m (n_x, n_y) with
    arm_m ~ k_t / F (tilt stiffness over contact force; n_xy ~ sin theta). Returns q_W (N, 3)
    on each face plane."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    e = -float(arm_m) * np.asarray(n_W, float).reshape(-1, 3)[:, :2]
    g = face_plane_slopes(n_W)
    return np.column_stack([p_W[:, :2] + e, p_W[:, 2] + np.einsum("nk,nk->n", g, e)])


def footprint_normal_error(p_W, n_W, estimate, model: PadModel = PadModel()):
    """What the footprint model predicts for each contact on the surface ``estimate`` (W,
    metres; a :class:`~palpate.systems.gp_surface.GPSurface` or anything with ``height``,
    ``std`` and ``normal_at``): the face plane, raised until it rests on the estimate, touches
    it over the footprint points within ``model.gap_threshold_m`` (the soft layer's
    indentation) of the highest; the truth a contact's normal is judged by is the surface's
    normal at the centroid of that touch set, so the angle between the estimate's normal there
    and the recorded face normal is the normal error the footprint predicts. Returns
    (error (N,) [rad], lift (N,) = how far the estimate rises above the recorded face plane
    over the footprint [m], std (N,) = the estimate's largest height std over the footprint
    [m]). On a plane and on convex relief the face touches at its centre or where it is
    tangent (error ~0); over concave relief, a rim or relief finer than the face it rests on
    high points away from the centre and the error grows with the relief."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    if len(p_W) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    g = face_plane_slopes(n_W)
    pts = footprint_points(p_W, model)                          # (N, K, 2)
    z = np.asarray(estimate.height(pts[..., 0], pts[..., 1]), float)
    plane = p_W[:, 2:3] + np.einsum("nk,nmk->nm", g, pts - p_W[:, None, :2])
    d = z - plane
    lift = d.max(axis=1)
    touch = d >= lift[:, None] - model.gap_threshold_m
    w = touch / touch.sum(axis=1, keepdims=True)
    c = np.einsum("nk,nkj->nj", w, pts)                         # touch centroids (N, 2)
    n_est = np.asarray(estimate.normal_at(c[:, 0], c[:, 1]), float).reshape(-1, 3)
    err = np.arccos(np.clip(np.einsum("nk,nk->n", n_est, n_W), -1.0, 1.0))
    std = np.asarray(estimate.std(pts[..., 0], pts[..., 1]), float).max(axis=1)
    return err, lift, std


def bridging_flags(p_W, q_W, gap_centre, model: PadModel = PadModel()) -> np.ndarray:
    """True where a contact's face does not rest at its centre: the estimate lies more than
    ``gap_threshold_m`` below the face at the centre, or the touch point q_W is farther than
    ``offset_threshold_m`` from the centre p_W (W, metres)."""
    off = np.linalg.norm(np.asarray(q_W)[:, :2] - np.asarray(p_W)[:, :2], axis=1)
    return (np.asarray(gap_centre) > model.gap_threshold_m) | (off > model.offset_threshold_m)


# ---- the truth of a contact (simulation) ----------------------------------------------------

#: Samples per side of the face lattice the truth is read on (1 mm apart over the 24 mm face).
TRUTH_LATTICE = 25
#: A face point lies "over the surface" when the surface is within this below the face [m]: more
#: than the relief a face bridges between high points (ripples, bumps: 1-3 mm under the face
#: between them), less than a step or an object's side drops away.
OVER_SURFACE_M = 3e-3
#: A share of the face over the surface below this is an ``edge`` contact (part of the face hangs
#: over nothing): a tenth of the footprint, a 2.4 mm strip along one side.
EDGE_OVER_FRACTION = 0.9
#: The pad's true tilt within this of its gimbal's limit: it hangs in its stop [rad].
STOP_MARGIN_RAD = 0.05
#: The soft layer's indentation at the record [m] (PadModel.gap_threshold_m): a face centre
#: floating more than this while the face rests on separate patches is not touching there.
INDENT_M = 1e-4
#: The face centre's gap to the surface below which the face rests at its centre [m] (the 0.3 mm
#: of a good contact).
CENTRE_GAP_M = 0.3e-3

TRUTH_COLUMNS = ("patches", "touch_fraction", "over_fraction", "touch_u_m", "touch_v_m",
                 "centre_gap_m", "tilt_true_rad", "z_surface", "truth")
"""The truth columns of a simulated contacts.csv (:func:`face_truth`, :func:`truth_classes`)."""


def face_truth(p_WF, R_WF, height, *, lattice: int = TRUTH_LATTICE,
               half_side_m: float = 0.5 * PAD_SIZE[0], over_m: float = OVER_SURFACE_M) -> dict:
    """What the pad's face really touched, from the signed distance over the face (W, metres).

    ``p_WF`` (N, 3) and ``R_WF`` (N, 3, 3): the true pose of the face frame F (its z axis out
    of the face, back toward the arm: the contact normal) at the moment each contact was
    recorded; ``height(x, y)``: the true surface (object and table). A lattice of
    ``lattice``^2 points over the square face is dropped vertically onto the surface; the
    vertical gap face - surface, scaled by the face normal's z, is the signed distance (negative:
    the rigid surface is inside the undeformed soft layer, the hydroelastic contact's overlap).

    Returns per contact: ``patches`` (separate connected touching regions, 4-connected),
    ``touch_fraction`` (share of the face touching), ``over_fraction`` (share with the surface
    within ``over_m`` below), ``touch_u_m``/``touch_v_m`` (the touch set's centroid in F's x, y
    from the centre, depth-weighted; NaN without touch), ``centre_gap_m`` (face centre over the
    surface, signed) and ``depth_m`` (deepest overlap)."""
    p_WF = np.asarray(p_WF, float).reshape(-1, 3)
    R_WF = np.asarray(R_WF, float).reshape(-1, 3, 3)
    n = len(p_WF)
    s = np.linspace(-half_side_m, half_side_m, lattice)
    U, V = np.meshgrid(s, s, indexing="ij")
    uv0 = np.stack([U.ravel(), V.ravel(), np.zeros(U.size)], -1)         # (K, 3) in F
    q = p_WF[:, None, :] + np.einsum("nij,kj->nki", R_WF, uv0)           # (N, K, 3) in W
    z = np.asarray(height(q[..., 0], q[..., 1]), float).reshape(n, -1)
    nz = np.abs(R_WF[:, 2, 2])[:, None]
    gap = (q[..., 2] - z) * nz                                          # + face above surface
    gap = np.where(np.isfinite(gap), gap, np.inf)
    touch = gap <= 0.0
    out = {k: np.full(n, np.nan) for k in ("patches", "touch_fraction", "over_fraction",
                                           "touch_u_m", "touch_v_m", "centre_gap_m",
                                           "depth_m")}
    zc = np.asarray(height(p_WF[:, 0], p_WF[:, 1]), float).reshape(-1)
    out["centre_gap_m"] = (p_WF[:, 2] - zc) * nz[:, 0]
    for i in range(n):
        t = touch[i].reshape(lattice, lattice)
        _, count = ndimage.label(t)
        out["patches"][i] = count
        out["touch_fraction"][i] = t.mean()
        out["over_fraction"][i] = float(np.mean(gap[i] <= over_m))
        if count:
            w = -np.minimum(gap[i], 0.0) + 1e-9 * touch[i]
            w = w * touch[i]
            out["touch_u_m"][i] = float(np.sum(w * uv0[:, 0]) / np.sum(w))
            out["touch_v_m"][i] = float(np.sum(w * uv0[:, 1]) / np.sum(w))
            out["depth_m"][i] = float(-gap[i].min())
        else:
            out["depth_m"][i] = 0.0
    return out


def truth_classes(truth: dict, tilt_true_rad, *, tilt_limit_rad: float,
                  edge_over_fraction: float = EDGE_OVER_FRACTION,
                  stop_margin_rad: float = STOP_MARGIN_RAD,
                  centre_gap_m: float = CENTRE_GAP_M) -> np.ndarray:
    """The class each contact truly is, from :func:`face_truth` (N,) strings:

    - ``edge``: part of the face over nothing (``over_fraction`` under ``edge_over_fraction``)
      or the pad hanging on its tilt stop (true tilt within ``stop_margin_rad`` of the limit);
    - ``bridged``: the face rests on high points away from its centre: its centre floats more
      than ``centre_gap_m`` above the surface, or it rests on 2 or more separate patches none of
      which is under its centre (the centre more than ``INDENT_M`` above the surface);
    - ``ok``: one patch under the face around its centre;
    - ``none``: no touch at all (the pad lifted before the record).
    """
    over = np.asarray(truth["over_fraction"], float)
    patches = np.asarray(truth["patches"], float)
    gap = np.asarray(truth["centre_gap_m"], float)
    tilt = np.asarray(tilt_true_rad, float).reshape(-1)
    out = np.full(len(over), "ok", dtype=object)
    out[(gap > centre_gap_m) | ((patches >= 2) & (gap > INDENT_M))] = "bridged"
    out[(over < edge_over_fraction) | (tilt >= tilt_limit_rad - stop_margin_rad)] = "edge"
    out[patches == 0] = "none"
    return out.astype(str)
