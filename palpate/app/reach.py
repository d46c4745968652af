"""Where the arm reaches (frame W, metres): the face centre F pointing down reaches an annulus
about joint1's axis whose radii depend on the height (analytic IK within the joint limits,
:func:`palpate.systems.arm_ik.reachable_x_intervals`); a probe needs the whole descent from the
safe height down to the controller's floor, so the annulus is the intersection over it."""

from __future__ import annotations

import functools
import math
import re

import numpy as np
from scipy import ndimage

from palpate.models.arm import P_BASE_JOINT1
from palpate.models.tactile_module import P_EF, PAD_SIZE
from palpate.systems.arm_ik import ik_candidates

FLOOR_CLEARANCE_M = 0.003
"""The controller's descent floor above the table [m] (ProbePlanner: table_clearance_m)."""


def mm_up(v: float) -> float:
    """``v`` [m] rounded up to the millimetre."""
    return math.ceil(round(v * 1e3, 6)) / 1e3


def mm_down(v: float) -> float:
    """``v`` [m] rounded down to the millimetre."""
    return math.floor(round(v * 1e3, 6)) / 1e3


def joint1_xy() -> tuple[float, float]:
    return float(P_BASE_JOINT1[0]), float(P_BASE_JOINT1[1])


@functools.lru_cache(maxsize=512)
def _radii_at(z_mm10: int) -> tuple[float, float] | None:
    """(r_min, r_max) [m] about joint1's axis where the face centre F reaches, pointing down, at
    z = z_mm10 / 1e4 m (IK within the joint limits along +x from joint1: a scan at 5 mm, the
    edges bisected to 0.05 mm), None if nowhere."""
    jx, jy = joint1_xy()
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


def ik_reach_radii(z_low: float, z_high: float) -> tuple[float, float] | None:
    """(r_min, r_max) [m]: distances from joint1's axis (in the xy plane of W) where the face
    centre, pointing down, reaches every height from ``z_low`` to ``z_high`` [m in W] by the
    arm's kinematics alone (checked at both ends and every 5 mm between); None if no distance
    does. The arm's base is not in it: :func:`reach_radii` is what the pad can reach."""
    zs = [z_low] + [z for z in np.arange(math.ceil(z_low / 0.005) * 0.005, z_high, 0.005)] + \
        [z_high]
    lo, hi = 0.0, math.inf
    for z in zs:
        r = _radii_at(int(round(float(z) * 1e4)))
        if r is None:
            return None
        lo, hi = max(lo, r[0]), min(hi, r[1])
    return (lo, hi) if hi > lo else None


# ---- the arm's own base: the pad cannot go inside it -------------------------------------------
BASE_CLEARANCE_M = 0.003
"""Kept between the pad's face square and the arm's base boxes [m] (as
palpate.app.arm_clearance.ARM_CLEARANCE_M)."""


def _rects_overlap(c1, h1, yaw1, c2, h2, yaw2) -> bool:
    """Whether two rectangles of the xy plane overlap (centres ``c``, half sides ``h``, yaws
    [rad]): the separating-axis test over both rectangles' edge normals."""
    def axes(yaw):
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, s], [-s, c]])

    A1, A2 = axes(yaw1), axes(yaw2)
    d = np.asarray(c2, float) - np.asarray(c1, float)
    for n in np.vstack([A1, A2]):
        r1 = h1[0] * abs(n @ A1[0]) + h1[1] * abs(n @ A1[1])
        r2 = h2[0] * abs(n @ A2[0]) + h2[1] * abs(n @ A2[1])
        if abs(n @ d) >= r1 + r2:
            return False
    return True


