"""Preflight checks of a survey plan against the arm and the simulated surface (frame W, metres).

Shared by ``palpate simulate``, ``palpate deploy`` and the benchmarks: each raises
:class:`palpate.errors.InputError` naming the scenario key and the fix before anything moves.
"""

from __future__ import annotations

import contextvars
import dataclasses
import math
from pathlib import Path

import numpy as np

from palpate.app.arm_clearance import (ARM_CLEARANCE_M as ARM_CLEARANCE, GROUNDED_BOXES,
                                       TOUCH_CLEARANCE_M, OnObject, arm_hits, probe_hit,
                                       touch_heights)
from palpate.app.estimate import MAX_CONTACTS, MAX_GP_CONTACTS
from palpate.app.placement import (CLEARANCE_M as clear, _surface, apply_placement, place_object,
                                   suggest_region)
from palpate.app.reach import clear_of_base, max_reach_height, mm_down, mm_up
from palpate.diagrams.station import station_surface
from palpate.diagrams.survey import (ArmProbeKinematics, controller_config, make_plan,
                                     module_geometry, survey_time_budget)
from palpate.errors import InputError, UnreachableError, input_error
# The mesh checks live with the mesh, which runs them on every placed mesh; re-exported here.
from palpate.models.surfaces.mesh import (MAX_SURFACE_EXTENT_M, MIN_SURFACE_EXTENT_M,  # noqa: F401
                                          check_surface_vertices)
from palpate.models.tactile_module import P_EF, PAD_SIZE
from palpate.systems.arm_ik import fk_p_WT, fk_X_WE, reachable_x_intervals, solve_probe_ik
from palpate.systems.probe_planning import ProbePlanner
from palpate.systems.surface_estimator import parse_method
from palpate.systems.survey_plan import ProbeTarget

CLEARANCE_M = 0.01
"""Least clearance of the pad face over the surface's highest point at the safe height [m]."""


def check_clearance(scenario, *, where: str) -> None:
    """The safe height must clear the simulated surface's top (the controller cannot know it;
    in transit a touch is an unexpected contact and stops the survey). The height advised is
    rounded up to the millimetre; when no height both clears the object and lets the pad reach
    down, the advice is how to lay the object instead."""
    top = surface_top(station_surface(scenario), tuple(scenario.survey.region))
    table = scenario.table.top_z
    safe = table + scenario.survey.safe_height_m
    if safe < top + CLEARANCE_M:
        need = mm_up(top + CLEARANCE_M - table)
        zmax = max_reach_height(table)
        what = (f"survey.safe_height_m {scenario.survey.safe_height_m:.3f} m puts the pad at "
                f"z = {safe:.3f} m in transit, but the surface rises to z = {top:.3f} m")
        if table + need > zmax:
            raise input_error(what + f", and the {need:.3f} m it needs is above the highest "
                              f"travel height ({zmax - table:.3f} m) from which the pad, facing "
                              f"down, reaches down to the table", where=where,
                              fix=placement_advice(scenario))
        raise input_error(what, where=where,
                          fix=f"give --safe-height {need:.3f} (scenario survey.safe_height_m)")


