"""Scanned or user meshes as truth surfaces: placement in W, the physical checks of a placed
mesh and the probe-able window of its top surface. Reading and writing the files is
``mesh_files.py``; the height field (vertical ray casting) is ``height_field.py``.

Frame W, metres (the table top at z = 0); see :class:`MeshSurface`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy import ndimage

from palpate.errors import input_error
from palpate.models.surfaces.base import (DEFAULT_CENTRE, DEFAULT_SIZE, PAD_FIT_RADIUS, Region,
                                          Surface, _pair, _scalar, write_obj)
from palpate.models.surfaces.height_field import VerticalRayCaster, largest_rectangle
from palpate.models.surfaces.mesh_files import read_mesh_cached
from palpate.rotations import rpy_matrix


def rotation_rpy(rpy_deg: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for fixed-axis roll, pitch, yaw in degrees (Drake's RPY):
    :func:`palpate.rotations.rpy_matrix` of the angles in radians."""
    return rpy_matrix(np.radians(np.asarray(rpy_deg, float)))


# ----------------------------------------------------------------------------------------------
# Mesh surfaces: a scanned object lying on the table
# ----------------------------------------------------------------------------------------------


MAX_SURFACE_EXTENT_M = 2.0
"""Largest side of a surface mesh's bounding box [m]: the arm reaches about 0.4 m, so a mesh
several metres wide is a unit mistake (a scan in millimetres read as metres: meshing it at the
pad's resolution would need tens of GiB)."""
MIN_SURFACE_EXTENT_M = 1e-3
"""Least side of the mesh's footprint in x and y [m]: below it there is nothing to probe."""


def check_surface_vertices(vertices, triangles=None, *, where: str = "surface.mesh") -> None:
    """A loaded surface mesh (vertices in W after placement, metres; optional triangles as
    vertex indices) makes physical sense: finite, at most MAX_SURFACE_EXTENT_M across (else
    most likely millimetres: the fix names ``surface.mesh_scale``), a footprint of at least
    MIN_SURFACE_EXTENT_M in x and y, and triangles of non-zero area. Raises InputError."""
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise input_error(f"the mesh has {len(v) if v.ndim else 0} vertices", where=where,
                          fix="give a surface mesh of at least one triangle")
    if not np.all(np.isfinite(v)):
        bad = int(np.argmax(~np.all(np.isfinite(v), axis=1)))
        raise input_error(f"vertex {bad + 1} is {v[bad].tolist()}", where=where,
                          fix="give finite vertex coordinates")
    span = np.ptp(v, axis=0)
    if span.max() > MAX_SURFACE_EXTENT_M:
        guess = " (millimetres?)" if span.max() > 100 * MAX_SURFACE_EXTENT_M / 4 else ""
        raise input_error(f"the mesh spans {span[0]:.4g} x {span[1]:.4g} x {span[2]:.4g} m"
                          f"{guess}, more than {MAX_SURFACE_EXTENT_M:g} m", where=where,
                          fix="give the mesh in metres, or scale it: surface.mesh_scale: 0.001 "
                              "for a mesh in millimetres (--mesh-scale)")
    if min(span[0], span[1]) < MIN_SURFACE_EXTENT_M:
        raise input_error(f"the mesh's footprint is {span[0] * 1e3:.3g} x {span[1] * 1e3:.3g} mm "
                          "(degenerate: a line or a point seen from above)", where=where,
                          fix="give a surface with extent in x and y, laid with its top up "
                              "(surface.mesh_rpy_deg)")
    if triangles is not None:
        t = np.asarray(triangles, dtype=int).reshape(-1, 3)
        if len(t) == 0 or t.min() < 0 or t.max() >= len(v):
            raise input_error(f"the mesh's triangles index {len(t)} faces over {len(v)} "
                              "vertices", where=where,
                              fix="give faces whose indices name existing vertices")
        area = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]),
                                    axis=1)
        if float(area.sum()) < MIN_SURFACE_EXTENT_M ** 2:
            raise input_error(f"the mesh's {len(t)} triangles have a total area of "
                              f"{area.sum():.3g} m^2 (degenerate)", where=where,
                              fix="give a surface mesh whose faces have area")