def _pad_meets_base(r: float, theta: float) -> bool:
    """Whether the pad's face square (grown by ``BASE_CLEARANCE_M``), centred ``r`` [m] from
    joint1's axis in direction ``theta`` [rad about z_W] and turned by joint1 to ``theta``
    (palpate.app.arm_clearance.pad_yaw), overlaps the footprint of link1 (the base, fixed) or
    of link2 (the turntable, turned by joint1 to ``theta``): their boxes of models/arm.py seen
    from above, xy of W relative to joint1."""
    from palpate.models import arm
    from palpate.models.tactile_module import PAD_SIZE

    jx, jy = joint1_xy()
    h = 0.5 * float(PAD_SIZE[0]) + BASE_CLEARANCE_M
    c = (r * math.cos(theta), r * math.sin(theta))
    size1, xyz1, _ = arm.LINK_BOXES["link1"]
    size2, xyz2, _ = arm.LINK_BOXES["link2"]
    ct, st = math.cos(theta), math.sin(theta)
    c2 = (ct * xyz2[0] - st * xyz2[1], st * xyz2[0] + ct * xyz2[1])   # link2 origin: joint1
    return (_rects_overlap(c, (h, h), theta, (xyz1[0] - jx, xyz1[1] - jy),
                           (0.5 * size1[0], 0.5 * size1[1]), 0.0) or
            _rects_overlap(c, (h, h), theta, c2, (0.5 * size2[0], 0.5 * size2[1]), theta))


BASE_STEP_DEG = 0.5
"""Spacing of the directions the base radius is computed at [deg]."""


@functools.lru_cache(maxsize=1)
def _base_table() -> tuple[np.ndarray, np.ndarray]:
    """(directions [rad], least radius [m]) of :func:`base_radius`, every ``BASE_STEP_DEG``,
    each the largest of itself and its two neighbours (so the interpolation never falls below
    the radius between samples). Bisection to 0.01 mm; the base boxes are convex and hold
    joint1's axis, so the pad, moved outward, meets them once."""
    th = np.radians(np.arange(-180.0, 180.0 + 0.5 * BASE_STEP_DEG, BASE_STEP_DEG))
    r = np.empty_like(th)
    for i, t in enumerate(th):
        lo, hi = 0.0, 0.2
        while hi - lo > 1e-5:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _pad_meets_base(mid, float(t)) else (lo, mid)
        r[i] = hi
    r = np.maximum(r, np.maximum(np.roll(r, 1), np.roll(r, -1)))
    return th, r


def base_radius(theta=None):
    """The least distance [m] from joint1's axis at which the pad's face, turned by joint1,
    clears the arm's base and turntable (``BASE_CLEARANCE_M``), in direction ``theta`` [rad
    about z_W from +x_W; a number or an array]; ``theta`` None: the largest over every
    direction (what holds all round)."""
    th, r = _base_table()
    if theta is None:
        return float(r.max())
    t = np.mod(np.asarray(theta, float) + math.pi, 2 * math.pi) - math.pi
    out = np.interp(t, th, r)
    return float(out) if np.ndim(out) == 0 else out


def reach_radii(z_low: float, z_high: float, theta=None) -> tuple[float, float] | None:
    """(r_min, r_max) [m]: distances from joint1's axis (in the xy plane of W) where the face
    centre, pointing down, reaches every height from ``z_low`` to ``z_high`` [m in W]
    (:func:`ik_reach_radii`) with the pad clear of the arm's own base (:func:`base_radius`) in
    direction ``theta`` [rad about z_W; None: all round]; None if no distance does."""
    r = ik_reach_radii(z_low, z_high)
    if r is None:
        return None
    lo = max(r[0], base_radius(theta))
    return (lo, r[1]) if r[1] > lo else None


def base_x_span(y: float, step: float = 5e-4) -> tuple[float, float] | None:
    """(x0, x1) [m, W]: the x along the line at ``y`` [m, W] where the pad's face centre would
    put the pad on the arm's base (:func:`base_radius`; one interval, the base's region being
    convex about joint1's axis), widened outward to ``step``; None if the line misses it."""
    jx, jy = joint1_xy()
    xs = np.arange(jx - 0.1, jx + 0.1 + 0.5 * step, step)
    inside = np.hypot(xs - jx, y - jy) < base_radius(np.arctan2(y - jy, xs - jx))
    if not inside.any():
        return None
    i = np.flatnonzero(inside)
    return float(xs[i[0]] - step), float(xs[i[-1]] + step)