def placement_advice(scenario) -> str:
    """The placement to give instead of the scenario's, as advice a user can follow: keep the
    orientation and let palpate lay the object where the arm reaches it, or, when that
    orientation is too tall for the pad to reach down from above it, the resting face palpate
    would choose (palpate.app.placement.place_object)."""
    s = scenario.surface
    table = scenario.table.top_z
    if not s.mesh:
        return ("lower the surface (surface.params base) or survey a lower one: the pad reaches "
                f"down from travel heights up to {max_reach_height(table) - table:.3f} m")
    given = GIVEN_OPTIONS.get()
    if given is None:       # not from a command: name every key that places the object
        explicit = bool(s.mesh_xyz) or bool(s.centre)
        drop = ("drop --mesh-xyz (and surface.mesh_xyz, surface.centre), --region and "
                "--safe-height, and " if explicit else "drop --region and --safe-height, and ")
    else:                   # only what the user gave
        names = [f for f in ("--mesh-xyz", "surface.mesh_xyz", "--mesh-xyz (surface.mesh_xyz)",
                             "surface.centre", "--place", "--region", "--safe-height")
                 if f in given]
        drop = f"drop {_and(names)}, and " if names else ""
    rpy = tuple(float(v) for v in s.mesh_rpy_deg)
    kw = dict(scale=s.mesh_scale, table_z=table, lines=scenario.survey.lines,
              points=scenario.survey.points)
    try:
        p = place_object(s.mesh, rpy_deg=rpy, **kw)
        if given is not None and "--mesh-rpy" not in given:
            if not drop:
                raise InputError("palpate's own placement already")   # the next advice
            return (f"{drop.removesuffix(', and ')}: palpate lays the object on the table "
                    f"where the arm reaches most of its top (its footprint centred at "
                    f"{_fmt_list(p.centre, 3)})")
        return (f"{drop}give --mesh-rpy {_fmt_list(rpy)} alone: palpate lays the object on the "
                f"table where the arm reaches most of its top (its footprint centred at "
                f"{_fmt_list(p.centre, 3)}; --place X,Y chooses the spot)")
    except InputError:
        pass
    try:
        p = place_object(s.mesh, rpy_deg=None, **kw)
    except InputError:
        zmax = max_reach_height(table)
        return (f"no resting face of this object can be surveyed: the pad, facing down, "
                f"reaches down to the table from travel heights up to {zmax - table:.3f} m "
                f"(objects up to {zmax - table - clear:.3f} m tall); scale it (--mesh-scale) "
                f"or survey a smaller object")
    zmax = max_reach_height(table)

    top = float(_surface(s.mesh, rpy, s.mesh_scale, (0.0, 0.0, 0.0)).bounds[5]) - \
        float(_surface(s.mesh, rpy, s.mesh_scale, (0.0, 0.0, 0.0)).bounds[2])
    if top <= zmax - table - clear:
        return (f"as turned (--mesh-rpy {_fmt_list(rpy)}) no spot on the table has the pad's "
                f"whole face on a reachable top with the arm clear of the object; {drop}give "
                f"--mesh-rpy {_fmt_list(p.rpy_deg)} (or no placement options: palpate lays it "
                f"on a resting face where it can be surveyed)")
    return (f"as turned (--mesh-rpy {_fmt_list(rpy)}) it stands {top:.3f} m tall, above the "
            f"{zmax - table - clear:.3f} m the pad can survey at any x (facing down, it "
            f"reaches down to the table from travel heights up to {zmax - table:.3f} m, and "
            f"travels {1e3 * clear:.0f} mm over the top); lay it down: {drop}give --mesh-rpy "
            f"{_fmt_list(p.rpy_deg)} (or no placement options: palpate lays it so)")


GIVEN_OPTIONS: contextvars.ContextVar = contextvars.ContextVar("palpate_given_options",
                                                               default=None)
"""The placement options and scenario keys the user gave (a frozenset of names such as
``--place``, ``--region``, ``surface.mesh_xyz``) while :func:`prepare_simulation` runs, so that
a refusal's advice (:func:`placement_advice`) names only those; None outside it."""


