"""Closed-form truth surfaces: the thesis's synthetic surfaces 1-5 and a few more, in W.

Each is a height field z = base + scale * g(u, v) over a rectangle of the base frame W
(metres, table top z = 0); see :class:`AnalyticSurface`.
"""

from __future__ import annotations

import abc
import math

import numpy as np

from palpate.errors import input_error

from palpate.models.surfaces.base import (DEFAULT_BASE, DEFAULT_CENTRE, DEFAULT_SIZE,
                                          Surface, _as_arrays, _pair, _scalar)


class AnalyticSurface(Surface):
    """A closed-form height field z = base + scale * g(u, v) over a rectangle in W.

    (u, v) = (x - cx, y - cy) are offsets from the region's centre [m]; g is the surface's relief
    [m], shaped relative to the region's half sizes (a, b) = (sx / 2, sy / 2), so the features
    grow with ``size``; ``scale`` multiplies the relief vertically (slopes scale with it).

    Placement keywords (all surfaces):
        centre: (cx, cy) centre of the probed region in W [m], default (0.15, 0.0).
        size: (sx, sy) side lengths of the region [m], default per surface (mostly 0.08 x 0.08).
        base: height of the relief's zero above the table [m], default 0.025.
        scale: vertical multiplier of the relief [-], default 1 (> 0).
        bottom: z of the solid's bottom face [m], default 0 (the table top).
    """

    #: registry name; set by each subclass
    name = ""
    default_size: tuple[float, float] = DEFAULT_SIZE

    def __init__(self, *, centre=DEFAULT_CENTRE, size=None, base=DEFAULT_BASE, scale=1.0,
                 bottom=0.0):
        cx, cy = _pair(centre, "centre", self.name)
        sx, sy = _pair(self.default_size if size is None else size, "size", self.name,
                       positive=True)
        self.base = _scalar(base, "base", self.name)
        self.scale = _scalar(scale, "scale", self.name, minimum=0.0, exclusive=True)
        self.bottom = _scalar(bottom, "bottom", self.name)
        self.region = (cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
        self._c = (cx, cy)
        self._half = (sx / 2, sy / 2)

    @abc.abstractmethod
    def relief(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(g, dg/du, dg/dv) at offsets (u, v) from the centre [m, m/m, m/m]."""

    def shape_parameters(self) -> dict:
        """The surface-specific shape values (beyond the placement), JSON-ready."""
        return {}

    def height(self, x, y) -> np.ndarray:
        x, y = _as_arrays(x, y)
        g, _, _ = self.relief(x - self._c[0], y - self._c[1])
        return self.base + self.scale * g

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        x, y = _as_arrays(x, y)
        _, gu, gv = self.relief(x - self._c[0], y - self._c[1])
        return self.scale * gu, self.scale * gv

    def parameters(self) -> dict:
        return {
            "name": self.name,
            "region": list(self.region),
            "centre": list(self._c),
            "size": [2 * self._half[0], 2 * self._half[1]],
            "base": self.base,
            "scale": self.scale,
            "bottom": self.bottom,
            **self.shape_parameters(),
        }


def _gauss(u, v, su, sv):
    e = np.exp(-0.5 * ((u / su) ** 2 + (v / sv) ** 2))
    return e, -e * u / su**2, -e * v / sv**2


class ConvexPeak(AnalyticSurface):
    """Thesis surface 1 (5.1.1), a convex peak: g = A exp(-(u^2 / 2 sx'^2 + v^2 / 2 sy'^2)).

    A = ``amplitude`` (15 mm), widths s' = ``width`` * half size (0.5: 20 mm on an 80 mm region).
    Steepest slope atan(A e^-1/2 / s') = 24 deg at the defaults.
    """

    name = "convex_peak"

    def __init__(self, *, amplitude=0.015, width=0.5, **placement):
        super().__init__(**placement)
        self.amplitude = _scalar(amplitude, "amplitude", self.name, 0.0, exclusive=True)
        self.width = _scalar(width, "width", self.name, 0.0, exclusive=True)

    def relief(self, u, v):
        e, eu, ev = _gauss(u, v, self.width * self._half[0], self.width * self._half[1])
        return self.amplitude * e, self.amplitude * eu, self.amplitude * ev

    def shape_parameters(self):
        return {"amplitude": self.amplitude, "width": self.width}


class ConcaveDip(ConvexPeak):
    """Thesis surface 2 (5.1.2), a concave dip: g = A (1 - exp(-(u^2/2sx'^2 + v^2/2sy'^2))).

    The mirror of :class:`ConvexPeak`: lowest (z = base) at the centre, rising by nearly A
    towards the edges. Same parameters and slopes.
    """

    name = "concave_dip"

    def relief(self, u, v):
        g, gu, gv = super().relief(u, v)
        return self.amplitude - g, -gu, -gv


class Waves(AnalyticSurface):
    """Thesis surface 3 (5.1.3), parallel waves along x: g = a (1 + cos(2 pi k u / sx)).

    a = ``amplitude`` (3 mm, relief 6 mm), k = ``periods`` across the region (2). Crests run
    along y (the thesis probed it along 2 lines of 15 points across the waves). Steepest slope
    atan(2 pi k a / sx) = 25 deg at the defaults.
    """

    name = "waves"

    def __init__(self, *, amplitude=0.003, periods=2.0, **placement):
        super().__init__(**placement)
        self.amplitude = _scalar(amplitude, "amplitude", self.name, 0.0, exclusive=True)
        self.periods = _scalar(periods, "periods", self.name, 0.0, exclusive=True)

    def relief(self, u, v):
        w = 2 * np.pi * self.periods / (2 * self._half[0])
        g = self.amplitude * (1 + np.cos(w * u))
        return g, -self.amplitude * w * np.sin(w * u), np.zeros_like(v)

    def shape_parameters(self):
        return {"amplitude": self.amplitude, "periods": self.periods}


#: Bumps of :class:`ManyBumps`: (u / a, v / b, amplitude [m], width / half size).
MANY_BUMPS = (
    (-0.55, -0.50, 0.007, 0.30),
    (0.45, -0.55, 0.006, 0.26),
    (0.00, 0.05, 0.009, 0.36),
    (-0.50, 0.55, 0.007, 0.28),
    (0.62, 0.55, -0.004, 0.26),
    (0.05, -0.78, -0.003, 0.22),
    (-0.85, 0.00, 0.005, 0.24),
    (0.80, -0.05, 0.005, 0.22),
)


class ManyBumps(AnalyticSurface):
    """Thesis surface 4 (5.1.4), many bumps and dips of different curvatures.

    g = c0 + sum_i A_i exp(-(u - xi_i a)^2 / (2 (w_i a)^2) - (v - eta_i b)^2 / (2 (w_i b)^2))
    with the fixed table :data:`MANY_BUMPS` (8 Gaussians, 6 up and 2 down, 3-9 mm) and
    c0 = 5 mm so the deepest dip stays above the base. Widths scale with the half sizes (a, b).
    Steepest slope 30 deg (9 % of the region above 25 deg), relief 13 mm at the defaults.
    """

    name = "many_bumps"

    def relief(self, u, v):
        a, b = self._half
        g = np.full(np.shape(u), 0.005)
        gu = np.zeros(np.shape(u))
        gv = np.zeros(np.shape(u))
        for xi, eta, amp, w in MANY_BUMPS:
            e, eu, ev = _gauss(u - xi * a, v - eta * b, w * a, w * b)
            g = g + amp * e
            gu = gu + amp * eu
            gv = gv + amp * ev
        return g, gu, gv

    def shape_parameters(self):
        return {"bumps": [list(b) for b in MANY_BUMPS]}


class CurvedRamp(AnalyticSurface):
    """Thesis surface 5 (5.1.5), a curved ramp: rises smoothly along x and bows along y.

    g = H (1 - cos(pi (u + a) / (2 a))) / 2 + c (v / b)^2, H = ``rise`` (15 mm, the ramp's rise
    from x0 to x1, flat at both ends), c = ``bow`` (4 mm at the y edges). Steepest slope about
    20 deg at the defaults.
    """

    name = "curved_ramp"

    def __init__(self, *, rise=0.015, bow=0.004, **placement):
        super().__init__(**placement)
        self.rise = _scalar(rise, "rise", self.name)
        self.bow = _scalar(bow, "bow", self.name)

    def relief(self, u, v):
        a, b = self._half
        phase = np.pi * (u + a) / (2 * a)
        g = 0.5 * self.rise * (1 - np.cos(phase)) + self.bow * (v / b) ** 2
        gu = 0.5 * self.rise * np.sin(phase) * np.pi / (2 * a)
        gv = 2 * self.bow * v / b**2
        return g, gu, gv

    def shape_parameters(self):
        return {"rise": self.rise, "bow": self.bow}


def _axis(value, name: str) -> str:
    if value not in ("x", "y"):
        raise input_error(f"axis is {value!r}", where=f"surface {name!r}, axis",
                          fix="give axis as 'x' or 'y' (the direction the object's axis lies)")
    return value


class Cylinder(AnalyticSurface):
    """A lying cylinder (a bottle on its side): the top of a circular section of radius R.

    With the axis along y (``axis='y'``, default): g = sqrt(R^2 - u^2) - sqrt(R^2 - a^2), so the
    crest is ``base`` + sag above the table and the region's long edges sit at ``base``.
    R = ``radius`` (50 mm, a 100 mm bottle); the default region 0.05 x 0.08 m spans +-25 mm across
    the axis, where the slope reaches atan(a / sqrt(R^2 - a^2)) = 30 deg; the sag is 6.7 mm.
    ``axis='x'`` swaps the roles of u and v (and of the default size).
    """

    name = "cylinder"
    default_size = (0.05, 0.08)

    def __init__(self, *, radius=0.05, axis="y", **placement):
        self.axis = _axis(axis, self.name)
        if axis == "x" and placement.get("size") is None:
            placement["size"] = self.default_size[::-1]
        super().__init__(**placement)
        self.radius = _scalar(radius, "radius", self.name, 0.0, exclusive=True)
        across = self._half[0] if self.axis == "y" else self._half[1]
        if across >= self.radius:
            raise input_error(
                f"the region's half width across the axis ({across:.4f} m) is not below the "
                f"radius {self.radius:.4f} m", where=f"surface {self.name!r}, size",
                fix="make the region narrower across the axis or the radius larger")
        self._edge = math.sqrt(self.radius**2 - across**2)

    def relief(self, u, v):
        w = u if self.axis == "y" else v
        r = np.sqrt(np.maximum(self.radius**2 - w**2, 0.0))
        g = r - self._edge
        slope = -w / r
        zero = np.zeros_like(slope)
        return (g, slope, zero) if self.axis == "y" else (g, zero, slope)

    def shape_parameters(self):
        return {"radius": self.radius, "axis": self.axis}


class SphereCap(AnalyticSurface):
    """A sphere cap: g = sqrt(R^2 - u^2 - v^2) - sqrt(R^2 - a^2 - b^2).

    R = ``radius`` (120 mm); the region's corners sit at ``base``, the top 14 mm higher; the
    steepest slope (at the corners) is asin(sqrt(a^2 + b^2) / R) = 28 deg at the defaults.
    """

    name = "sphere_cap"

    def __init__(self, *, radius=0.12, **placement):
        super().__init__(**placement)
        self.radius = _scalar(radius, "radius", self.name, 0.0, exclusive=True)
        corner = math.hypot(*self._half)
        if corner >= self.radius:
            raise input_error(
                f"the region's corners ({corner:.4f} m from its centre) lie outside the sphere "
                f"of radius {self.radius:.4f} m", where=f"surface {self.name!r}, size",
                fix="make the region smaller or the radius larger")
        self._edge = math.sqrt(self.radius**2 - corner**2)

    def relief(self, u, v):
        r = np.sqrt(np.maximum(self.radius**2 - u**2 - v**2, 0.0))
        return r - self._edge, -u / r, -v / r

    def shape_parameters(self):
        return {"radius": self.radius}


class Peanut(AnalyticSurface):
    """Two blended spheres, the peanut massage ball of thesis 5.2.2, lying with its axis along y.

    The solid is the smooth union of two balls of radius R = ``radius`` (45 mm) whose centres lie
    ``separation`` (60 mm) apart on the axis through the region's centre, blended by the
    polynomial smooth minimum of their signed distances with blend width k = ``blend`` (20 mm):

        F(p) = smin_k(|p - c1| - R, |p - c2| - R),
        smin_k(d1, d2) = mix(d2, d1, h) - k h (1 - h),  h = clip(1/2 + (d2 - d1) / (2 k), 0, 1).

    The top surface is the upper root of F(x, y, z) = 0 (F rises monotonically with z above the
    centres, so bisection plus Newton finds it to 1e-12 m); its gradient is
    z_x = -F_x / F_z, z_y = -F_y / F_z with grad F = h u1 + (1 - h) u2 (u_i the unit vectors from
    the centres), so the normal is exactly grad F / |grad F|. The centres' height is chosen so the
    lowest point of the region sits at ``base``; ``scale`` stretches the relief vertically. The
    default region 0.032 x 0.086 m keeps slopes below 28 deg; the waist (a saddle) lies 5 mm
    below the two crests, the relief is 8 mm.
    """

    name = "peanut"
    default_size = (0.032, 0.086)

    def __init__(self, *, radius=0.045, separation=0.06, blend=0.02, axis="y", **placement):
        self.axis = _axis(axis, self.name)
        if axis == "x" and placement.get("size") is None:
            placement["size"] = self.default_size[::-1]
        super().__init__(**placement)
        self.radius = _scalar(radius, "radius", self.name, 0.0, exclusive=True)
        self.separation = _scalar(separation, "separation", self.name, 0.0)
        self.blend = _scalar(blend, "blend", self.name, 0.0, exclusive=True)
        # Every point of the region must lie inside the union's outline at the centres' height.
        a, b = self._half
        us = np.linspace(-a, a, 41)
        vs = np.linspace(-b, b, 41)
        U, V = np.meshgrid(us, vs)
        F, _, _, _ = self._field(U, V, np.zeros_like(U))
        if np.any(F >= 0):
            raise input_error(
                "part of the region lies outside the peanut's outline seen from above",
                where=f"surface {self.name!r}, size",
                fix="make the region smaller or the radius or separation larger")
        z, _, _ = self._top(U, V)
        boundary = np.concatenate([z[0], z[-1], z[:, 0], z[:, -1]])
        self._offset = float(min(np.min(z), np.min(boundary)))

    def _field(self, u, v, w):
        """F and its gradient at offsets (u, v) from the region centre, w above the centres."""
        s = self.separation / 2
        along, across = (v, u) if self.axis == "y" else (u, v)
        r1 = np.sqrt(across**2 + (along + s) ** 2 + w**2)
        r2 = np.sqrt(across**2 + (along - s) ** 2 + w**2)
        d1, d2 = r1 - self.radius, r2 - self.radius
        k = self.blend
        h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
        F = d2 * (1 - h) + d1 * h - k * h * (1 - h)
        r1 = np.maximum(r1, 1e-15)
        r2 = np.maximum(r2, 1e-15)
        g_across = h * across / r1 + (1 - h) * across / r2
        g_along = h * (along + s) / r1 + (1 - h) * (along - s) / r2
        g_w = h * w / r1 + (1 - h) * w / r2
        Fu, Fv = (g_across, g_along) if self.axis == "y" else (g_along, g_across)
        return F, Fu, Fv, g_w

    def _top(self, u, v):
        """Height of the top above the centres and its gradient, by bisection then Newton."""
        lo = np.zeros_like(u)
        hi = np.full_like(u, self.radius + self.blend)
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            F, _, _, _ = self._field(u, v, mid)
            inside = F < 0
            lo = np.where(inside, mid, lo)
            hi = np.where(inside, hi, mid)
        w = 0.5 * (lo + hi)
        for _ in range(2):
            F, _, _, Fw = self._field(u, v, w)
            w = w - F / np.maximum(Fw, 1e-12)
        _, Fu, Fv, Fw = self._field(u, v, w)
        return w, -Fu / Fw, -Fv / Fw

    def relief(self, u, v):
        w, zu, zv = self._top(np.asarray(u, float), np.asarray(v, float))
        return w - self._offset, zu, zv

    def shape_parameters(self):
        return {"radius": self.radius, "separation": self.separation, "blend": self.blend,
                "axis": self.axis, "centres_z": self.base - self.scale * self._offset}


class TiltedPlane(AnalyticSurface):
    """A plane of known slope: g = tan(theta) (cos(phi) u + sin(phi) v) + offset.

    theta = ``slope_deg`` (10 deg), phi = ``azimuth_deg`` (0: rising toward +x); the offset puts
    the region's lowest corner at ``base``. The normal is constant,
    (-tan(theta) cos(phi), -tan(theta) sin(phi), 1) normalised.
    """

    name = "tilted_plane"

    def __init__(self, *, slope_deg=10.0, azimuth_deg=0.0, **placement):
        super().__init__(**placement)
        self.slope_deg = _scalar(slope_deg, "slope_deg", self.name, 0.0)
        if self.slope_deg >= 89.0:
            raise input_error(f"slope_deg is {slope_deg!r}", where=f"surface {self.name!r}",
                              fix="give a slope below 89 degrees")
        self.azimuth_deg = _scalar(azimuth_deg, "azimuth_deg", self.name)
        t = math.tan(math.radians(self.slope_deg))
        phi = math.radians(self.azimuth_deg)
        self._gx, self._gy = t * math.cos(phi), t * math.sin(phi)
        self._offset = abs(self._gx) * self._half[0] + abs(self._gy) * self._half[1]

    def relief(self, u, v):
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        return (self._gx * u + self._gy * v + self._offset, np.full(u.shape, self._gx),
                np.full(u.shape, self._gy))

    def shape_parameters(self):
        return {"slope_deg": self.slope_deg, "azimuth_deg": self.azimuth_deg}


class Flat(AnalyticSurface):
    """A flat block: g = 0, the top at z = ``base`` (25 mm) over the region; normal +z_W."""

    name = "flat"

    def relief(self, u, v):
        u = np.asarray(u, float)
        z = np.zeros(np.broadcast_shapes(np.shape(u), np.shape(v)))
        return z, z.copy(), z.copy()




class _TiltedWithFeature(AnalyticSurface):
    """A plane tilted by ``tilt`` = (t_u, t_v) with one feature placed at (u_f, v_f) = ``at``
    times the half sizes: g = t_u u + t_v v + f(u - u_f, v - v_f), f and its partial
    derivatives given by :meth:`feature`. Everything but one part of the region is a plane
    (the adaptive-probing benchmarks)."""

    def __init__(self, *, at, tilt, **placement):
        super().__init__(**placement)
        self.at = _pair(at, "at", self.name)
        self.tilt = _pair(tilt, "tilt", self.name)

    @abc.abstractmethod
    def feature(self, du, dv):
        """(f, df/du, df/dv) at (du, dv) from the feature's place [m]."""

    @abc.abstractmethod
    def feature_parameters(self) -> dict:
        """The feature's own shape keywords (``at`` and ``tilt`` are added)."""

    def relief(self, u, v):
        f, fu, fv = self.feature(u - self.at[0] * self._half[0], v - self.at[1] * self._half[1])
        tu, tv = self.tilt
        return tu * u + tv * v + f, tu + fu, tv + fv

    def shape_parameters(self):
        return {**self.feature_parameters(), "at": list(self.at), "tilt": list(self.tilt)}


class CornerBump(_TiltedWithFeature):
    """A gently tilted plane with one round bump near a corner: detail in one part of the region.

    g = t_u u + t_v v + A exp(-((u - u_b)^2 + (v - v_b)^2) / 2 s^2), with the tilt (t_u, t_v) =
    ``tilt`` (0.05, 0.02), A = ``amplitude`` (5 mm), s = ``width`` (10 mm) and the bump's centre
    (u_b, v_b) = ``at`` (0.5, 0.5) times the half sizes (in the +x, +y quadrant). For benchmarking
    adaptive probing: everything but one corner is a plane.
    """

    name = "corner_bump"

    def __init__(self, *, amplitude=0.005, width=0.010, at=(0.5, 0.5), tilt=(0.05, 0.02),
                 **placement):
        super().__init__(at=at, tilt=tilt, **placement)
        self.amplitude = _scalar(amplitude, "amplitude", self.name, 0.0, exclusive=True)
        self.width = _scalar(width, "width", self.name, 0.0, exclusive=True)

    def feature(self, du, dv):
        e, eu, ev = _gauss(du, dv, self.width, self.width)
        return self.amplitude * e, self.amplitude * eu, self.amplitude * ev

    def feature_parameters(self):
        return {"amplitude": self.amplitude, "width": self.width}


class CornerStep(_TiltedWithFeature):
    """A tilted plane with a raised, rounded plateau over one quadrant: an edge in one part of
    the region. g = t_u u + t_v v + H s((u - u_e) / w) s((v - v_e) / w), s the logistic
    function, H = ``height`` (3 mm), w = ``edge_width`` (3 mm; edges about 4 w wide), the
    plateau's corner (u_e, v_e) = ``at`` (0.3, 0.3) times the half sizes."""

    name = "corner_step"

    def __init__(self, *, height=0.003, edge_width=0.003, at=(0.3, 0.3), tilt=(0.05, 0.02),
                 **placement):
        super().__init__(at=at, tilt=tilt, **placement)
        self.height_m = _scalar(height, "height", self.name, 0.0, exclusive=True)
        self.edge_width = _scalar(edge_width, "edge_width", self.name, 0.0, exclusive=True)

    def feature(self, du, dv):
        w = self.edge_width
        su = 0.5 * (1.0 + np.tanh(0.5 * du / w))
        sv = 0.5 * (1.0 + np.tanh(0.5 * dv / w))
        dsu, dsv = su * (1.0 - su) / w, sv * (1.0 - sv) / w
        H = self.height_m
        return H * su * sv, H * dsu * sv, H * su * dsv

    def feature_parameters(self):
        return {"height": self.height_m, "edge_width": self.edge_width}


class VGroove(_TiltedWithFeature):
    """A tilted plane crossed by one rounded groove narrower than the pad (issue 33): a relief
    one press cannot feel. g = t_u u + t_v v - D (1 + cos(pi s)) / 2 for |s| < 1, s = (u - u_g) /
    (w / 2), with D = ``depth`` (2 mm), w = ``width`` (14 mm, under the 24 mm pad; walls up to
    24 deg), the groove along y at u_g = ``at[0]`` (0.1) times the half size in x (``at[1]``
    is not used)."""

    name = "v_groove"

    def __init__(self, *, depth=0.002, width=0.014, at=(0.1, 0.0), tilt=(0.03, 0.01),
                 **placement):
        super().__init__(at=at, tilt=tilt, **placement)
        self.depth = _scalar(depth, "depth", self.name, 0.0, exclusive=True)
        self.width = _scalar(width, "width", self.name, 0.0, exclusive=True)

    def feature(self, du, dv):
        h = 0.5 * self.width
        s = np.asarray(du, float) / h
        inside = np.abs(s) < 1.0
        f = np.where(inside, -0.5 * self.depth * (1.0 + np.cos(math.pi * s)), 0.0)
        fu = np.where(inside, 0.5 * self.depth * math.pi / h * np.sin(math.pi * s), 0.0)
        return f, fu, np.zeros_like(f)

    def feature_parameters(self):
        return {"depth": self.depth, "width": self.width}


class Step(_TiltedWithFeature):
    """A tilted plane with one straight step across it, sharper than the pad (issue 33):
    g = t_u u + t_v v + H s((u - u_e) / w), s the logistic function, H = ``height`` (3 mm),
    w = ``edge_width`` (2.5 mm: the edge about 10 mm wide, its slope up to 17 deg), the edge
    along y at u_e = ``at[0]`` (0.15) times the half size in x."""

    name = "step"

    def __init__(self, *, height=0.003, edge_width=0.0025, at=(0.15, 0.0), tilt=(0.03, 0.01),
                 **placement):
        super().__init__(at=at, tilt=tilt, **placement)
        self.height_m = _scalar(height, "height", self.name, 0.0, exclusive=True)
        self.edge_width = _scalar(edge_width, "edge_width", self.name, 0.0, exclusive=True)

    def feature(self, du, dv):
        w = self.edge_width
        s = 0.5 * (1.0 + np.tanh(0.5 * np.asarray(du, float) / w))
        return self.height_m * s, self.height_m * s * (1.0 - s) / w, np.zeros_like(s)

    def feature_parameters(self):
        return {"height": self.height_m, "edge_width": self.edge_width}


class Ripple(_TiltedWithFeature):
    """A tilted plane with a ripple of wavelength under the pad's width (issue 33):
    g = t_u u + t_v v + A sin(2 pi (u - u_r) / L), A = ``amplitude`` (1 mm), L = ``wavelength``
    (16 mm, under the 24 mm pad), crests along y, phase at u_r = ``at[0]`` (0) times the half
    size in x."""

    name = "ripple"

    def __init__(self, *, amplitude=0.001, wavelength=0.016, at=(0.0, 0.0), tilt=(0.03, 0.01),
                 **placement):
        super().__init__(at=at, tilt=tilt, **placement)
        self.amplitude = _scalar(amplitude, "amplitude", self.name, 0.0, exclusive=True)
        self.wavelength = _scalar(wavelength, "wavelength", self.name, 0.0, exclusive=True)

    def feature(self, du, dv):
        k = 2.0 * math.pi / self.wavelength
        du = np.asarray(du, float)
        return (self.amplitude * np.sin(k * du), self.amplitude * k * np.cos(k * du),
                np.zeros_like(du))

    def feature_parameters(self):
        return {"amplitude": self.amplitude, "wavelength": self.wavelength}