def clear_of_base(spans, y: float) -> list[tuple[float, float]]:
    """The x intervals ``spans`` [m, W] along the line at ``y`` less where the pad would lie on
    the arm's base (:func:`base_x_span`)."""
    cut = base_x_span(y)
    if cut is None:
        return [(float(a), float(b)) for a, b in spans]
    out = []
    for a, b in spans:
        for lo, hi in ((a, min(b, cut[0])), (max(a, cut[1]), b)):
            if hi > lo:
                out.append((float(lo), float(hi)))
    return out


def inner_radius(r_ik_min: float, theta):
    """The least reachable distance [m] from joint1's axis in direction(s) ``theta`` [rad]:
    the kinematic one ``r_ik_min`` or the base's (:func:`base_radius`), the larger."""
    return np.maximum(r_ik_min, base_radius(theta))


@functools.lru_cache(maxsize=16)
def max_reach_height(table_z: float = 0.0) -> float:
    """The highest travel height [m in W] from which the face, pointing down, still reaches down
    to the controller's floor somewhere (bisection to 0.1 mm, rounded down to the mm)."""
    floor = table_z + FLOOR_CLEARANCE_M
    lo, hi = floor, floor + 0.45
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        if ik_reach_radii(floor, mid) is not None:
            lo = mid
        else:
            hi = mid
    return mm_down(lo)


# ---- what a refusal says (issue 36: true reasons, right figures, one item per line) ----------
def one_per_line(items) -> str:
    """``items`` as lines of their own under the sentence they end ("" when there are none)."""
    items = [str(i) for i in items]
    return "".join(f"\n  {i}" for i in items)


def pad_width_on(hit: np.ndarray, grid_m: float) -> float:
    """The side of the largest pad-aligned square [m] whose samples all lie on the object's
    footprint (``hit``: samples ``grid_m`` apart over the object; the span between its outer
    samples), from the chessboard distance to the nearest sample off it."""
    if not hit.any():
        return 0.0
    d = ndimage.distance_transform_cdt(np.pad(hit, 1).astype(np.uint8), metric="chessboard")
    return float((2 * int(d.max()) - 2) * grid_m)


def narrower_than_pad(hit: np.ndarray, grid_m: float) -> str:
    """The reason when no part of the object is as wide as the pad face (the pad cannot land
    flat anywhere on it, wherever it is put), else ""."""
    pad = float(PAD_SIZE[0])
    k = int(round(0.5 * pad / grid_m))
    width = pad_width_on(hit, grid_m)
    if width >= 2 * k * grid_m - 1e-12:      # as placement._pad_on: 2k + 1 samples across
        return ""
    return (f"it is narrower than the pad: its widest part seen from above is about "
            f"{1e3 * width:.0f} mm across, and the pad face is {1e3 * pad:.0f} x {1e3 * pad:.0f} "
            f"mm, so the pad cannot land flat on it anywhere")


def size_fix(reasons: list[str], scale: float) -> str:
    """The fix when no resting pose works: a larger scale when every pose is narrower than the
    pad (the width it needs, from the widest part found), else a smaller object."""

    widths = [float(m.group(1)) for r in reasons
              for m in [re.search(r"narrower than the pad: its widest part seen from above is "
                                  r"about (\d+) mm", r)] if m]
    if reasons and len(widths) == len(reasons) and max(widths) > 0:
        need = math.ceil(100.0 * scale * (1e3 * float(PAD_SIZE[0]) + 4.0) / max(widths)) / 100
        return (f"every way it rests is narrower than the pad: give a larger object, e.g. "
                f"--mesh-scale {need:g} (its widest part then {max(widths) * need / scale:.0f} "
                "mm), or probe it with a smaller pad")
    return ("no resting face of this object fits: scale it down (--mesh-scale) or give a "
            "smaller object")


def stored_pose_note(not_own: str, reasons: list, orientations: list) -> str:
    """What a placement adds to how it rests when it is not the object's stored pose: why the
    stored pose was not kept (not stable as stored, or tried first and refused, the reason)."""
    if not_own:
        return f"; not as stored: {not_own}"
    if reasons and orientations and orientations[0][1].startswith("as stored") and \
            reasons[0][0] == orientations[0][0]:
        return f"; not as stored, although it rests there: {reasons[0][1]}"
    return ""
