"""How good each contact is: a quality class from what the hardware measures too (issue 25).

Frames: W (``base_link``, x forward, z up), metres, radians. Pure numpy, no Drake.

Classes (:data:`QUALITIES`), worst first when several apply:

- ``tainted``: recorded during or after a safety event of its probe (a motion-monitor
  condition, a force-limit abort; :mod:`palpate.systems.motion_monitor`): never used;
- ``edge``: the pad's footprint is partly off an edge or on a rim: a pad tilt within
  ``tilt_margin_rad`` of its gimbal's limit (:data:`palpate.models.tactile_module.TILT_LIMIT`,
  the pad hangs in its stop instead of lying on the surface), a dwell that ended on its timeout
  (the pad was still moving during the press), a footprint overlapping that of a probe that
  found nothing (:func:`footprint_distance`: part of the face lies over no surface), or a
  strongly tilted contact beside such a probe (the surface drops away next to it);
- ``bridged``: the face rests on high points instead of lying on the surface, judged against
  the normal-aware GP of the contacts that are neither tainted nor edge: its face plane
  disagrees with what the other contacts predict there (leave-one-out residual,
  :func:`palpate.systems.gp_surface.loo_residuals`: slope beyond ``slope_residual_deg``, 5 sigma
  of the module's 0.6 deg tilt noise, or height beyond ``height_residual_m``), or the footprint
  model (:func:`palpate.systems.pad_model.footprint_normal_error`) predicts, from where the
  24 mm face would rest on that estimate, a normal error beyond ``predicted_error_deg`` (the
  5 deg that makes a contact bad) with the estimate rising above the face by more than
  ``lift_sigmas`` (2) times its own std over the footprint (the relief it rests on is
  resolved, not noise of the estimate);
- ``ok``: none of these.

The thresholds come from the pad's geometry and noise (above), not from a fit; they were looked at
on the tuning set of ``bench/bench_quality.py`` (seed 1, the box edge, the can's far rim) and
checked on its held-out set (other seeds, surfaces and placements) against the simulator's truth
(docs/surface.md, "Contact quality").

:func:`quality_noise` turns the classes into the estimator's extra per-contact variances (edge:
heights loose and slopes dropped; bridged: the footprint model's spread; tainted: excluded), and
:func:`support_mask` / :func:`honest_std` say where the estimate is measured and how wrong it may
be there (docs/surface.md, "Honest uncertainty").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial import cKDTree

from palpate.checks import check_positive
from palpate.errors import input_error
from palpate.models.tactile_module import PAD_SIZE, TILT_LIMIT
from palpate.systems.gp_local import fit_surface_gp
from palpate.systems.gp_surface import loo_residuals
from palpate.systems.pad_model import PadModel, footprint_normal_error

QUALITIES = ("ok", "edge", "bridged", "tainted")
"""The quality classes, best first."""

#: Miss kinds that mean "the surface is not there" next to a contact (the others are reach,
#: force or contact-loss events, not geometry).
DROP_MISS_KINDS = ("no_contact", "blocked")


def check_quality(value: str, where: str) -> str:
    """``value`` if it is one of :data:`QUALITIES`, else an input error naming it."""
    v = str(value).strip().lower()
    if v not in QUALITIES:
        raise input_error(f"quality is {value!r}", where=where,
                          fix=f"use one of {', '.join(QUALITIES)} (or leave the column out: ok)")
    return v


@dataclasses.dataclass(frozen=True)
class QualityConfig:
    """Thresholds of :func:`classify_contacts` (radians, metres, degrees)."""

    # Pad tilt (about either gimbal axis) within this of TILT_LIMIT: the pad is in its stop.
    tilt_margin_rad: float = 0.1
    # A contact tilted more than this beside a drop (a miss within drop_radius_factor x the
    # grid spacing) sits on the edge.
    drop_tilt_rad: float = 0.35
    drop_radius_factor: float = 1.5
    # Leave-one-out residuals against the other contacts' GP: slope [deg], height [m]. 3 deg
    # is 5 sigma of the module's tilt noise (0.6 deg, the GP's prior sigma_n); 2 mm half the
    # pad's compression travel (COMPRESSION_UPPER, 4 mm).
    slope_residual_deg: float = 3.0
    height_residual_m: float = 2e-3
    # The footprint model on the other contacts' estimate (pad_model.footprint_normal_error):
    # a predicted normal error beyond the 5 deg that makes a contact bad, with the estimate
    # rising above the recorded face by more than lift_sigmas x its own std over the footprint
    # (2: the relief the face would rest on is resolved at 2 sigma, not noise of the estimate).
    predicted_error_deg: float = 5.0
    lift_sigmas: float = 2.0
    # The footprint model's touch set: the footprint points within this of the estimate's
    # highest above the face (pad_model.PadModel.gap_threshold_m). The recorded face's height
    # is known to about 0.18 mm RMS (the tilted plane's 5x5 survey RMSE against exact
    # contacts' ~0), so points within 0.3 mm (1.7 sigma) are all where the face may rest; the
    # model's 0.1 mm (the layer's indentation alone) predicted 6-16 deg on the convex peak
    # where the simulator's truth gives 0.7-3.9 deg.
    touch_tolerance_m: float = 0.3e-3
    # With the press's evidence (PressEvidence, the pad's own survey): a face lying on the
    # surface reaches its target pressure after press_depth_m of travel untilted and more when
    # tilted (pressing straight down on a slope also turns the pad on its tilt springs):
    # expected depth d(theta) = press_depth_m + press_tilt_gain_m_per_deg2 theta^2 [deg]
    # (fitted to the good contacts of the generated families: 0.56 mm median at 0-3 deg, 1.3
    # mm at 6-10, 2.6-4.4 mm at 10-25). A press more than press_soft_ratio times d(theta) is
    # soft: less of the soft layer is loaded (ridges, high points, half over an edge). The
    # ratio and gain were chosen on the families (bench/bench_quality.py) with the default
    # survey's tilted peak as a check a flat 0.9 mm threshold fails (it flags 24 of its 25).
    press_depth_m: float = 0.55e-3
    press_tilt_gain_m_per_deg2: float = 0.006e-3
    press_soft_ratio: float = 1.45
    # A flagged contact with a neighbour this far below its face plane is on an edge (the
    # surface drops away beside it) rather than bridging high points [m].
    drop_edge_m: float = 2e-3

    def __post_init__(self):
        check_positive(self, where="contact quality config")


def pad_tilts(p_W, n_W) -> np.ndarray:
    """Tilt of the pad about its two gimbal axes [rad], (N, 2), from the contact normals n_W
    (W): the face untilted points up (+z_W) with its axes along the probe's yaw
    atan2(y, x) and across it (the approach keeps y_E horizontal)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    yaw = np.arctan2(p_W[:, 1], p_W[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    along = c * n_W[:, 0] + s * n_W[:, 1]
    across = -s * n_W[:, 0] + c * n_W[:, 1]
    return np.column_stack([np.arctan2(along, n_W[:, 2]), np.arctan2(across, n_W[:, 2])])


def grid_spacing(xy) -> float:
    """Median nearest-neighbour distance of the points xy (N, 2) [m] (0 for fewer than 2)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0

    d, _ = cKDTree(xy).query(xy, k=2)
    return float(np.median(d[:, 1]))


def footprint_distance(p_W, drop_xy) -> np.ndarray:
    """Per contact (p_W (N, 3), W [m]) the distance [m] to the nearest probe that found no
    surface (drop_xy (M, 2)) along the pad's own axes, the larger of the along-yaw and across
    offsets (inf without drops). The two square footprints (side PAD_SIZE, edges along the yaw
    atan2(y, x)) overlap when it is under the side: the probe at the drop found nothing under
    its whole face, so part of the contact's face lies over no surface."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    drops = np.asarray(drop_xy, float).reshape(-1, 2)
    if not len(drops) or not len(p_W):
        return np.full(len(p_W), np.inf)
    yaw = np.arctan2(p_W[:, 1], p_W[:, 0])[:, None]
    d = drops[None, :, :] - p_W[:, None, :2]                    # (N, M, 2)
    along = np.abs(np.cos(yaw) * d[..., 0] + np.sin(yaw) * d[..., 1])
    across = np.abs(-np.sin(yaw) * d[..., 0] + np.cos(yaw) * d[..., 1])
    return np.maximum(along, across).min(axis=1)


@dataclasses.dataclass(frozen=True)
class PressEvidence:
    """What the press and the settle of each probe measured (N,) arrays, frames W and S:

    - ``depth_m``: how far the end effector travelled down from the contact's detection to the
      end of the press (the pressure reaching its target) [m]: a face fully supported by the
      surface reaches it within about 0.55 mm of travel; a face on two ridges or half over an
      edge has less of its soft layer loaded and travels farther;
    - ``stiffness_kPa_per_m``: the pressure rise over that travel [kPa/m];
    - ``rocking_rad_s``: RMS of the gyroscope's deviation from its mean over the last
      ``ROCK_WINDOW_S`` of the dwell [rad/s] (a face balanced on a high point rocks).
    NaN where a probe's streams do not cover it."""

    depth_m: np.ndarray
    stiffness_kPa_per_m: np.ndarray
    rocking_rad_s: np.ndarray


#: The window at the end of the dwell the rocking is measured over [s].
ROCK_WINDOW_S = 0.3


def press_evidence(probes, *, t_z, z_E, t_p, p_kPa, t_phase, phase, press_code: int,
                   t_w=None, w_S=None) -> PressEvidence:
    """:class:`PressEvidence` of each probe ``(t_contact, t_record)`` [s] from the streams:
    the end effector's height z_E(t) in W [m] (``t_z``, ``z_E``), the barometer (``t_p``,
    ``p_kPa``), the controller's phase code (``t_phase``, ``phase``; the press is
    ``press_code``) and the gyroscope w_S (``t_w`` (M,), ``w_S`` (M, 3)) [rad/s]."""
    t_z, z_E = np.asarray(t_z, float), np.asarray(z_E, float).reshape(-1)
    t_p, p_kPa = np.asarray(t_p, float), np.asarray(p_kPa, float).reshape(-1)
    t_phase, phase = np.asarray(t_phase, float), np.asarray(phase, float).reshape(-1)
    n = len(probes)
    depth, stiff, rock = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for i, (t0, t1) in enumerate(probes):
        if not (np.isfinite(t0) and np.isfinite(t1)) or len(t_z) < 2 or len(t_phase) < 1:
            continue
        m = (t_phase >= t0) & (t_phase <= t1)
        pressing = m & (np.round(phase) == press_code)
        t_end = float(t_phase[pressing].max()) if pressing.any() else t0
        depth[i] = float(np.interp(t0, t_z, z_E) - np.interp(t_end, t_z, z_E))
        if len(t_p) >= 2:
            rise = float(np.interp(t_end, t_p, p_kPa) - np.interp(t0, t_p, p_kPa))
            stiff[i] = rise / depth[i] if depth[i] > 1e-5 else np.nan
        if t_w is not None and len(t_w):
            w = np.asarray(w_S, float).reshape(-1, 3)[(np.asarray(t_w) >= t1 - ROCK_WINDOW_S)
                                                      & (np.asarray(t_w) <= t1)]
            if len(w) >= 3:
                rock[i] = float(np.sqrt(np.mean(np.sum((w - w.mean(axis=0)) ** 2, axis=1))))
    return PressEvidence(depth, stiff, rock)


def neighbour_drop(p_W, n_W, radius_m: float) -> np.ndarray:
    """Per contact the largest height [m] by which a neighbour within ``radius_m`` lies below
    the contact's own face plane extended to it (W): large where the surface drops away beside
    the face (a box's edge, a step's top), ~0 on smooth relief the face follows."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    g = -np.asarray(n_W, float).reshape(-1, 3)[:, :2] / np.asarray(n_W, float)[:, 2:3]
    out = np.zeros(len(p_W))
    for i in range(len(p_W)):
        d = p_W[:, :2] - p_W[i, :2]
        near = (np.hypot(d[:, 0], d[:, 1]) <= radius_m) & (np.arange(len(p_W)) != i)
        if near.any():
            below = p_W[i, 2] + d[near] @ g[i] - p_W[near, 2]
            out[i] = float(max(0.0, below.max()))
    return out


def classify_contacts(p_W, n_W, *, tainted=None, settled=None, drop_xy=None, press=None,
                      config: QualityConfig = QualityConfig()) -> tuple[np.ndarray, list[str]]:
    """The quality class of every contact (p_W (N, 3) [m], n_W (N, 3) outward unit normals, W)
    and one sentence per contact saying why (empty for ``ok``).

    ``tainted`` (N,) bool: a safety event during the contact's probe; ``settled`` (N,) bool:
    the dwell settled before its timeout; ``drop_xy`` (M, 2): where probes found no surface
    (misses of :data:`DROP_MISS_KINDS`), W [m]; ``press``: the :class:`PressEvidence` of the
    probes (the pad's own survey: its streams). With ``press`` the press decides (see
    :func:`_press_classes`); without it (contacts from a file) the neighbours' estimate does."""
    if press is not None:
        return _press_classes(p_W, n_W, press, tainted=tainted, settled=settled,
                              drop_xy=drop_xy, config=config)
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    n = len(p_W)
    c = config
    q = np.array(["ok"] * n, dtype=object)
    why = [""] * n
    tainted = np.zeros(n, bool) if tainted is None else np.asarray(tainted, bool).reshape(n)
    settled = np.ones(n, bool) if settled is None else np.asarray(settled, bool).reshape(n)
    tilt = np.abs(pad_tilts(p_W, n_W)).max(axis=1) if n else np.zeros(0)
    spacing = grid_spacing(p_W[:, :2])
    drops = np.zeros((0, 2)) if drop_xy is None else np.asarray(drop_xy, float).reshape(-1, 2)
    overlap = footprint_distance(p_W, drops)
    for i in range(n):
        near_drop = (len(drops) and spacing > 0 and float(np.min(np.hypot(
            *(drops - p_W[i, :2]).T))) <= c.drop_radius_factor * spacing)
        if tainted[i]:
            q[i], why[i] = "tainted", "recorded during or after a safety event of its probe"
        elif tilt[i] >= TILT_LIMIT - c.tilt_margin_rad:
            q[i], why[i] = "edge", (f"pad tilt {math.degrees(tilt[i]):.0f} deg at its limit "
                                    f"({math.degrees(TILT_LIMIT):.0f} deg): on an edge or rim")
        elif not settled[i]:
            q[i], why[i] = "edge", "the pad was still moving when the dwell timed out"
        elif overlap[i] < PAD_SIZE[0]:
            q[i], why[i] = "edge", (f"its footprint overlaps that of a probe that found no "
                                    f"surface ({1e3 * overlap[i]:.0f} mm apart, the pad is "
                                    f"{1e3 * PAD_SIZE[0]:.0f} mm): partly off an edge")
        elif near_drop and tilt[i] >= c.drop_tilt_rad:
            q[i], why[i] = "edge", (f"pad tilt {math.degrees(tilt[i]):.0f} deg beside a probe "
                                    "that found no surface: on an edge")
    # Bridged among the rest, against the estimate of the contacts that are neither tainted nor
    # on an edge (a rim's normal is not the surface's).
    good = q == "ok"
    if good.sum() >= 4:
        rz, ang, pred, lift, sd = _evidence(p_W[good], n_W[good], c.touch_tolerance_m)
        for k, i in enumerate(np.flatnonzero(good)):
            if ang[k] > c.slope_residual_deg or abs(rz[k]) > c.height_residual_m:
                q[i] = "bridged"
                why[i] = (f"its face plane disagrees with the other contacts' estimate (slope "
                          f"{ang[k]:.1f} deg, height {1e3 * rz[k]:+.2f} mm off): the face rests "
                          "on high points")
            elif pred[k] > c.predicted_error_deg and lift[k] > c.lift_sigmas * sd[k]:
                q[i] = "bridged"
                why[i] = (f"the estimate rises {1e3 * lift[k]:.2f} mm above its face over the "
                          f"footprint: the face rests on high points, predicted normal error "
                          f"{pred[k]:.0f} deg")
    return q.astype(str), why


def _press_classes(p_W, n_W, press: PressEvidence, *, tainted, settled, drop_xy,
                   config: QualityConfig) -> tuple[np.ndarray, list[str]]:
    """The classes from what the hardware measured of each probe (W, metres):

    - ``tainted``: a safety event of the probe;
    - ``edge``: the pad at its tilt stop, the dwell ended on its timeout, the footprint overlaps a
      probe that found no surface, or a soft press (below) beside a neighbour lying more than
      ``drop_edge_m`` under the face plane (the surface drops away);
    - ``bridged``: a soft press: the face travelled more than ``press_soft_ratio`` times the
      depth a supported face needs at its tilt to its target pressure (part of its soft layer
      unloaded: it rests on high points);
    - ``ok``: a stiff press of an untilted, settled face."""
    c = config
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    n = len(p_W)
    tainted = np.zeros(n, bool) if tainted is None else np.asarray(tainted, bool).reshape(n)
    settled = np.ones(n, bool) if settled is None else np.asarray(settled, bool).reshape(n)
    tilt = np.abs(pad_tilts(p_W, n_W)).max(axis=1) if n else np.zeros(0)
    drops = np.zeros((0, 2)) if drop_xy is None else np.asarray(drop_xy, float).reshape(-1, 2)
    overlap = footprint_distance(p_W, drops)
    depth = np.asarray(press.depth_m, float).reshape(n)
    expected = c.press_depth_m + c.press_tilt_gain_m_per_deg2 * np.degrees(tilt) ** 2
    # Neighbours within 1.5 grid spacings, and never beyond 1.5 pad sides: farther, a face
    # plane extended says nothing about the surface beside the face.
    below = neighbour_drop(p_W, n_W, min(c.drop_radius_factor * grid_spacing(p_W[:, :2]),
                                         1.5 * PAD_SIZE[0]))
    q = np.array(["ok"] * n, dtype=object)
    why = [""] * n
    for i in range(n):
        soft = np.isfinite(depth[i]) and depth[i] > c.press_soft_ratio * expected[i]
        if tainted[i]:
            q[i], why[i] = "tainted", "recorded during or after a safety event of its probe"
        elif tilt[i] >= TILT_LIMIT - c.tilt_margin_rad:
            q[i], why[i] = "edge", (f"pad tilt {math.degrees(tilt[i]):.0f} deg at its limit "
                                    f"({math.degrees(TILT_LIMIT):.0f} deg): on an edge or rim")
        elif not settled[i]:
            q[i], why[i] = "edge", "the pad was still moving when the dwell timed out"
        elif overlap[i] < PAD_SIZE[0]:
            q[i], why[i] = "edge", (f"its footprint overlaps that of a probe that found no "
                                    f"surface ({1e3 * overlap[i]:.0f} mm apart): partly off "
                                    "an edge")
        elif soft and below[i] > c.drop_edge_m:
            q[i], why[i] = "edge", (f"a soft press ({1e3 * depth[i]:.2f} mm to its pressure) "
                                    f"beside a neighbour {1e3 * below[i]:.1f} mm below its "
                                    "face: the surface drops away under part of the face")
        elif soft:
            q[i], why[i] = "bridged", (f"a soft press: {1e3 * depth[i]:.2f} mm of travel to its "
                                       f"pressure (a supported face at this tilt needs about "
                                       f"{1e3 * expected[i]:.2f} mm): the face rests on high "
                                       "points")
    return q.astype(str), why


def _evidence(p_W, n_W, touch_tolerance_m: float):
    """Per contact against the GP of all of them (W; closed form, hyperparameters of the whole
    fit): leave-one-out height residuals [m] and slope residual angles [deg], and the footprint
    model's predicted normal error [deg], lift [m] and footprint std [m]
    (:func:`palpate.systems.pad_model.footprint_normal_error`, its touch set within
    ``touch_tolerance_m`` [m] of the highest)."""
    z = np.zeros(len(p_W))
    try:
        gp = fit_surface_gp(p_W, n_W)
        rz, rg = loo_residuals(gp)
        pred, lift, sd = footprint_normal_error(p_W, n_W, gp,
                                                PadModel(gap_threshold_m=touch_tolerance_m))
    except (ValueError, np.linalg.LinAlgError):   # degenerate contacts: no residual evidence
        return z, z, z, z, z
    return rz, np.degrees(np.arctan(np.linalg.norm(rg, axis=1))), np.degrees(pred), lift, sd


# ---- the estimator's use of the classes ------------------------------------------------------

#: Extra 1-sigma per class on a contact's height [m] and slope [rad] (added in quadrature to
#: the GP's fitted noise): edge contacts touch a rim millimetres from the recorded point with
#: a normal of the rim, so their height counts loosely and their slope not at all; bridged ones
#: rest on high points of relief finer than the footprint: their height is an upper bound
#: (a spread of the pad's systematic error) and their slope is the plane over those points.
CLASS_NOISE = {"ok": (0.0, 0.0), "bridged": (0.05e-3, 0.01), "edge": (2.0e-3, 1.0)}


def quality_noise(quality) -> tuple[np.ndarray, np.ndarray]:
    """(keep (N,) bool: not tainted, extra (N, 3) variances [m^2, 1, 1] of (height, slope x,
    slope y)) for the estimator (:func:`palpate.systems.gp_surface.fit_gp_surface`)."""
    quality = [check_quality(v, "contact quality") for v in np.asarray(quality).reshape(-1)]
    keep = np.array([v != "tainted" for v in quality], bool)
    extra = np.array([[CLASS_NOISE.get(v, (0.0, 0.0))[0] ** 2,
                       CLASS_NOISE.get(v, (0.0, 0.0))[1] ** 2,
                       CLASS_NOISE.get(v, (0.0, 0.0))[1] ** 2] for v in quality],
                     float).reshape(-1, 3)
    return keep, extra


#: Support radius over the contacts' grid spacing: every point of a full grid lies within
#: spacing / sqrt(2) of a node, so 0.75 x spacing covers a grid and nothing past its border.
SUPPORT_RADIUS_FACTOR = 0.75


def support_mask(x, y, p_W, quality, *, drop_xy=None) -> np.ndarray:
    """True where the estimate is measured (W, metres): within ``SUPPORT_RADIUS_FACTOR`` x the
    grid spacing (at least half the pad's side) of an ``ok`` or ``bridged`` contact, and nearer
    to such a contact than to an ``edge`` contact or a probe that found no surface (past an
    edge, off the object)."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    q = np.asarray(quality).reshape(-1)
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    good = np.isin(q, ("ok", "bridged"))
    if not good.any():
        return np.zeros(x.shape, bool)

    spacing = grid_spacing(p_W[:, :2])
    radius = max(SUPPORT_RADIUS_FACTOR * spacing, 0.5 * PAD_SIZE[0])
    pts = np.stack([x.ravel(), y.ravel()], -1)
    d_good, _ = cKDTree(p_W[good, :2]).query(pts)
    bad = [p_W[q == "edge", :2]]
    if drop_xy is not None:
        bad.append(np.asarray(drop_xy, float).reshape(-1, 2))
    bad = np.concatenate(bad)
    inside = d_good <= radius
    if len(bad):
        d_bad, _ = cKDTree(bad).query(pts)
        inside &= d_good <= d_bad
    return inside.reshape(x.shape)


@dataclasses.dataclass(frozen=True)
class SystematicModel:
    """The estimate's error beyond the GP's posterior std, as a 1-sigma [m] added in
    quadrature (the pad's systematic error and the relief the grid cannot resolve):

    - ``floor_m`` + ``slope_gain_m`` x |slope|: the recorded point moves with the tilt (the
      face's touch point and the compression along a tilted z_S);
    - ``curvature_gain`` x |curvature| x (half the pad's side)^2: a rigid face over a surface
      of curvature k floats up to k h^2 / 2 above it at its edge;
    - ``loo_gain`` x the local RMS of the leave-one-out height residuals of the nearest
      ``loo_neighbours`` contacts: how wrong the estimate is, measured, one grid spacing away
      from its contacts (large where relief is finer than the grid or the pad), and
      ``slope_loo_gain`` x their slope residuals over half a grid spacing;
    - ``unsupported_m`` at least, where the region has no support (:func:`support_mask`).

    Calibrated on the seed-1 surveys and checked on other seeds, surfaces and objects
    (bench/bench_quality.py, docs/surface.md "Honest uncertainty")."""

    floor_m: float = 0.05e-3
    slope_gain_m: float = 0.6e-3
    curvature_gain: float = 0.5
    loo_gain: float = 3.0
    loo_neighbours: int = 4
    slope_loo_gain: float = 3.0
    unsupported_m: float = 5e-3


SYSTEMATIC = SystematicModel()


def mean_curvature(estimate, x, y, step_m: float = 0.5 * PAD_SIZE[0]) -> np.ndarray:
    """|d2z/dx2| + |d2z/dy2| of the estimate's height over a ``step_m`` stencil [1/m], the
    curvature the pad's footprint averages over (W)."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    h = float(step_m)
    gxp, _ = estimate.slopes(x + h, y)
    gxm, _ = estimate.slopes(x - h, y)
    _, gyp = estimate.slopes(x, y + h)
    _, gym = estimate.slopes(x, y - h)
    return np.abs((np.asarray(gxp) - np.asarray(gxm)) / (2 * h)) + np.abs(
        (np.asarray(gyp) - np.asarray(gym)) / (2 * h))


def honest_std(estimate, x, y, *, support=None, model: SystematicModel = SYSTEMATIC
               ) -> np.ndarray:
    """The estimate's 1-sigma height error at (x, y) [m] (W): the GP's posterior std and
    :class:`SystematicModel`'s terms in quadrature; at least ``model.unsupported_m`` where
    ``support`` is False. ``estimate``: a :class:`~palpate.systems.gp_surface.GPSurface`."""

    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    s_gp = np.asarray(estimate.std(x, y), float)
    h = 0.5 * PAD_SIZE[0]
    gx, gy = estimate.slopes(x, y)
    pad = (model.floor_m + model.slope_gain_m * np.hypot(gx, gy)
           + model.curvature_gain * mean_curvature(estimate, x, y) * h * h)
    rz, rg = loo_residuals(estimate)
    k = int(min(model.loo_neighbours, len(rz)))
    _, near = cKDTree(estimate.X).query(np.stack([x.ravel(), y.ravel()], -1), k=k)
    near = np.asarray(near).reshape(len(x.ravel()), k)
    local = np.sqrt(np.mean(rz[near] ** 2, axis=1)).reshape(x.shape)
    # The slopes' residuals over half a grid spacing: the height the others' slopes miss.
    g2 = np.einsum("nk,nk->n", rg, rg)
    local_g = np.sqrt(np.mean(g2[near], axis=1)).reshape(x.shape) * 0.5 * grid_spacing(
        estimate.X)
    std = np.sqrt(s_gp ** 2 + pad ** 2 + (model.loo_gain * local) ** 2
                  + (model.slope_loo_gain * local_g) ** 2)
    if support is not None:
        std = np.where(np.asarray(support, bool), std, np.maximum(std, model.unsupported_m))
    return std


__all__ = ["CLASS_NOISE", "DROP_MISS_KINDS", "PressEvidence", "QUALITIES", "QualityConfig",
           "SYSTEMATIC", "neighbour_drop", "press_evidence",
           "SystematicModel", "check_quality", "classify_contacts", "footprint_distance",
           "grid_spacing", "honest_std", "mean_curvature", "pad_tilts", "quality_noise",
           "support_mask"]
