"""The probe plan of a survey: lines of points over a rectangular region of the base frame W.

Thesis chapter 5: "Points are collected as lines on the surfaces and each surface contains more
than one such line"; a patch takes two neighbouring points of one line and the two beside them on
the next line (5 lines x 5 points give 16 patches).  Here line ``l`` runs along x_W at constant
``y_l`` (the direction of the thesis's x-z translation plots, fig 5.6) and point ``index`` ``p``
sits at ``x_p``; lines are evenly spaced over [y0, y1] and points over [x0, x1].  Metres, frame W.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from palpate.errors import input_error


@dataclasses.dataclass(frozen=True)
class ProbeTarget:
    """One planned probe: its place in the survey and its (x, y) in W [m]; ``pitch`` [rad] tilts
    the pad by the wrist from the survey's pointing-down approach (positive: the face's low
    edge away from the arm; issue 33's pitched follow-ups), ``origin`` says why an added probe
    was planned ("" for the grid's)."""

    line: int
    index: int
    x: float
    y: float
    pitch: float = 0.0
    origin: str = ""


def parse_grid(text: str, *, where: str = "--grid", minimum: int = 2) -> tuple[int, int]:
    """Parse ``"LxP"`` (lines x points per line), e.g. ``"5x5"``; both at least ``minimum``."""
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        lines, points = (int(p) for p in parts)
    except ValueError:
        raise input_error(f"{text!r} is not LINESxPOINTS", where=where,
                          fix="write two whole numbers joined by x, e.g. 5x5") from None
    if lines < minimum or points < minimum:
        raise input_error(f"{text!r} has fewer than {minimum} lines or {minimum} points per "
                          "line", where=where,
                          fix="a surface patch needs at least 2x2 probes; use e.g. 2x2 or 5x5"
                          if minimum == 2 else f"use at least {minimum}x{minimum}")
    if lines * points > 10_000:
        raise input_error(f"{text!r} asks for {lines * points} probes", where=where,
                          fix="use at most 10000 probes")
    return lines, points


def parse_region(text: str, *, where: str = "--region") -> tuple[float, float, float, float]:
    """Parse ``"X0,Y0,X1,Y1"`` in metres (frame W); requires X0 < X1 and Y0 < Y1."""
    return as_region(str(text).split(","), what=repr(text), where=where,
                     fix="write X0,Y0,X1,Y1 in metres, e.g. 0.12,-0.04,0.20,0.04")


def as_region(values, *, what: str, where: str, fix: str) -> tuple[float, float, float, float]:
    """``values`` as a region (x0, y0, x1, y1) in W [m]: four finite numbers with x0 < x1 and
    y0 < y1, or an InputError naming ``what`` was given and the ``fix``."""
    try:
        region = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise input_error(f"{what} is not four numbers", where=where, fix=fix) from None
    if len(region) != 4 or not all(np.isfinite(region)):
        raise input_error(f"{what} is not four finite numbers", where=where, fix=fix)
    check_region(region, where=where)
    return region


def check_region(region, *, where: str) -> None:
    x0, y0, x1, y1 = region
    if not (x0 < x1 and y0 < y1):
        raise input_error(f"region {tuple(region)} is empty or reversed", where=where,
                          fix="give X0 < X1 and Y0 < Y1 (metres, base frame)")


def plan_lines(region, lines: int, points: int, *, serpentine: bool = False) -> list[ProbeTarget]:
    """Probe targets in the order they are visited.

    Args:
        region: (x0, y0, x1, y1) in W [m].
        lines, points: the grid (lines along x at constant y; points per line).
        serpentine: visit every other line backwards (shorter moves); ``index`` always counts
            along +x so the estimator sees the same grid either way.
    """
    check_region(region, where="survey region")
    if lines < 2 or points < 2:
        raise input_error(f"grid {lines}x{points} is smaller than 2x2", where="survey grid",
                          fix="use at least 2 lines of 2 points")
    x0, y0, x1, y1 = (float(v) for v in region)
    xs = np.linspace(x0, x1, points)
    ys = np.linspace(y0, y1, lines)
    plan = []
    for l, y in enumerate(ys):
        order = range(points - 1, -1, -1) if serpentine and l % 2 else range(points)
        plan.extend(ProbeTarget(l, p, float(xs[p]), float(y)) for p in order)
    return plan