class MeshSurface(Surface):
    """The top surface of a triangle mesh laid on the table in W, found by vertical ray casting.

    Placement: the file's vertices p_O (units as stored) are scaled by ``scale``, rotated by
    R_WO = Rz(yaw) Ry(pitch) Rx(roll) (``rpy_deg``, fixed axes, degrees) and translated,
    p_W = R_WO (scale p_O) + p_WO. By default (``xyz=None``) p_WO puts the centre of the
    object's bounding box at ``centre`` = (x, y) in W and its lowest point at z = ``bottom``
    (0: resting on the table): the convenience of the YCB presets. With ``xyz`` given (see
    :meth:`from_file`), p_WO = xyz exactly: a mesh already in base-frame metres stays where it
    is with ``xyz = (0, 0, 0)`` (nothing is moved; ``below_bottom_m`` says how far it dips
    under ``bottom``, for a warning).

    The height z(x, y) is the highest hit of a vertical ray (NaN where the ray misses); the
    gradient and the outward normal come from the hit triangle's plane (normal flipped upward
    if the mesh's winding points it down), so inside one triangle normal = normalised
    (-z_x, -z_y, 1) exactly and the height field is piecewise linear, continuous where the scan
    is.

    The probed region is the benchmark ``window`` (x0, y0, x1, y1) in W: where the height field
    is single-valued (every ray hits), its faces slope at most ``max_slope_deg`` and neighbouring
    samples (``spacing`` apart) never jump more than a face of that slope would rise plus
    ``step_tolerance`` (scan noise); slopes are those of planes fitted over squares of half side
    ``smoothing`` (see :meth:`_good_samples`). With ``window=None`` it is the largest such
    rectangle (found on a ``spacing`` grid, shrunk by ``margin``, cut to at most ``max_size``
    as near ``centre`` as it allows); a given window is checked against the same rules and
    rejected with an :class:`InputError` if it breaks one.
    """

    def __init__(self, path, *, name: str | None = None, rpy_deg=(0.0, 0.0, 0.0), scale=1.0,
                 centre=DEFAULT_CENTRE, bottom=0.0, window=None, max_slope_deg=30.0,
                 max_size=DEFAULT_SIZE, spacing=0.001, smoothing=PAD_FIT_RADIUS, margin=0.002,
                 step_tolerance=0.0005, xyz=None, check_window=True):
        self.path = Path(path)
        self.name = name or self.path.stem
        rpy = _triple(rpy_deg, "rpy_deg", self.name)
        self.rpy_deg = rpy
        self.scale = _scalar(scale, "scale", self.name, 0.0, exclusive=True)
        cx, cy = _pair(centre, "centre", self.name)
        self.bottom = _scalar(bottom, "bottom", self.name)
        self.max_slope_deg_limit = _scalar(max_slope_deg, "max_slope_deg", self.name, 0.0,
                                           exclusive=True)
        self.spacing = _scalar(spacing, "spacing", self.name, 0.0, exclusive=True)
        self.margin = _scalar(margin, "margin", self.name, 0.0)
        self.smoothing = _scalar(smoothing, "smoothing", self.name, 0.0, exclusive=True)
        self.max_size = _pair(max_size, "max_size", self.name, positive=True)
        self.step_tolerance = _scalar(step_tolerance, "step_tolerance", self.name, 0.0)
        vertices_O, triangles = read_mesh_cached(self.path)
        R_WO = rotation_rpy(rpy)
        p = (self.scale * vertices_O) @ R_WO.T
        lo, hi = p.min(axis=0), p.max(axis=0)
        if xyz is None:
            self.p_WO = np.array([cx - 0.5 * (lo[0] + hi[0]), cy - 0.5 * (lo[1] + hi[1]),
                                  self.bottom - lo[2]])
        else:
            ox, oy, oz = _triple(xyz, "xyz", self.name, what="coordinates", unit="metres",
                                 names="[x, y, z]")
            self.p_WO = np.array([ox, oy, oz])
            cx, cy = ox + 0.5 * (lo[0] + hi[0]), oy + 0.5 * (lo[1] + hi[1])
        self.R_WO = R_WO
        #: (x, y) of the placed bounding box's centre in W [m]
        self.object_centre = (float(cx), float(cy))
        self.vertices_W = p + self.p_WO
        self.triangles = triangles
        # Before the ray caster and the window search (a mesh in millimetres would ask them for
        # tens of GiB): a sentence naming surface.mesh_scale instead.
        check_surface_vertices(self.vertices_W, triangles, where=f"surface.mesh {self.path.name}")
        self._caster = VerticalRayCaster(self.vertices_W, triangles)
        self.bounds = (*(self.vertices_W.min(axis=0)), *(self.vertices_W.max(axis=0)))
        #: how far the placed mesh reaches below ``bottom`` [m] (0 if it does not)
        self.below_bottom_m = max(0.0, self.bottom - float(self.bounds[2]))
        if window is None:
            self.region = self.find_window()
            self.window_given = False
        else:
            x0, y0, x1, y1 = _quad(window, "window", self.name)
            self.region = (x0, y0, x1, y1)
            self.window_given = True
            if check_window:
                self.check_window()

    @classmethod
    def from_file(cls, path, *, scale=1.0, xyz=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0),
                  **options) -> "MeshSurface":
        """A user mesh (``--surface-mesh FILE``: OBJ, STL or PLY) with its origin placed at
        ``xyz`` in W [m] after scaling and rotating by ``rpy_deg``, exactly (the default keeps
        a mesh in base-frame metres where it is).
        ``options``: any other keyword of :class:`MeshSurface` (window, max_slope_deg, ...)."""
        return cls(path, scale=scale, xyz=xyz, rpy_deg=rpy_deg, **options)

    # -- queries --------------------------------------------------------------------------

    def cast(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(z, triangle index) of the highest hit under (x, y); NaN and -1 on a miss."""
        return self._caster.cast(x, y)

    def height(self, x, y) -> np.ndarray:
        return self._caster.cast(x, y)[0]

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        _, tri = self._caster.cast(x, y)
        return self._caster.plane(tri)

    def placed_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole object as laid in W: vertices (N, 3) [m] and triangles (M, 3), as scanned
        (not necessarily closed; :meth:`mesh` gives the closed solid under the window)."""
        return self.vertices_W.copy(), self.triangles.copy()

    def write_placed_obj(self, path) -> Path:
        """Write :meth:`placed_mesh` as OBJ (metres, frame W), atomically; return the path."""
        return write_obj(path, self.vertices_W, self.triangles, comment=(
            f"{self.path.name} placed in W: scale {self.scale:g}, rpy_deg {self.rpy_deg}, "
            f"p_WO {tuple(round(float(v), 6) for v in self.p_WO)}; metres"))

    def parameters(self) -> dict:
        return {
            "name": self.name, "path": str(self.path), "region": [float(v) for v in self.region],
            "window_given": self.window_given, "rpy_deg": list(self.rpy_deg),
            "scale": self.scale, "centre": list(self.object_centre),
            "bottom": self.bottom, "p_WO": [float(v) for v in self.p_WO],
            "bounds": [float(v) for v in self.bounds], "max_slope_deg": self.max_slope_deg_limit,
        }

    # -- the benchmark window -------------------------------------------------------------

    def _good_samples(self, X, Y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(good, hit, slope_deg) on a regular grid (X[r, c] = xs[c], Y[r, c] = ys[r]).

        slope_deg is the slope of the least-squares plane through the samples of the square of
        half side ``smoothing`` around each sample (the scale a pad feels; the scan's single
        faces are noisy, median 2 deg, worst tens of degrees on the can). Good: every sample of
        that square hits, the fitted slope is at most ``max_slope_deg`` and no neighbour jumps
        by more than such a slope rises plus ``step_tolerance``.
        """
        Z, tri = self._caster.cast(X, Y)
        hit = tri >= 0
        h = float(X[0, 1] - X[0, 0]) if X.shape[1] > 1 else self.spacing
        k = max(1, int(round(self.smoothing / h)))
        offsets = np.arange(-k, k + 1) * h
        weights = offsets / np.sum(offsets**2)
        Zf = np.where(hit, Z, 0.0)
        zx = ndimage.uniform_filter1d(ndimage.correlate1d(Zf, weights, axis=1, mode="nearest"),
                                      2 * k + 1, axis=0, mode="nearest")
        zy = ndimage.uniform_filter1d(ndimage.correlate1d(Zf, weights, axis=0, mode="nearest"),
                                      2 * k + 1, axis=1, mode="nearest")
        full = ndimage.minimum_filter(hit.astype(np.uint8), size=2 * k + 1, mode="constant",
                                      cval=0).astype(bool)
        slope = np.where(full, np.degrees(np.arctan(np.hypot(zx, zy))), np.nan)
        limit = self.max_slope_deg_limit
        with np.errstate(invalid="ignore"):
            good = full & (slope <= limit)
            rise = math.tan(math.radians(limit))
            dzx = np.abs(np.diff(Z, axis=1)) <= rise * np.abs(np.diff(X, axis=1)) + \
                self.step_tolerance
            dzy = np.abs(np.diff(Z, axis=0)) <= rise * np.abs(np.diff(Y, axis=0)) + \
                self.step_tolerance
        good[:, :-1] &= dzx
        good[:, 1:] &= dzx
        good[:-1, :] &= dzy
        good[1:, :] &= dzy
        return good, hit, slope

    def find_window(self) -> Region:
        """The largest rectangle of probe-able top surface (see the class doc), in W [m]."""
        x0, y0, _, x1, y1, _ = self.bounds
        xs = np.arange(x0, x1 + 0.5 * self.spacing, self.spacing)
        ys = np.arange(y0, y1 + 0.5 * self.spacing, self.spacing)
        X, Y = np.meshgrid(xs, ys)
        good, _, _ = self._good_samples(X, Y)
        r0, c0, r1, c1 = largest_rectangle(good)
        window = None
        if r1 >= r0:
            lo = np.array([xs[c0] + self.margin, ys[r0] + self.margin])
            hi = np.array([xs[c1] - self.margin, ys[r1] - self.margin])
            # At most max_size, as near the object's centre as the rectangle allows.
            size = np.minimum(hi - lo, self.max_size)
            centre = np.clip(self.object_centre, lo + size / 2, hi - size / 2)
            window = (*(centre - size / 2), *(centre + size / 2))
        if window is None or window[2] - window[0] < 2 * self.spacing or \
                window[3] - window[1] < 2 * self.spacing:
            raise input_error(
                f"no part of the top surface is single-valued with slopes under "
                f"{self.max_slope_deg_limit:g} deg", where=f"mesh {self.path}",
                fix="check the pose (rpy_deg) lays the object with a gentle face up, or raise "
                    "max_slope_deg")
        return tuple(float(v) for v in window)

    def check_window(self) -> None:
        """Raise :class:`InputError` if the window breaks a rule of the class doc."""
        x0, y0, x1, y1 = self.region
        if not (x1 > x0 and y1 > y0):
            raise input_error(f"window {self.region} is empty",
                              where=f"mesh {self.name!r}, window",
                              fix="give the window as [x0, y0, x1, y1] with x1 > x0, y1 > y0")
        # Sample the window and a border of the smoothing width, judge the window's samples.
        nx = max(int(math.ceil((x1 - x0) / self.spacing)), 1)
        ny = max(int(math.ceil((y1 - y0) / self.spacing)), 1)
        hx, hy = (x1 - x0) / nx, (y1 - y0) / ny
        kx = int(math.ceil(self.smoothing / hx)) + 1
        ky = int(math.ceil(self.smoothing / hy)) + 1
        xs = x0 + hx * np.arange(-kx, nx + kx + 1)
        ys = y0 + hy * np.arange(-ky, ny + ky + 1)
        X, Y = np.meshgrid(xs, ys)
        good, hit, slope = self._good_samples(X, Y)
        inner = (slice(ky, ky + ny + 1), slice(kx, kx + nx + 1))
        X, Y, good, hit, slope = X[inner], Y[inner], good[inner], hit[inner], slope[inner]
        where = f"mesh {self.name!r}, window {tuple(round(v, 4) for v in self.region)}"
        if not np.all(hit):
            k = np.argmin(hit)
            raise input_error(
                f"a vertical ray at (x, y) = ({X.flat[k]:.4f}, {Y.flat[k]:.4f}) misses the "
                f"object", where=where, fix="keep the window inside the object's outline "
                f"(x {self.bounds[0]:.3f}..{self.bounds[3]:.3f}, "
                f"y {self.bounds[1]:.3f}..{self.bounds[4]:.3f})")
        if not np.all(good):
            k = np.argmin(good)
            what = (f"slopes {slope.flat[k]:.1f} deg or jumps" if np.isfinite(slope.flat[k])
                    else f"has rays within {self.smoothing * 1e3:.0f} mm that miss the object")
            raise input_error(
                f"the top surface at (x, y) = ({X.flat[k]:.4f}, {Y.flat[k]:.4f}) {what} "
                f"(limit {self.max_slope_deg_limit:g} deg)",
                where=where, fix="move the window onto a gentler part of the object or raise "
                                 "max_slope_deg")


def _triple(value, key: str, name: str, what: str = "angles", unit: str = "degrees",
            names: str = "[roll, pitch, yaw]") -> tuple[float, float, float]:
    try:
        t = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        t = ()
    if len(t) != 3 or not all(math.isfinite(v) for v in t):
        raise input_error(f"{key} is {value!r}, not three {what}",
                          where=f"surface {name!r}, {key}",
                          fix=f"give {key} as {names} in {unit}")
    return t


def _quad(value, key: str, name: str) -> tuple[float, float, float, float]:
    try:
        t = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        t = ()
    if len(t) != 4 or not all(math.isfinite(v) for v in t):
        raise input_error(f"{key} is {value!r}", where=f"surface {name!r}, {key}",
                          fix=f"give {key} as [x0, y0, x1, y1] in metres, frame W")
    return t


def mesh_surface(*, path, rpy_deg=(0.0, 0.0, 0.0), scale=1.0, centre=DEFAULT_CENTRE,
                 bottom=0.0, window=None, max_slope_deg=30.0, max_size=DEFAULT_SIZE,
                 name=None) -> MeshSurface:
    """Any OBJ file laid on the table (``--surface-mesh FILE.obj``); see :class:`MeshSurface`."""
    return MeshSurface(path, name=name, rpy_deg=rpy_deg, scale=scale, centre=centre,
                       bottom=bottom, window=window, max_slope_deg=max_slope_deg,
                       max_size=max_size)


