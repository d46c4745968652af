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
