"""Time-optimal timing of a sampled path under per-coordinate speed and acceleration bounds
(issue 23: moves the servos can follow anywhere the arm reaches).

A move of the probe keeps its Cartesian path (a polyline of the face centre F in W); what is
chosen here is only *when* the arm is where along it.  The path is sampled at arc lengths
``s_0 = 0 < s_1 < ... < s_N`` [m] with the joint positions ``q_i`` (n,) there (IK of the
samples).  With the path speed ``sdot`` and acceleration ``sddot`` every joint moves at
``qdot_j = q'_j sdot`` and accelerates at ``qddot_j = q'_j sddot + q''_j sdot^2``
(``q' = dq/ds``, ``q'' = d2q/ds2``, by finite differences of the samples).  Each coordinate j
(the joints, and the arc length itself for a Cartesian cap) has bounds ``|qdot_j| <= v_j`` and
``|qddot_j| <= a_j``.

The fastest timing that keeps them is found on ``x = sdot^2`` (the phase plane) by the
classical forward/backward pass (Bobrow, Dubowsky and Gibson 1985; the same answer as TOPP-RA
on a fine grid):

1. the speed limit curve ``x_max(s_i)``: the largest x for which the velocity bounds hold and
   some acceleration is still feasible (the acceleration bounds are linear in (sddot, x), so
   this is a small set of linear inequalities, solved exactly);
2. forward: from rest, accelerate as hard as the bounds allow, ``x_{i+1} = x_i + 2 ds u_max``,
   never above ``x_max``;
3. backward: from rest at the end, the hardest feasible deceleration, run in reverse;
4. ``x = min(forward, backward)``; on each interval the path acceleration is constant,
   ``u_i = (x_{i+1} - x_i) / (2 ds_i)``, and ``t_{i+1} - t_i = 2 ds_i / (sdot_i + sdot_{i+1})``.

:class:`TimeLaw` holds the result and evaluates ``s(t)`` exactly (constant acceleration per
interval).  Pure numpy; frames do not enter (s in metres, q in radians, t in seconds).

Why ours and not Drake's ``pydrake.multibody.optimization.Toppra`` (issue 38, measured on the
30 moves of the default 3x3 survey, CPU at load ~16, ``python bench/bench_timing.py --moves``):
Toppra on our samples as its grid gives moves 3.9 % longer in all (straight moves +0.7 %
median, smooth hops +5.5 % median, +7.6 % max) at 7.8 ms per move against our 2.3 ms; on its
own ``CalcGridPoints`` grid it solves 26 of the 30 moves, +3.1 % longer, at 29 ms per move. The
tolerance set for adopting it was the same durations within 1 % at no more compute; it misses
both, so this law stays (both bound the joints at their grid points only: on a spline of the
samples the peak acceleration reads 1.22x the limit here, 1.15-2.16x with Toppra).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Sequence

import numpy as np

from palpate.errors import input_error


@dataclasses.dataclass(frozen=True)
class TimeLaw:
    """Arc length over time: grid ``s`` [m] passed at times ``t`` [s] with path speed ``sdot``
    [m/s]; the path acceleration is constant between grid points."""

    s: tuple
    t: tuple
    sdot: tuple

    @property
    def length(self) -> float:
        return float(self.s[-1]) if self.s else 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if self.t else 0.0

    def _segment(self, tau: float) -> tuple[int, float]:
        i = min(max(bisect.bisect_right(self.t, tau) - 1, 0), len(self.t) - 2)
        return i, tau - self.t[i]

    def s_at(self, tau: float) -> float:
        """Arc length reached ``tau`` seconds after the start (clamped to [0, length])."""
        if len(self.s) < 2 or tau >= self.duration:
            return self.length
        if tau <= 0.0:
            return 0.0
        i, dt = self._segment(tau)
        span = self.t[i + 1] - self.t[i]
        v0, v1 = self.sdot[i], self.sdot[i + 1]
        u = (v1 - v0) / span if span > 0 else 0.0
        return min(self.s[i] + v0 * dt + 0.5 * u * dt * dt, self.s[i + 1])

    def sdot_at(self, tau: float) -> float:
        """Path speed [m/s] at ``tau`` seconds after the start (0 outside the move)."""
        if len(self.s) < 2 or tau <= 0.0 or tau >= self.duration:
            return 0.0 if len(self.s) < 2 or tau >= self.duration else float(self.sdot[0])
        i, dt = self._segment(tau)
        span = self.t[i + 1] - self.t[i]
        return self.sdot[i] + (self.sdot[i + 1] - self.sdot[i]) * (dt / span if span else 0.0)


def path_derivatives(q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q' at the samples (N, n), q'' at the samples (N, n), the intervals' slopes (N-1, n)) of
    the sampled path ``q`` (N, n) over arc length ``s`` (N,) by finite differences: the slope
    at a sample is the mean of its intervals', q'' their difference over the mean interval (0
    at the ends)."""
    ds = np.diff(s)
    slopes = np.diff(q, axis=0) / ds[:, None]
    d1 = np.empty_like(q)
    d2 = np.zeros_like(q)
    d1[0], d1[-1] = slopes[0], slopes[-1]
    if len(s) > 2:
        d1[1:-1] = 0.5 * (slopes[:-1] + slopes[1:])
        d2[1:-1] = (slopes[1:] - slopes[:-1]) / (0.5 * (ds[:-1] + ds[1:]))[:, None]
    return d1, d2, slopes


