"""Laying a user's object on the table where the arm can survey it (frame W, metres, degrees).

``palpate simulate --surface-mesh FILE`` with no placement calls :func:`place_object`: the
object rests on a stable face of its convex hull (or, with ``--mesh-rpy``, in the user's
orientation, lowered onto the table), at the spot (``--place X,Y[,YAW]`` or the best one found)
where the pad, facing down, reaches the largest part of its top; the survey region is the
largest rectangle of that reachable top, the safe height clears the object's highest point and
the start pose is the travel pose above the region's centre. Everything chosen is said as a
scenario snippet (:meth:`Placement.snippet`) that reproduces it exactly.

The facts used are computed, not typed in:

- reach (:mod:`palpate.app.reach`): the face centre F pointing down reaches an annulus about
  joint1's axis whose radii depend on the height (analytic IK within the joint limits,
  :func:`palpate.systems.arm_ik.reachable_x_intervals`); a probe needs the whole descent from the
  safe height down to the controller's floor, so the annulus is the intersection over it;
- the arm's and the module mount's collision boxes (models/arm.py, models/tactile_module.py)
  along the planned poses against the object's height field (:mod:`palpate.app.arm_clearance`):
  the object lies on the table, so a box point under the object's top surface is inside it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from palpate.app.arm_clearance import first_arm_hit
from palpate.app.reach import (FLOOR_CLEARANCE_M, ik_reach_radii, inner_radius, joint1_xy,
                               max_reach_height, mm_down, mm_up, narrower_than_pad,
                               one_per_line, size_fix, stored_pose_note)
from palpate.app.resting_poses import resting_poses, rpy_of
from palpate.diagrams.scenario import ServoConfig, SurveyConfig
from palpate.errors import InputError, UnreachableError, input_error
from palpate.models import arm
from palpate.models.surfaces.height_field import largest_rectangle
from palpate.models.surfaces.mesh import MeshSurface, rotation_rpy
from palpate.models.surfaces.mesh_files import read_mesh_cached
from palpate.models.tactile_module import P_EF, PAD_SIZE
from palpate.rotations import rot_z
from palpate.systems.arm_ik import solve_probe_ik
from palpate.systems.survey_plan import plan_lines

CLEARANCE_M = 0.01
"""Least clearance of the pad face over the object's highest point in transit [m]
(as palpate.app.preflight.CLEARANCE_M)."""
AUTO_MAX_SLOPE_DEG = 20.0
"""Steepest top-surface slope the default region keeps [deg]: where the 24 mm pad still lands
flat enough to tilt onto it rather than slide off."""
FALLBACK_MAX_SLOPE_DEG = 30.0
"""The slope limit tried next when nothing is gentler (a thin rod's crest; the limit of the
mesh benchmark windows, palpate.models.surfaces.MeshSurface)."""
REACH_MARGIN_M = 0.003
"""Kept inside the computed reach annulus by a default region [m] (servo tracking, rounding)."""
GRID_M = 0.002
"""Sample spacing of the placement search [m]."""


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

    k = int(round(0.5 * PAD_SIZE[0] / GRID_M))
    return ndimage.minimum_filter(hit.astype(np.uint8), size=2 * k + 1, mode="constant",
                                  cval=0).astype(bool)


def _region_on(surface, safe_z, table_z, *, margin=REACH_MARGIN_M):
    """(region, area) of the largest rectangle of the object's gentle top that the face reaches
    from ``safe_z`` down (None, 0 if none), frame W."""
    radii = ik_reach_radii(table_z + FLOOR_CLEARANCE_M, safe_z)
    if radii is None:
        return None, 0.0
    jx, jy = joint1_xy()
    x0, y0, _, x1, y1, _ = surface.bounds
    xs = np.arange(x0, x1 + 0.5 * GRID_M, GRID_M)
    ys = np.arange(y0, y1 + 0.5 * GRID_M, GRID_M)
    X, Y = np.meshgrid(xs, ys)
    good, hit, _ = surface._good_samples(X, Y)
    r = np.hypot(X - jx, Y - jy)
    r_in = inner_radius(radii[0], np.arctan2(Y - jy, X - jx))    # the pad clear of the base
    ok = good & _pad_on(hit) & (r >= r_in + margin) & (r <= radii[1] - margin)
    if not ok.any():
        return None, 0.0
    r0, c0, r1, c1 = largest_rectangle(ok)
    if r1 < r0:
        return None, 0.0
    m = 0.001
    region = (mm_up(xs[c0] + m), mm_up(ys[r0] + m), mm_down(xs[c1] - m), mm_down(ys[r1] - m))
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
    safe_z = mm_up(top + CLEARANCE_M + 2e-5)     # + the lowering's rounding (10 um up)
    zmax = max_reach_height(table_z)
    if safe_z > zmax:
        return None, (f"its top ({top:.3f} m) needs a travel height of {safe_z:.3f} m, above the "
                      f"highest height ({zmax:.3f} m) from which the pad, facing down, reaches "
                      f"down to the table anywhere")
    radii = ik_reach_radii(table_z + FLOOR_CLEARANCE_M, safe_z)
    jx, jy = joint1_xy()
    if place is not None:
        xs = [place[0]]
        ys = [place[1]]
    else:

        size, xyz, _ = arm.LINK_BOXES["link1"]
        front = xyz[0] + size[0] / 2 + 0.01          # keep the footprint ahead of the base
        half = 0.5 * (x1 - x0)
        lo = max(jx + inner_radius(radii[0], 0.0) - half, front + half)
        hi = jx + radii[1] + half
        xs = list(np.arange(lo, max(hi, lo) + 1e-9, 0.005))
        ys = [jy]
    best = None
    # Score each spot by the reachable share of the gentle top (fast), then the rectangle.
    gx = np.arange(x0, x1 + 0.5 * GRID_M, GRID_M)
    gy = np.arange(y0, y1 + 0.5 * GRID_M, GRID_M)
    GX, GY = np.meshgrid(gx, gy)
    good, hit, _ = base._good_samples(GX, GY)
    narrow = narrower_than_pad(hit, GRID_M)
    if narrow:
        return None, narrow
    good = good & _pad_on(hit)
    cx0, cy0 = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    scored = []
    for cx in xs:
        for cy in ys:
            dx, dy = GX - cx0 + cx - jx, GY - cy0 + cy - jy
            r = np.hypot(dx, dy)
            r_in = inner_radius(radii[0], np.arctan2(dy, dx))
            n = int(np.sum(good & (r >= r_in + REACH_MARGIN_M) &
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
        return None, _no_region_reason(base, place, radii, safe_z, max_slope)
    return best, ""


def _no_region_reason(base, place, radii, safe_z: float, max_slope: float) -> str:
    """Why no region was found (frame W, metres): at a ``place``, how far its footprint's
    parts are from joint1's axis against the reach there (the kinematic annulus
    ``radii`` from ``safe_z`` down, its inner edge kept clear of the arm's base in each
    direction), and, when part of the object is within it, that the pad's whole face lands
    on no gentle part of the top there; without a place, the annulus ahead of the arm."""
    slopes = f"slopes under {max_slope:g} deg"
    if place is None:
        r_in = float(inner_radius(radii[0], 0.0))
        return (f"no part of its top with {slopes} is within the pad's reach anywhere (in front "
                f"of the arm it reaches {r_in:.3f}..{radii[1]:.3f} m from joint1's axis at a "
                f"travel height of {safe_z:.3f} m, clear of its base)")
    jx, jy = joint1_xy()
    x0, y0, _, x1, y1, _ = base.bounds
    cx, cy = float(place[0]), float(place[1])
    gx = np.arange(x0, x1 + 0.5 * GRID_M, GRID_M) - 0.5 * (x0 + x1) + cx - jx
    gy = np.arange(y0, y1 + 0.5 * GRID_M, GRID_M) - 0.5 * (y0 + y1) + cy - jy
    DX, DY = np.meshgrid(gx, gy)
    _, hit, _ = base._good_samples(*np.meshgrid(np.arange(x0, x1 + 0.5 * GRID_M, GRID_M),
                                                np.arange(y0, y1 + 0.5 * GRID_M, GRID_M)))
    r = np.hypot(DX, DY)[hit]
    r_in = np.asarray(inner_radius(radii[0], np.arctan2(DY, DX)))[hit]
    theta = math.atan2(cy - jy, cx - jx)
    d = math.hypot(cx - jx, cy - jy)
    r0 = float(inner_radius(radii[0], theta))
    m = REACH_MARGIN_M
    at = (f"at ({cx:.3f}, {cy:.3f}): its footprint's centre is {d:.3f} m from joint1's axis, "
          f"where the pad, facing down from a travel height of {safe_z:.3f} m, reaches "
          f"{r0 + m:.3f}..{radii[1] - m:.3f} m from it ({1e3 * m:.0f} mm inside the limits)")
    inside = (r >= r_in + REACH_MARGIN_M) & (r <= radii[1] - REACH_MARGIN_M)
    if not inside.any():
        near, far = float(r.min()), float(r.max())
        inner = ("the pad kept clear of the arm's base" if r0 > radii[0] + 1e-9 else
                 "the arm's joint limits at that height")
        side = (f"too near the arm (the inner limit: {inner})" if (r < r_in + REACH_MARGIN_M).all()
                else "beyond the arm's reach" if (r > radii[1] - REACH_MARGIN_M).all()
                else "out of reach")
        return (f"it is {side} {at}: its parts lie {near:.3f}..{far:.3f} m from the axis")
    ri = r[inside]
    return (f"{at}; its parts in that reach ({float(ri.min()):.3f}..{float(ri.max()):.3f} m "
            f"from the axis) give the pad's whole {1e3 * _pad_side():.0f} mm face no place to "
            f"land on a part of its top with {slopes}")


def _arm_hit_reason(hit, surface) -> str:
    """What a box of the arm meeting the object means (``hit``: palpate.app.arm_clearance.
    first_arm_hit's (pose, box, depth [m])): the base and the turntable stand on the table in
    every pose, so there the object itself lies over the arm's base (its footprint in W said);
    another box would meet it in that pose."""
    from palpate.app.arm_clearance import ARM_CLEARANCE_M, GROUNDED_BOXES

    label, box, _ = hit
    if box in GROUNDED_BOXES:
        part = "base" if box == "link1" else "turntable"
        x0, y0, _, x1, y1, _ = surface.bounds
        return (f"it lies over the arm's own {part} or within {1e3 * ARM_CLEARANCE_M:.0f} mm of it "
                f"({box}, on the table whatever the arm "
                f"does): its footprint spans x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f} m")
    return f"{box} would meet it in {label}"


def _pad_side() -> float:
    from palpate.models.tactile_module import PAD_SIZE

    return float(PAD_SIZE[0])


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
    path = str(Path(mesh))
    yaw = float(place[2]) if place is not None and len(place) > 2 else 0.0
    if rpy_deg is not None:
        R = rot_z(math.radians(yaw)) @ rotation_rpy(rpy_deg)
        orientations = [(rpy_of(R), "in the orientation given (--mesh-rpy), lowered onto the "
                                    "table")]
    else:

        V, T = read_mesh_cached(Path(path))
        poses, not_own = resting_poses(scale * V, T, where=f"--surface-mesh {Path(path).name}")
        orientations = []
        for p in poses:
            R = rot_z(math.radians(yaw)) @ p["R"]
            rpy = tuple(round(a, 2) for a in rpy_of(R))
            orientations.append((rpy, p["how"]))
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
            reasons.append((rpy, _arm_hit_reason(hit, cand.surface)))
            continue
        b = cand.surface.bounds
        if rpy_deg is None:      # why not as stored, when it is not (issue 36)
            how += stored_pose_note(not_own, reasons, orientations)
        return Placement(mesh=path, scale=float(scale), rpy_deg=tuple(rpy), xyz=cand.xyz,
                         centre=(round(0.5 * (b[0] + b[3]), 4) + 0.0,
                                 round(0.5 * (b[1] + b[4]), 4) + 0.0),
                         top_z=cand.top_z, region=cand.region,
                         safe_height_m=round(cand.safe_z - table_z, 3),
                         q0=tuple(round(float(v), 4) for v in q0), how=how)
    detail = one_per_line(f"--mesh-rpy {_describe_rpy(r)}: {w}" for r, w in reasons) or \
        " no stable resting face found"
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
        fix += size_fix([w for _, w in reasons], scale)
    raise input_error(f"the object cannot be surveyed as placed:{detail}",
                      where=f"--surface-mesh {Path(path).name}", fix=fix)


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
        try:
            q0 = solve_probe_ik((0.5 * (x0 + x1), 0.5 * (y0 + y1),
                                 scenario.table.top_z + v.safe_height_m), p_ET=P_EF)
            scenario.servo.q0 = [round(float(a), 4) for a in q0]
        except UnreachableError:    # a given region out of reach: the reach check names it
            pass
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
    safe = mm_up(z_top + CLEARANCE_M)
    if safe > max_reach_height(table_z):
        return None
    region, _ = _region_on(surface, safe, table_z)
    if region is None:
        return None
    return region, round(safe - table_z, 3)
