"""Timed straight-line paths of the pad face and the surface prediction of the probe controller
(issue 15: a probe as fast as the arm and the pad allow).

- :class:`PathMove`: a polyline of the face centre F in W traversed by one time law over its
  whole length (start and end at rest): the time-optimal one under per-joint speed and
  acceleration bounds over the path sampled in joint space (``systems/joint_timing.py``, issue
  23: a share of the XM430's Profile Velocity / Profile Acceleration, so the servos' own
  profile follows it anywhere in the reach), or a plain :class:`Trapezoid` along the path
  (no joint bounds).
- :func:`predict_surface`: the height the surface estimate (the survey's Gaussian process,
  ``systems/gp_surface.py``, with slope observations) predicts at a target from the contacts so
  far, and its posterior standard deviation.  The hyperparameters are fixed physical priors
  (:data:`PREDICT_HYPER`) instead of the estimator's marginal-likelihood search, which costs
  0.3-4 s per fit on this machine against about 1 ms here; the prediction only places the end
  of the fast approach.

Frames: W (base), metres, seconds.  Pure numpy; no Drake.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from palpate.systems.gp_surface import GPHyper, fit_gp_surface


@dataclasses.dataclass(frozen=True)
class Trapezoid:
    """Arc length s(t) over [0, length] with |ds/dt| <= v and |d2s/dt2| <= a, at rest at both
    ends (a triangle when the length is too short to reach v; ``a = inf``: constant speed)."""

    length: float
    v: float
    a: float

    @property
    def t_acc(self) -> float:
        """Duration of the acceleration (and of the deceleration) [s]."""
        if math.isinf(self.a):
            return 0.0
        return self.v_peak / self.a

    @property
    def v_peak(self) -> float:
        if math.isinf(self.a):
            return self.v
        return min(self.v, math.sqrt(self.a * self.length))

    @property
    def duration(self) -> float:
        if self.length <= 0.0:
            return 0.0
        vp, ta = self.v_peak, self.t_acc
        return 2.0 * ta + (self.length - vp * ta) / vp

    def s_at(self, t: float) -> float:
        """Arc length covered after t [s] (clamped to [0, length])."""
        T = self.duration
        if t <= 0.0 or T <= 0.0:
            return 0.0 if T > 0.0 else self.length
        if t >= T:
            return self.length
        vp, ta = self.v_peak, self.t_acc
        if t < ta:
            return 0.5 * self.a * t * t
        if t > T - ta:
            r = T - t
            return self.length - 0.5 * self.a * r * r
        return 0.5 * vp * ta + vp * (t - ta)


@dataclasses.dataclass(frozen=True)
class PathMove:
    """A polyline of F (W, metres) started at ``t0`` [s], timed by one time law (a
    :class:`Trapezoid` or a :class:`~palpate.systems.joint_timing.TimeLaw`: anything with
    ``duration`` and ``s_at(t)``, the arc length reached t seconds after the start)."""

    points: tuple                 # (n+1) points p_WF (3,)
    cum: tuple                    # arc length at each point [m]
    timing: object
    t0: float
    # The joints along a smooth path (issue 23): a C2 cubic spline of the joint positions
    # [rad] over arc length [m] through the samples the time law was computed on, or None.
    q_spline: object = None

    @staticmethod
    def make(points: Sequence, t0: float, v: float, a: float) -> "PathMove":
        """Timed by one trapezoid of speed ``v`` and acceleration ``a`` along the path."""
        pts, cum = PathMove._arc(points)
        return PathMove(pts, cum, Trapezoid(cum[-1], float(v), float(a)), float(t0))

    @staticmethod
    def timed(points: Sequence, t0: float, law, q_table=None) -> "PathMove":
        """Timed by ``law`` (its length must be the polyline's); ``q_table`` = (arc lengths,
        joint positions) of the samples of a smooth path the law was computed on (see
        :meth:`q_at`)."""
        pts, cum = PathMove._arc(points)
        spline = None
        if q_table is not None:
            spline = CubicSpline(np.asarray(q_table[0], float), np.asarray(q_table[1], float),
                                 axis=0)
        return PathMove(pts, cum, law, float(t0), spline)

    @staticmethod
    def _arc(points: Sequence) -> tuple[tuple, tuple]:
        pts = tuple(np.asarray(p, float) for p in points)
        cum = [0.0]
        for p, q in zip(pts[:-1], pts[1:]):
            cum.append(cum[-1] + float(np.linalg.norm(q - p)))
        return pts, tuple(cum)

    @property
    def end_time(self) -> float:
        return self.t0 + self.timing.duration

    def at(self, t: float) -> tuple[np.ndarray, int, bool]:
        """(p_WF at t, index of the segment it is on, whether the path is finished)."""
        s = self.timing.s_at(t - self.t0)
        finished = t - self.t0 >= self.timing.duration
        if finished or len(self.points) < 2:
            return self.points[-1], max(len(self.points) - 2, 0), True
        # The segment i with cum[i] < s <= cum[i + 1] (the first one at s = 0).
        i = min(max(bisect.bisect_left(self.cum, s) - 1, 0), len(self.cum) - 2)
        seg = self.cum[i + 1] - self.cum[i]
        w = 0.0 if seg <= 0.0 else (s - self.cum[i]) / seg
        return self.points[i] + w * (self.points[i + 1] - self.points[i]), i, False

    def q_at(self, t: float) -> np.ndarray | None:
        """The joint positions [rad] at t on a smooth path: its C2 spline through the joints
        of its samples (so the commands' second differences see the curve's own curvature, not
        the kinks of a polyline through the samples); None without one (straight segments are
        solved on their line)."""
        if self.q_spline is None:
            return None
        s = min(max(self.timing.s_at(t - self.t0), 0.0), self.timing.length)
        return np.asarray(self.q_spline(s), float)


PREDICT_HYPER = GPHyper(length_m=0.025, signal_m=0.005, sigma_p_m=3e-4, sigma_n_rad=0.03)
"""Fixed GP priors of the approach prediction: a 25 mm length scale (about the pad's size and twice
the 5x5 probe spacing), a 5 mm signal about the contacts' mean plane, the recorded points' 0.3 mm
scatter about the true tangent plane and a 1.7 deg normal noise (docs/survey.md)."""


def fit_predictor(contacts, hyper: GPHyper = PREDICT_HYPER):
    """The approach predictor: the survey's GP over the recorded contacts (positions and
    normals, frame W) with the fixed priors; needs at least 2 contacts."""
    p = np.array([c.p_W for c in contacts], float).reshape(-1, 3)
    n = np.array([c.n_W for c in contacts], float).reshape(-1, 3)
    return fit_gp_surface(p, n, hyper=hyper)


def footprint(x: float, y: float, half_width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the pad face's centre, corners and edge midpoints when its centre is at (x, y)
    [m, W] (the face hangs level and square to the axes within its yaw: a disc of the
    half-diagonal covers it; the 9 points sample it)."""
    o = np.array([-half_width_m, 0.0, half_width_m])
    gx, gy = np.meshgrid(o, o)
    return x + gx.ravel(), y + gy.ravel()


def predict_under_pad(gp, x: float, y: float, half_width_m: float) -> tuple[float, float, float]:
    """(highest predicted z under the pad face [m], the std at the face centre [m], the
    highest mean + 3 std under the face [m]) with the face centre at (x, y): a level pad first
    touches the highest point under it."""
    xs, ys = footprint(x, y, half_width_m)
    z, sd = gp.height_and_std(xs, ys)
    return float(np.max(z)), float(sd[len(sd) // 2]), float(np.max(z + 3.0 * sd))


def predict_surface(contacts, x: float, y: float,
                    hyper: GPHyper = PREDICT_HYPER) -> tuple[float, float]:
    """(predicted z_W [m], its posterior std [m]) of the surface at the point (x, y) from the
    recorded contacts (positions and normals, frame W); needs at least 2 contacts."""
    z, s = fit_predictor(contacts, hyper).height_and_std(np.array([x]), np.array([y]))
    return float(z[0]), float(s[0])
