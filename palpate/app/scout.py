"""Scouting an unknown object before a survey on the real arm (``palpate deploy --scout``).

Frame W, metres. On the arm nothing says how tall the object is: the scout first touches the
region's centre and its four corners from a high travel height (the highest from which the pad,
facing down, reaches every one of them down to the controller's floor), with the same probe
controller, contact detector and safeties as the survey. From those contacts it takes the
object's top, sets the survey's safe height to clear it, and checks that the object lies under
every scouting point (a touch at the table's height, or no touch at all, means the region
leaves the object) before the grid is run.
"""

from __future__ import annotations

import copy
import math

from palpate.app.placement import CLEARANCE_M
from palpate.app.reach import FLOOR_CLEARANCE_M, max_reach_height, mm_down, mm_up, reach_radii
from palpate.errors import input_error
from palpate.models.arm import P_BASE_JOINT1
from palpate.systems.survey_plan import ProbeTarget

SCOUT_MARGIN_M = 0.01
"""Added to the clearance over the highest scouting contact [m]: the object may rise between
the five points the scout touched (a taller bump still meets the detector and its safeties)."""
TABLE_TOUCH_M = 0.002
"""A scouting contact this close to the table top [m] touched the table, not the object."""


def scout_targets(region):
    """The centre of ``region`` (x0, y0, x1, y1) [m, W] then its corners, as probe targets
    (line 0, indices 0-4), in a short visiting order."""
    x0, y0, x1, y1 = (float(v) for v in region)
    pts = [(0.5 * (x0 + x1), 0.5 * (y0 + y1)), (x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [ProbeTarget(0, i, x, y) for i, (x, y) in enumerate(pts)]


def scout_height(scenario, targets) -> float:
    """The highest travel height above the table [m] (5 mm steps down from the arm's highest,
    palpate.app.reach.max_reach_height) from which the face, pointing down, reaches every target
    down to the controller's floor. Raises InputError if none does."""

    table = scenario.table.top_z
    floor = table + FLOOR_CLEARANCE_M
    z = max_reach_height(table)
    dx = [t.x - P_BASE_JOINT1[0] for t in targets]
    dy = [t.y - P_BASE_JOINT1[1] for t in targets]
    r = [math.hypot(a, b) for a, b in zip(dx, dy)]
    while z > floor + 0.02:
        radii = [reach_radii(floor, z, math.atan2(b, a)) for a, b in zip(dx, dy)]
        if all(ri is not None and ri[0] <= rt <= ri[1] for ri, rt in zip(radii, r)):
            return round(z - table, 3)
        z -= 0.005
    raise input_error("no travel height lets the pad reach down to every scouting point "
                      f"(the region's centre and corners, {min(r):.3f} to {max(r):.3f} m from "
                      "joint1's axis)", where="--region (survey.region)",
                      fix="choose a smaller region nearer the arm (x about 0.10 to 0.17 m at "
                          "y = 0 reach down from the highest travel heights)")


def scout_scenario(scenario):
    """(scenario of the scouting run, its targets): the survey's scenario at the scout height,
    the grid replaced by the five scouting points."""
    targets = scout_targets(scenario.survey.region)
    sc = copy.deepcopy(scenario)
    sc.survey.safe_height_m = scout_height(scenario, targets)
    sc.survey.adaptive.enabled = False
    return sc, targets


def conclude(scenario, contacts, misses) -> dict:
    """Set ``scenario.survey.safe_height_m`` from the scouting contacts and return what was
    found. ``contacts``: (line, index, x, y, z) of each scouting contact [m, W]; ``misses``:
    (line, index, reason). Raises InputError naming the scouting point where the object is
    not (no contact down to the floor, or a touch of the table) with a smaller region to give;
    another miss (force limit, blocked) touched the object at a height not recorded."""
    table = scenario.table.top_z
    region = [float(v) for v in scenario.survey.region]
    targets = {t.index: t for t in scout_targets(region)}
    # A miss other than "no contact" (the force limit, a blocked or lost contact) met something
    # there: the object, of unknown height (the margin covers it, the grid's safeties too).
    empty = [m for m in misses if str(m[2]).startswith("no contact")]
    touched = [m for m in misses if not str(m[2]).startswith("no contact")]
    bad = [(targets[int(m[1])], f"found nothing ({m[2]})") for m in empty]
    bad += [(targets[int(c[1])], f"touched the table (z = {float(c[4]):.4f} m)")
            for c in contacts if float(c[4]) <= table + TABLE_TOUCH_M]
    if bad:
        x0, y0, x1, y1 = region
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        hx, hy = 0.25 * (x1 - x0), 0.25 * (y1 - y0)
        smaller = (mm_up(cx - hx), mm_up(cy - hy), mm_down(cx + hx), mm_down(cy + hy))
        where = "; ".join(f"({t.x:.3f}, {t.y:.3f}) {why}" for t, why in bad)
        raise input_error(f"scouting: the object is not under every point of the region: "
                          f"{where}", where="--region (survey.region)",
                          fix="give a region on the object, e.g. half the size about its "
                              f"centre: --region {','.join(f'{v:.3f}' for v in smaller)}")
    if not contacts:
        raise input_error("scouting recorded no contact (every touch ended in a miss: "
                          + "; ".join(f"({targets[int(m[1])].x:.3f}, {targets[int(m[1])].y:.3f})"
                                      f" {m[2]}" for m in touched) + ")",
                          where="--scout", fix="check the object is under the region and the "
                                               "pad's force limit (survey.force_limit_N), then "
                                               "scout again")
    top = max(float(c[4]) for c in contacts)
    safe = mm_up(top + CLEARANCE_M + SCOUT_MARGIN_M - table)
    before = scenario.survey.safe_height_m
    scenario.survey.safe_height_m = safe
    return {"contacts": len(contacts), "top_z_m": top, "safe_height_m": safe,
            "safe_height_before_m": before,
            "touched_without_height": [f"({targets[int(m[1])].x:.3f}, "
                                       f"{targets[int(m[1])].y:.3f}): {m[2]}" for m in touched],
            "heights_m": [round(float(c[4]), 5) for c in contacts]}


__all__ = ["SCOUT_MARGIN_M", "conclude", "scout_height", "scout_scenario", "scout_targets"]