def _u_range(coef: np.ndarray, const: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """(lowest, highest) u with |coef_j u + const_j| <= a_j for every j (lo > hi: none)."""
    lo, hi = -math.inf, math.inf
    for p, c, lim in zip(coef, const, a):
        if math.isinf(lim):
            continue
        if abs(p) < 1e-12:
            if abs(c) > lim:
                return math.inf, -math.inf
            continue
        b1, b2 = (-lim - c) / p, (lim - c) / p
        if b1 > b2:
            b1, b2 = b2, b1
        lo, hi = max(lo, b1), min(hi, b2)
    return lo, hi


def _interval_u(ends, a, i: int, x: float, ds: float, forward: bool) -> tuple[float, float]:
    """The path accelerations u feasible on the interval [i, i+1] of length ds with the known
    end's x (x_i going forward, x_{i+1} backward): the bounds at the known end are explicit
    (|d1 u + d2 x| <= a) and at the other end implicit in u (x_other = x +- 2 ds u).
    ``ends[i]`` = (d1, d2 at the interval's start, d1, d2 at its end)."""
    d1a, d2a, d1b, d2b = ends[i]
    if forward:
        lo1, hi1 = _u_range(d1a, d2a * x, a)
        lo2, hi2 = _u_range(d1b + 2.0 * ds * d2b, d2b * x, a)
    else:
        lo1, hi1 = _u_range(d1b, d2b * x, a)
        lo2, hi2 = _u_range(d1a - 2.0 * ds * d2a, d2a * x, a)
    return max(lo1, lo2), min(hi1, hi2)


def _accel_limit_x(d1: np.ndarray, d2: np.ndarray, a: np.ndarray) -> float:
    """The largest x = sdot^2 at which some path acceleration keeps every |qddot_j| <= a_j
    (the bounds are linear in (u, x): pairwise intersections, and |d2_j| x <= a_j where the
    path does not move joint j)."""
    best = math.inf
    lows, highs = [], []
    for p, c, lim in zip(d1, d2, a):
        if math.isinf(lim):
            continue
        if abs(p) < 1e-12:
            if abs(c) > 0:
                best = min(best, lim / abs(c))
            continue
        # u >= (-lim - c x)/p and u <= (lim - c x)/p for p > 0 (swapped for p < 0): each bound
        # is alpha + beta x.
        ap = abs(p)
        lows.append((-lim / ap, -c / p))
        highs.append((lim / ap, -c / p))
    for al, bl in lows:
        for ah, bh in highs:
            if bl - bh > 1e-15:
                best = min(best, (ah - al) / (bl - bh))
    return max(best, 0.0)


def time_optimal(q: Sequence, s: Sequence, v_max: Sequence[float], a_max: Sequence[float],
                 *, sdot_start: float = 0.0, sdot_end: float = 0.0,
                 stops: Sequence[int] = ()) -> TimeLaw:
    """The fastest :class:`TimeLaw` along the sampled path ``q`` (N, n) at arc lengths ``s``
    (N,), strictly increasing, with every coordinate j within ``|qdot_j| <= v_max[j]`` and
    ``|qddot_j| <= a_max[j]`` (``inf``: unbounded), starting and ending at the given path
    speeds (rest by default) and at rest at the sample indices ``stops`` (the corners of a
    polyline: a kink in the path is a jump of every joint's velocity unless the path stops
    there).  Raises InputError on a malformed path or non-positive bounds."""
    q = np.asarray(q, float)
    s = np.asarray(s, float).ravel()
    if q.ndim == 1:
        q = q[:, None]
    v = np.asarray(v_max, float).ravel()
    a = np.asarray(a_max, float).ravel()
    n_pts = len(s)
    if q.shape[0] != n_pts or v.size != q.shape[1] or a.size != q.shape[1]:
        raise input_error(f"path of shape {q.shape} with {n_pts} arc lengths and {v.size}/"
                          f"{a.size} bounds", where="time_optimal",
                          fix="give one arc length per sample and one bound per coordinate")
    if n_pts < 2 or np.any(np.diff(s) <= 0):
        raise input_error("arc lengths not strictly increasing", where="time_optimal",
                          fix="sample the path at distinct, increasing arc lengths")
    if np.any(~(v > 0)) or np.any(~(a > 0)):
        raise input_error(f"bounds v_max={v.tolist()} a_max={a.tolist()}",
                          where="time_optimal", fix="every bound must be > 0 (inf: none)")
    d1, d2, slopes = path_derivatives(q, s)
    ds = np.diff(s)
    # 1. The speed limit curve: velocity bounds (both adjacent intervals' slopes) and the
    # largest x that still admits a feasible acceleration.
    x_max = np.full(n_pts, math.inf)
    rate = np.zeros_like(q)
    rate[:-1] = np.abs(slopes)
    rate[1:] = np.maximum(rate[1:], np.abs(slopes))
    with np.errstate(divide="ignore"):
        vel = np.where(rate > 1e-12, (v[None, :] / np.where(rate > 1e-12, rate, 1.0)) ** 2,
                       math.inf)
    x_max = np.minimum(x_max, vel.min(axis=1))
    for i in range(n_pts):
        x_max[i] = min(x_max[i], _accel_limit_x(d1[i], d2[i], a))
    # The derivatives at each interval's ends: the sample's (central) ones, except at a stop,
    # where the path is at rest and each side has its own slope (no curvature term).
    stop_set = {int(i) for i in stops}
    for i in stop_set:
        x_max[i] = 0.0
    zero = np.zeros(q.shape[1])
    ends = [((slopes[i], zero) if i in stop_set else (d1[i], d2[i]))
            + ((slopes[i], zero) if i + 1 in stop_set else (d1[i + 1], d2[i + 1]))
            for i in range(n_pts - 1)]
    if not np.all(np.isfinite(x_max)):
        raise input_error("the path has no speed bound", where="time_optimal",
                          fix="bound the speed of at least one moving coordinate")
    # 2. Forward pass (as hard as allowed), 3. backward pass (the hardest braking), 4. min.
    fwd = np.empty(n_pts)
    fwd[0] = min(sdot_start ** 2, x_max[0])
    for i in range(n_pts - 1):
        lo, hi = _interval_u(ends, a, i, fwd[i], ds[i], True)
        hi = max(hi, lo) if math.isfinite(lo) else hi
        fwd[i + 1] = min(max(fwd[i] + 2.0 * ds[i] * hi, 0.0), x_max[i + 1])
    bwd = np.empty(n_pts)
    bwd[-1] = min(sdot_end ** 2, x_max[-1], fwd[-1])
    for i in range(n_pts - 2, -1, -1):
        lo, hi = _interval_u(ends, a, i, bwd[i + 1], ds[i], False)
        lo = min(lo, hi) if math.isfinite(hi) else lo
        bwd[i] = min(max(bwd[i + 1] - 2.0 * ds[i] * lo, 0.0), x_max[i], fwd[i])
    sdot = np.sqrt(np.maximum(bwd, 0.0))
    t = [0.0]
    for i in range(n_pts - 1):
        mean = sdot[i] + sdot[i + 1]
        if mean <= 0.0:
            raise input_error(f"the path cannot move between s = {s[i]:.4f} and "
                              f"{s[i + 1]:.4f} m", where="time_optimal",
                              fix="sample the path more finely (both ends at rest)")
        t.append(t[-1] + 2.0 * ds[i] / mean)
    return TimeLaw(tuple(float(x) for x in s), tuple(t), tuple(float(x) for x in sdot))


def corner_stops(points: np.ndarray, corners: Sequence[int], max_turn_rad: float = 0.02
                 ) -> list[int]:
    """The corners (sample indices) where the polyline turns by more than ``max_turn_rad``:
    the path must come to rest there (see :func:`time_optimal`)."""
    out = []
    for a, b, c in zip(corners[:-2], corners[1:-1], corners[2:]):
        u, w = points[b] - points[a], points[c] - points[b]
        cos = float(np.dot(u, w) / (np.linalg.norm(u) * np.linalg.norm(w)))
        if math.acos(max(-1.0, min(1.0, cos))) > max_turn_rad:
            out.append(b)
    return out


def sample_polyline(points: Sequence, spacing_m: float, min_per_segment: int = 4
                    ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(samples p (N, 3), their arc lengths s (N,), the sample index of each corner) of the
    polyline ``points`` (W, metres): every corner is a sample and each segment is cut into
    intervals of at most ``spacing_m`` (and at least ``min_per_segment`` of them, so a short
    segment from rest to rest can still be timed).  Zero-length segments are dropped."""
    pts = [np.asarray(p, float) for p in points]
    out, arc, corners = [pts[0]], [0.0], [0]
    for p, q in zip(pts[:-1], pts[1:]):
        d = q - p
        length = float(np.linalg.norm(d))
        if length <= 1e-12:
            continue
        k = max(min_per_segment, int(math.ceil(length / spacing_m)))
        for j in range(1, k + 1):
            out.append(p + d * (j / k))
            arc.append(arc[-1] + length / k)
        corners.append(len(out) - 1)
    return np.array(out), np.array(arc), corners


def _bezier_z(t, z0: float, z1: float, zc0: float, zc1: float):
    return ((1 - t) ** 3) * z0 + 3 * ((1 - t) ** 2) * t * zc0 + 3 * (1 - t) * t * t * zc1 \
        + (t ** 3) * z1


def hop_curve(p0: Sequence, p1: Sequence, zc0: float, zc1: float, spacing_m: float,
              max_turn_rad: float = 0.1) -> np.ndarray:
    """Samples (N, 3) of the smooth hop from ``p0`` to ``p1`` (W, metres; both ends included):
    the cubic Bezier with control points ``p0``, ``p0`` raised to ``zc0``, ``p1`` raised to
    ``zc1``, ``p1``.  It leaves ``p0`` straight up and arrives at ``p1`` straight down, its
    (x, y) runs along the straight line between them (the fraction 3 t^2 - 2 t^3 of the way at
    the curve's parameter t, :func:`hop_height`), and it is sampled so that each chord is at
    most ``spacing_m`` long and turns at most ``max_turn_rad`` from the last (uniform in the
    larger of arc length over the spacing and turning over the largest turn, so the spacing
    shrinks smoothly where it bends and its finite differences see its curvature).  Raises
    InputError when a control point is not above its end or (x, y) does not move (the curve
    would turn back on itself)."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    if not (zc0 > a[2] and zc1 > b[2]) or math.hypot(*(b[:2] - a[:2])) < 1e-4:
        raise input_error(f"hop from {np.round(a, 4)} to {np.round(b, 4)} m with control heights "
                          f"{zc0:.4f}, {zc1:.4f} m", where="hop_curve",
                          fix="give ends at different (x, y), each below its control height")
    t = np.linspace(0.0, 1.0, 401)[:, None]
    frac = 3 * t * t - 2 * t ** 3
    dense = a + frac * (b - a)
    dense[:, 2] = _bezier_z(t[:, 0], a[2], b[2], zc0, zc1)
    # Sample uniformly in the larger of arc length / spacing and turning / max_turn (summed
    # along the dense curve): the spacing shrinks smoothly where the curve turns.
    step = np.diff(dense, axis=0)
    ds = np.linalg.norm(step, axis=1)
    u = step / np.maximum(ds, 1e-15)[:, None]
    bend = np.r_[0.0, np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1.0, 1.0))]
    budget = np.r_[0.0, np.cumsum(np.maximum(ds / spacing_m, bend / max_turn_rad))]
    n = max(2, int(math.ceil(budget[-1])))
    k = np.linspace(0.0, budget[-1], n + 1)
    return np.stack([np.interp(k, budget, dense[:, j]) for j in range(3)], axis=1)


def hop_height(f, z0: float, z1: float, zc0: float, zc1: float) -> np.ndarray:
    """Height [m] of the :func:`hop_curve` from height ``z0`` to ``z1`` (control heights
    ``zc0``, ``zc1``) where its (x, y) has covered the fraction ``f`` (0..1) of the way."""
    t = np.linspace(0.0, 1.0, 401)
    return np.interp(np.asarray(f, float), 3 * t * t - 2 * t ** 3,
                     _bezier_z(t, z0, z1, zc0, zc1))


__all__ = ["TimeLaw", "corner_stops", "hop_curve", "hop_height", "path_derivatives",
           "sample_polyline", "time_optimal"]