def _and(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _fmt_list(values, digits: int | None = None) -> str:
    out = []
    for v in values:
        v = float(v) + 0.0
        t = f"{v:.{digits}f}" if digits is not None else f"{round(v, 2):g}"
        out.append("0" if float(t) == 0 and digits is None else t.replace("-0.000", "0.000"))
    return ",".join(out)


def check_reach(scenario, plan, *, where: str) -> None:
    """Every target reachable, pointing down, at the safe height and 1 cm above the table."""
    top = scenario.table.top_z
    for z in (top + scenario.survey.safe_height_m, top + 0.01):
        for tg in plan:
            try:
                solve_probe_ik((tg.x, tg.y, z), p_ET=P_EF)
            except UnreachableError as e:
                raise input_error(
                    f"probe (line {tg.line}, index {tg.index}) at x={tg.x:.3f}, y={tg.y:.3f} m "
                    f"is out of the arm's reach at z={z:.3f} m ({_why(e)})", where=where,
                    fix=reach_advice(scenario, tg, z)) from None


def _why(error) -> str:
    """An IK error without its generic advice (the caller gives one that fits)."""
    return str(error).replace(" Move the target or change the pitch.", "").replace(
        " Move the target closer to the arm or change the pitch.", "")


def reach_advice(scenario, tg, z: float) -> str:
    """What to do about a probe ``tg`` out of reach at height ``z`` [m, W]: the x the face
    reaches there (rounded inward) and a region cut to it; a lower travel height or a lower
    object when nothing reaches down from ``z``."""
    top = scenario.table.top_z
    zmax = max_reach_height(top)
    spans = clear_of_base(reachable_x_intervals(tg.y, z, step=2e-3, tol=1e-4), tg.y)
    span = ", ".join(f"{mm_up(a):.3f}..{mm_down(b):.3f}" for a, b in spans
                     if mm_down(b) > mm_up(a))
    if z > zmax:
        return (f"the pad, facing down, reaches down to the table from travel heights up to "
                f"{zmax - top:.3f} m only: give --safe-height {mm_down(zmax - top):.3f} or "
                f"lower if the object allows; if not, " + placement_advice(scenario))
    if span:
        return (f"keep the region's x within {span} m at y={tg.y:.3f} m"
                + (_clipped_region(scenario.survey.region, z) or " (--region X0,Y0,X1,Y1)"))
    return (f"nothing is reachable pointing down at y={tg.y:.3f} m, z={z:.3f} m: move the "
            "region nearer the arm's x axis (--region)")


def _clipped_region(region, z: float) -> str:
    """", e.g. --region ..." : the region cut to the x the face reaches at height z over all
    its y (corners and the x axis; an annulus), rounded inward to the mm; "" if none."""
    x0, y0, x1, y1 = (float(v) for v in region)
    lo, hi = x0, x1
    for y in {y0, y1} | ({0.0} if y0 < 0.0 < y1 else set()):
        spans = clear_of_base(reachable_x_intervals(y, z, step=2e-3, tol=1e-4), y)
        best = max(spans, key=lambda ab: min(ab[1], x1) - max(ab[0], x0), default=None)
        if best is None:
            return ""
        lo, hi = max(lo, best[0]), min(hi, best[1])
    lo, hi = mm_up(lo + 1e-3), mm_down(hi - 1e-3)
    if hi <= lo:
        return ""
    return f", e.g. --region {lo:.3f},{y0:.3f},{hi:.3f},{y1:.3f}"


def keep_region_on_surface(scenario, plan) -> str | None:
    """A named analytic surface smaller than the region (its own surface.size): the region cut
    to the part of it every pad footprint lies on (frame W, metres), said as a sentence; None
    when every probe is on it already, the surface is a mesh, or nothing of the region is
    left (then :func:`check_region_on_surface` refuses with its fix)."""
    if scenario.surface.mesh:
        return None
    surface = station_surface(scenario)
    half = 0.5 * PAD_SIZE[0]
    x0, y0, x1, y1 = surface.region
    a, b, c, d = x0 + half, y0 + half, x1 - half, y1 - half
    if all(a - 1e-9 <= tg.x <= c + 1e-9 and b - 1e-9 <= tg.y <= d + 1e-9 for tg in plan):
        return None

    rx0, ry0, rx1, ry1 = (float(v) for v in scenario.survey.region)
    new = (mm_up(max(a, rx0)), mm_up(max(b, ry0)), mm_down(min(c, rx1)), mm_down(min(d, ry1)))
    if new[2] - new[0] < 0.002 or new[3] - new[1] < 0.002:
        return None
    before = ", ".join(f"{v:.3f}" for v in scenario.survey.region)
    scenario.survey.region = [float(v) for v in new]
    return (f"region: probes of the region {before} would leave the surface "
            f"{surface.name!r} (x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f} m); the region is "
            f"kept on it: {', '.join(f'{v:.3f}' for v in new)} (give --region to keep yours)")


def check_region_on_surface(scenario, plan, *, where: str) -> None:
    """A named analytic surface exists over its own region only: every probe's pad footprint
    (the pad's half width around it) must lie on it. Refuses naming the surface's extent."""
    if scenario.surface.mesh:
        return
    surface = station_surface(scenario)
    half = 0.5 * PAD_SIZE[0]
    x0, y0, x1, y1 = surface.region
    off = [tg for tg in plan if not (x0 + half - 1e-9 <= tg.x <= x1 - half + 1e-9 and
                                     y0 + half - 1e-9 <= tg.y <= y1 - half + 1e-9)]
    if not off:
        return

    tg = off[0]
    a, b, c, d = mm_up(x0 + half), mm_up(y0 + half), mm_down(x1 - half), mm_down(y1 - half)
    sx, sy = x1 - x0, y1 - y0
    rx0, ry0, rx1, ry1 = scenario.survey.region
    gx = mm_up(2 * max(abs(rx0 - 0.5 * (x0 + x1)), abs(rx1 - 0.5 * (x0 + x1))) + 2 * half)
    gy = mm_up(2 * max(abs(ry0 - 0.5 * (y0 + y1)), abs(ry1 - 0.5 * (y0 + y1))) + 2 * half)
    raise input_error(
        f"{len(off)} of {len(plan)} probes leave the surface {surface.name!r} (x {x0:.3f}.."
        f"{x1:.3f}, y {y0:.3f}..{y1:.3f} m, {sx:.3f} x {sy:.3f} m), e.g. (line {tg.line}, "
        f"index {tg.index}) at ({tg.x:.3f}, {tg.y:.3f}) with the pad's {1e3 * half:.0f} mm half "
        f"width", where=where,
        fix=f"keep the region within x {a:.3f}..{c:.3f}, y {b:.3f}..{d:.3f} (--region "
            f"{a:.3f},{b:.3f},{c:.3f},{d:.3f}), or grow the surface to cover it "
            f"(scenario surface.size: [{max(gx, sx):.3f}, {max(gy, sy):.3f}])")


@dataclasses.dataclass(frozen=True)
class PlanVerdict:
    """What :func:`check_survey_plan` decided (frame W, metres).

    ``plan``: the probes that will run, in visiting order (some moved inward); ``dropped``:
    ((ProbeTarget, sentence), ...) the probes dropped before motion; ``notes``: every sentence
    to print, in order (a probe moved, a probe dropped)."""

    plan: tuple
    dropped: tuple = ()
    notes: tuple = ()

    def summary(self, planned: int) -> str:
        """One sentence: how many of the ``planned`` probes run."""
        if not self.dropped:
            return f"all {planned} probes pass the plan check"
        return (f"{len(self.plan)} of {planned} probes pass the plan check, "
                f"{len(self.dropped)} dropped before motion")


INWARD_STEPS_M = (0.002, 0.004, 0.006, 0.008, 0.010)
"""How far a probe whose moves would bring the arm onto the object is tried moved toward the
region's centre [m], nearest first (at most the 10 mm of a 5x5 grid's half spacing over a
40 mm region)."""


DUPLICATE_M = 0.003
"""A probe is not moved to within this of another one [m] (it would probe the same spot)."""


def _probe_name(tg) -> str:
    return f"probe (line {tg.line}, index {tg.index}) at ({tg.x:.4f}, {tg.y:.4f}) m"


def _inward(tg, cx: float, cy: float, step: float) -> list:
    """``tg`` moved ``step`` [m] toward the region's centre (cx, cy): straight at it, then
    along y alone and along x alone (off an edge parallel to an axis), each only while the
    centre is at least ``step`` away that way."""
    out = []
    for dx, dy in ((cx - tg.x, cy - tg.y), (0.0, cy - tg.y), (cx - tg.x, 0.0)):
        dist = float(np.hypot(dx, dy))
        if dist >= step:
            out.append(ProbeTarget(tg.line, tg.index, round(tg.x + dx / dist * step, 6),
                                   round(tg.y + dy / dist * step, 6)))
    return out


def check_survey_plan(scenario, plan, *, q0=None, surface=None) -> PlanVerdict:
    """The one plan check (issue 34) of ``palpate simulate`` (its dry run and its run: the
    verdict's plan is the one simulated), ``palpate deploy`` and the sweep worker; the adaptive
    planner's follow-up targets can be checked one by one as a plan of one.

    Args:
        scenario: the scenario after placement (its ``servo.q0``, travel height, table, limits).
        plan: the probe targets (``palpate.systems.survey_plan.ProbeTarget``) in visiting order.
        q0: the start joints [rad] (default ``scenario.servo.q0``).
        surface: the object as a height field in W [m] with ``height(x, y)``, NaN off the
            object (default: the simulated truth surface, NaN off its own region; deploy gives
            the scout's stand-in, :class:`palpate.app.arm_clearance.BoxTop`).

    Two checks, in order, over the whole sequence (each probe starts where the one before
    ended):

    1. every arm link, both gripper fingers and the module mount against the object and the
       table (``palpate.app.arm_clearance.probe_hit``) along the lift, the hop at the travel
       height, the descent down to the lowest surface the pad can reach under its footprint
       (the table beside a wall) and the press; a probe whose moves would touch is moved
       toward the region's centre by the first of :data:`INWARD_STEPS_M` that clears, or
       dropped (a raised travel height would not help: the touch is at the bottom);
    2. the probe controller's own check (``ProbePlanner.check_plan``, the one
       ``diagrams.survey.build_survey`` runs before the run and refuses on) on what is left,
       with the run's configuration and start pose: a probe it refuses (an IK branch switch)
       or finds unreachable is dropped with its sentence, until it passes.

    Returns a :class:`PlanVerdict`; raises InputError when no probe is left (naming the first
    reason)."""
    cfg = controller_config(scenario)
    geo = module_geometry(scenario)
    q0 = np.asarray(scenario.servo.q0 if q0 is None else q0, float)
    if surface is None:
        surface = OnObject(station_surface(scenario))
    press = max(0.002, geo.compression_m_per_kPa * cfg.max_excess_kPa)
    table, safe = cfg.table_z_m, cfg.safe_z_m
    x0, y0, x1, y1 = (float(v) for v in scenario.survey.region)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    kept, dropped, notes = [], [], []
    q, p = q0, fk_p_WT(q0, P_EF)
    hits = arm_hits(surface, q0)
    if hits and scenario.surface.mesh:      # the object over the arm itself: lay it elsewhere
        box, depth = hits[0]
        what = (" (the arm's base, on the table in every pose)" if box == "link1" else
                " (the arm's turntable, on its base in every pose)" if box in GROUNDED_BOXES
                else "")
        raise input_error(f"the mesh overlaps the arm: {box}{what} would meet the object "
                          f"({1e3 * depth:.0f} mm deep with its "
                          f"{1e3 * ARM_CLEARANCE:.0f} mm clearance)"
                          + ("" if what else " in the start pose servo.q0"),
                          where=f"--surface-mesh {Path(scenario.surface.mesh).name}",
                          fix=placement_advice(scenario))

    def attempt(tg):
        if not unknown and touch_heights(surface, tg.x, tg.y, table_z=table)[1] <= floor:
            return ("table", "its pad would land on the table", 0.0), None, None
        try:
            return probe_hit(surface, tg, p, q, safe, table_z=table, press_m=press)
        except UnreachableError as e:
            return ("reach", str(e), 0.0), None, None

    floor = cfg.table_z_m + cfg.table_clearance_m
    unknown = getattr(surface, "unknown_object", False)
    for tg in plan:
        if not unknown and touch_heights(surface, tg.x, tg.y, table_z=table)[1] <= floor:
            dropped.append((tg, f"plan check: {_probe_name(tg)} dropped before motion: its pad "
                                f"lands on the table, beside the object, and the descent stops "
                                f"{1e3 * cfg.table_clearance_m:.0f} mm above the table (it "
                                f"would be a miss)"))
            notes.append(dropped[-1][1])
            continue
        hit, above, qa = attempt(tg)
        if hit is None:
            kept.append(tg)
            p, q = above, qa
            continue
        moved = None
        others = [(o.x, o.y) for o in plan if o is not tg] + [(o.x, o.y) for o in kept]
        for step in INWARD_STEPS_M:
            for cand in _inward(tg, cx, cy, step):
                if any(math.hypot(cand.x - ox, cand.y - oy) < DUPLICATE_M for ox, oy in others):
                    continue        # another probe is already there
                got, above2, qa2 = attempt(cand)
                if got is None:
                    moved = (cand, step, above2, qa2)
                    break
            if moved is not None:
                break
        label, box, depth = hit
        c = TOUCH_CLEARANCE_M if label.startswith(("the descent", "the press")) else \
            ARM_CLEARANCE
        why = (f"it is out of reach on its moves ({_why(box)})" if label == "reach" else
               f"the {box.replace('_', ' ')} would come {1e3 * (depth - c):.1f} mm into the "
               f"object or the table, or within {1e3 * c:.0f} mm of it, on {label}"
               if depth > c else
               f"the {box.replace('_', ' ')} would pass {1e3 * (c - depth):.1f} mm from the "
               f"object or the table, closer than {1e3 * c:.0f} mm, on {label}")
        if moved is not None:
            cand, step, p, q = moved
            kept.append(cand)
            notes.append(f"plan check: {_probe_name(tg)} moved {1e3 * step:.0f} mm toward the "
                         f"region's centre to ({cand.x:.4f}, {cand.y:.4f}) m: at its place "
                         f"{why}")
        else:
            dropped.append((tg, f"plan check: {_probe_name(tg)} dropped before motion: {why}, "
                                f"and moved up to {1e3 * INWARD_STEPS_M[-1]:.0f} mm toward the "
                                f"region's centre (not onto another probe) as well"))
            notes.append(dropped[-1][1])
    while kept:
        refusals, unreachable = ProbePlanner(kept, ArmProbeKinematics(), cfg, geo
                                             ).check_plan(q0)
        out = []
        for sentence in refusals + unreachable:
            for tg in kept:
                if sentence.startswith(f"probe (line {tg.line}, index {tg.index})"):
                    out.append((tg, f"plan check: dropped before motion: {sentence}"))
                    break
            else:       # the alignment pose: nothing to drop, the whole plan is refused
                raise input_error(sentence, where="survey plan (checked before the run)",
                                  fix="the probes' moves must stay on one IK branch")
        if not out:
            break
        gone = {id(tg) for tg, _ in out}
        kept = [tg for tg in kept if id(tg) not in gone]
        dropped += out
        notes += [s for _, s in out]
    if not kept:
        raise input_error(f"every one of the {len(plan)} probes is dropped by the plan check; "
                          f"the first: {dropped[0][1].removeprefix('plan check: ')}",
                          where="--region (survey.region)",
                          fix="move the region onto the middle of the object's top")
    return PlanVerdict(tuple(kept), tuple(dropped), tuple(notes))




def prepare_simulation(scenario, *, place=None, rpy_given: bool = False,
                       region_given: bool = False, safe_given: bool = False,
                       where_region: str = "scenario survey.region",
                       where_scenario: str = "scenario", log=None,
                       mesh_xyz_given: bool | None = None):
    """Everything ``palpate simulate`` does before its first simulation step, in order: lay a
    mesh without a placement on the table (palpate.app.placement.apply_placement), plan, and check
    the mesh's placement (the region kept on its top unless given), the safe height, the reach,
    a named surface's extent (likewise), the start pose (replaced by the travel pose when it is
    inside the object) and last the one plan check (:func:`check_survey_plan`: the arm against
    the object and the table on every move, the controller's own check). ``log(line)`` gets
    each line to print as soon as it is known (before a refusal). Returns the verdict's plan,
    the one to simulate; raises InputError with the fix. ``scenario`` is updated. A refusal's advice
    names only the options given (``mesh_xyz_given``: --mesh-xyz on the command line rather
    than surface.mesh_xyz in the scenario; None: either) and the one change that makes it
    run."""
    log = log or (lambda line: None)
    token = GIVEN_OPTIONS.set(_given(scenario, place=place, rpy_given=rpy_given,
                                     region_given=region_given, safe_given=safe_given,
                                     mesh_xyz_given=mesh_xyz_given))
    try:
        return _prepare(scenario, place=place, rpy_given=rpy_given, region_given=region_given,
                        safe_given=safe_given, where_region=where_region,
                        where_scenario=where_scenario, log=log)
    finally:
        GIVEN_OPTIONS.reset(token)


def _given(scenario, *, place, rpy_given, region_given, safe_given, mesh_xyz_given
           ) -> frozenset:
    """The names of the placement options and scenario keys the user gave (before palpate's
    placement fills any in)."""
    s = scenario.surface
    out = set()
    if s.mesh_xyz:
        out.add({True: "--mesh-xyz", False: "surface.mesh_xyz"}.get(
            mesh_xyz_given, "--mesh-xyz (surface.mesh_xyz)"))
    if s.centre:
        out.add("surface.centre")
    if place is not None:
        out.add("--place")
    if rpy_given:
        out.add("--mesh-rpy")
    if region_given:
        out.add("--region")
    if safe_given:
        out.add("--safe-height")
    return frozenset(out)


def _prepare(scenario, *, place, rpy_given, region_given, safe_given, where_region,
             where_scenario, log):
    for line in apply_placement(scenario, place=place, rpy_given=rpy_given,
                                region_given=region_given, safe_given=safe_given):
        log(line)
    plan = make_plan(scenario)
    region = list(scenario.survey.region)
    for line in mesh_placement(scenario, plan, region_given=region_given):
        log(line)
    if list(scenario.survey.region) != region:
        plan = make_plan(scenario)
    check_clearance(scenario, where=where_scenario)
    check_reach(scenario, plan, where=where_region)
    if not region_given:
        note = keep_region_on_surface(scenario, plan)
        if note:
            log(note)
            plan = make_plan(scenario)
            check_reach(scenario, plan, where=where_region)
    check_region_on_surface(scenario, plan, where=where_region)
    q0, note = start_pose(scenario, plan)
    if note:
        log(note)
        scenario.servo.q0 = [float(v) for v in q0]
    verdict = check_survey_plan(scenario, plan)
    for line in verdict.notes:
        log(line)
    return verdict.plan


#: The measured real-time factor of a simulated survey (README: 5.9-7.7x on 2 cores) used to say
#: how long a large grid will take on the wall clock.
SIM_REAL_TIME_FACTOR = 6.0
#: Above this many probes the command says how long the survey will take before it starts.
LARGE_SURVEY_PROBES = 100


def check_survey_size(scenario, method: str, *, where: str, hardware: bool = False
                      ) -> str | None:
    """Refuse a survey the estimator cannot take (the GP: more than
    ``palpate.app.estimate.MAX_GP_CONTACTS`` probes; it refits per contact during the survey) and
    return, for a large one, a sentence saying how long it will take (None when small)."""
    v = scenario.survey
    probes = v.lines * v.points
    if parse_method(method)[0] == "gp" and probes > MAX_GP_CONTACTS:
        raise input_error(f"a {v.lines}x{v.points} grid is {probes} probes, above the GP "
                          f"estimator's limit of {MAX_GP_CONTACTS} contacts", where=where,
                          fix="survey fewer probes, or use --method thesis-highest (linear in "
                              "the contacts)")

    if probes > MAX_CONTACTS:  # the estimate at the end would refuse them: say so first
        raise input_error(f"a {v.lines}x{v.points} grid is {probes} probes, above the limit of "
                          f"{MAX_CONTACTS} contacts one estimate takes", where=where,
                          fix=f"survey at most {MAX_CONTACTS} probes (several surveys of parts "
                              "of the region)")
    if probes <= LARGE_SURVEY_PROBES:
        return None
    budget = survey_time_budget(scenario, probes)
    wall = budget if hardware else budget / SIM_REAL_TIME_FACTOR
    how = "on the arm (real time)" if hardware else \
        f"at about {SIM_REAL_TIME_FACTOR:g}x real time"
    return (f"{probes} probes: up to {_duration(budget)} of survey time (the survey's time "
            f"budget), up to about {_duration(wall)} of wall clock {how}")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


PAD_REACH_M = 0.017
"""How far around a probe the pad and its mount can meet the object [m] (half the pad's
24 mm diagonal)."""

MM_HINT_M = 1.0
"""A mesh larger than this across [m] is most likely in millimetres."""


def surface_top(surface, region, *, n: int = 41) -> float:
    """Highest point of the surface the pad can meet over the probed ``region`` (x0, y0, x1,
    y1) [m] in W: the analytic surface over the region; a mesh over the region grown by
    ``PAD_REACH_M`` (its rims and tabs just outside still meet the pad), NaN if nothing."""
    if not hasattr(surface, "bounds"):
        return surface.height_range(n=n)[1]
    x0, y0, x1, y1 = region
    g = PAD_REACH_M
    X, Y = np.meshgrid(np.linspace(x0 - g, x1 + g, n), np.linspace(y0 - g, y1 + g, n))
    Z = np.asarray(surface.height(X, Y), float)
    return float(np.nanmax(Z)) if np.isfinite(Z).any() else float("nan")


def mesh_placement(scenario, plan, *, region_given: bool = True) -> list[str]:
    """Where a user mesh lies, as lines to print (frame W, metres): its bounding box, a hint
    when it is larger than a metre (millimetres?), a warning when it dips under the table top,
    and one naming every probe of ``plan`` that falls off the object onto the table. Refuses
    (InputError) a plan none of whose probes lands on the object, naming a region that does.
    Empty for a named analytic surface."""
    surface = station_surface(scenario)
    if not hasattr(surface, "bounds") or not scenario.surface.mesh:
        return []
    x0, y0, z0, x1, y1, z1 = surface.bounds
    table = scenario.table.top_z
    out = [f"mesh {surface.path.name}: bounding box in W x {x0:.4f}..{x1:.4f}, "
           f"y {y0:.4f}..{y1:.4f}, z {z0:.4f}..{z1:.4f} m"]
    size = max(x1 - x0, y1 - y0, z1 - z0)
    if size > MM_HINT_M:
        out.append(f"hint: the mesh is {size:.1f} m across; if its units are millimetres, "
                   f"give --mesh-scale 0.001 (scenario surface.mesh_scale)")
    if z0 < table - 1e-4:
        out.append(f"warning: the mesh reaches {1e3 * (table - z0):.1f} mm below the table top "
                   f"(z = {table:.3f} m); raise it with --mesh-xyz (surface.mesh_xyz)")
    off = []
    for tg in plan:
        z = float(np.asarray(surface.height(tg.x, tg.y), float).reshape(-1)[0])
        if not np.isfinite(z) or z <= table + 1e-3:
            off.append(tg)
    if off and len(off) == len(plan):
        got = suggest_region(surface, table)
        if got is not None:
            (a, b, c, d), safe = got
            fix = (f"give --region {a:.3f},{b:.3f},{c:.3f},{d:.3f} --safe-height {safe:.3f} "
                   f"(the largest part of its top the pad reaches), or drop --mesh-xyz to let "
                   f"palpate place the object")
        else:
            fix = placement_advice(scenario)
        raise input_error(f"none of the {len(plan)} probes lands on the object (bounding box "
                          f"x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f}, z {z0:.3f}..{z1:.3f} m)",
                          where="--region (survey.region)", fix=fix)
    if off and not region_given:
        kept = _region_on_top(scenario, surface)
        if kept is not None:
            before = ", ".join(f"{v:.3f}" for v in scenario.survey.region)
            scenario.survey.region = [float(v) for v in kept]
            out.append(f"region: {len(off)} of {len(plan)} probes of the region {before} would "
                       f"fall off the object onto the table; the region is kept on the "
                       f"object's top: {', '.join(f'{v:.3f}' for v in kept)} (give --region "
                       f"to survey the table beside it too)")
            return out
    if off:
        names = ", ".join(f"(line {tg.line}, index {tg.index}) at ({tg.x:.3f}, {tg.y:.3f})"
                          for tg in off)
        out.append(f"warning: {len(off)} of {len(plan)} probes fall off the object onto the "
                   f"table: {names} (the plan check below moves or drops each the arm cannot probe "
                   f"cleanly); "
                   f"to survey the object's top only, move --region onto it (x "
                   f"{x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f})")
    return out


def _region_on_top(scenario, surface):
    """The scenario's region kept on the object's top (frame W, metres): its overlap with the
    largest reachable rectangle of the top the pad lands on whole
    (palpate.app.placement.suggest_region) when that overlap is at least a pad across each way,
    else that rectangle itself; None when the top has none."""
    got = suggest_region(surface, scenario.table.top_z)
    if got is None:
        return None
    (a, b, c, d), _ = got
    x0, y0, x1, y1 = (float(v) for v in scenario.survey.region)
    lo_x, lo_y, hi_x, hi_y = max(a, x0), max(b, y0), min(c, x1), min(d, y1)
    if hi_x - lo_x >= PAD_SIZE[0] and hi_y - lo_y >= PAD_SIZE[1]:
        return (lo_x, lo_y, hi_x, hi_y)
    return (a, b, c, d)


def start_pose(scenario, plan, *, clearance: float = CLEARANCE_M):
    """Check the start pose ``servo.q0`` against the object (frame W, metres).

    Returns ``(q0, note)``: ``note`` is None when the pad face at ``q0`` (forward kinematics)
    is at least ``clearance`` above the object under and around it (``PAD_REACH_M``);
    otherwise ``q0`` is the travel-height pose above the first probe (the face centre at
    ``survey.safe_height_m`` over it, pointing down) and ``note`` says why and names the
    scenario fix."""
    q0 = np.asarray(scenario.servo.q0, float)
    X = fk_X_WE(q0)
    p_F = X[:3, 3] + X[:3, :3] @ np.asarray(P_EF, float)
    surface = station_surface(scenario)
    g = PAD_REACH_M
    X_, Y_ = np.meshgrid(np.linspace(p_F[0] - g, p_F[0] + g, 9),
                         np.linspace(p_F[1] - g, p_F[1] + g, 9))
    Z = np.asarray(surface.height(X_, Y_), float)
    if hasattr(surface, "bounds"):
        inside = np.isfinite(Z)
    else:   # an analytic surface exists over its region only (the formulas run on outside)
        inside = surface.contains(X_, Y_)
    top = float(np.max(Z[inside])) if np.any(inside) else -np.inf
    if p_F[2] >= top + clearance:
        return q0, None
    first = plan[0]
    z = scenario.table.top_z + scenario.survey.safe_height_m
    q = solve_probe_ik((first.x, first.y, z), p_ET=P_EF, q_current=q0)
    values = ", ".join(f"{v:.3f}" for v in q)
    return q, (f"start pose: servo.q0 puts the pad face at z = {p_F[2]:.3f} m, within "
               f"{1e3 * clearance:.0f} mm of the object (top {top:.3f} m) under it; starting "
               f"from the travel height above the first probe instead (set servo.q0 to "
               f"[{values}] in the scenario to start there explicitly)")
