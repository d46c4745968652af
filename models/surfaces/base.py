"""The interface of every truth surface, its placement constants and shared validators.

See the package docstring (:mod:`palpate.models.surfaces`) for the conventions: frame W,
metres, the table top at z = 0.
"""

from __future__ import annotations

import abc
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from palpate.errors import input_error
from palpate.fileio import atomic_write_bytes
from palpate.mesh_io import obj_bytes

Region = tuple[float, float, float, float]

#: Centre of the default probed region in W [m] (ahead of the arm, on its x axis).
DEFAULT_CENTRE = (0.15, 0.0)
#: Side lengths of the default probed region [m].
DEFAULT_SIZE = (0.08, 0.08)
#: Default height of a surface's base above the table [m].
DEFAULT_BASE = 0.025
#: Thinnest solid a mesh may have between its top and its bottom [m].
MIN_THICKNESS = 0.001
#: Half side of the square a pad-sized normal is fitted over [m] (:meth:`Surface.pad_normal`);
#: also how far around a mesh window every ray must hit (:class:`MeshSurface` ``smoothing``).
PAD_FIT_RADIUS = 0.003


# ----------------------------------------------------------------------------------------------
# The interface
# ----------------------------------------------------------------------------------------------


def _as_arrays(x, y) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return np.broadcast_arrays(x, y)


def normal_from_gradient(zx, zy) -> np.ndarray:
    """Outward (upward) unit normal of the graph z(x, y) from its gradient: shape (..., 3).

    n = (-z_x, -z_y, 1) / sqrt(z_x^2 + z_y^2 + 1), in the frame the gradient is taken in (W).
    """
    zx = np.asarray(zx, dtype=float)
    zy = np.asarray(zy, dtype=float)
    n = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


class Surface(abc.ABC):
    """The top surface of a solid resting on the table, as a height field in W.

    Attributes:
        name: the registry name (or a label for a user mesh).
        region: the probed region ``(x0, y0, x1, y1)`` in W [m]; heights, gradients and normals
            are ground truth inside it. Outside it the analytic formulas still evaluate, but the
            solid built by :meth:`mesh` ends at the region's edges.
        bottom: z of the solid's bottom face in W [m] (the table top, 0 by default).
    """

    name: str
    region: Region
    bottom: float

    @abc.abstractmethod
    def height(self, x, y) -> np.ndarray:
        """Height z(x, y) of the top surface in W [m], same shape as the broadcast inputs."""

    @abc.abstractmethod
    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) of the top surface at (x, y) in W [m/m]."""

    @abc.abstractmethod
    def parameters(self) -> dict:
        """The values that define this surface (name, region, shape and placement), JSON-ready."""

    # -- derived queries ----------------------------------------------------------------------

    def normal(self, x, y) -> np.ndarray:
        """Outward unit normal n_W at (x, y): shape (..., 3), thesis 4.1's n_i."""
        zx, zy = self.gradient(x, y)
        return normal_from_gradient(zx, zy)

    def pad_normal(self, x, y, radius: float = PAD_FIT_RADIUS, n: int = 5) -> np.ndarray:
        """Normal of the plane fitted (least squares) to the heights on an n x n square of half
        side ``radius`` [m] around each (x, y): shape (..., 3), in W.

        What a flat pad of about that size resting on the surface feels: on a scan it is free
        of the single faces' noise, on a smooth surface it differs from :meth:`normal` by
        O(curvature * radius^2). NaN where a sample has no height (off a mesh's outline).
        """
        x, y = _as_arrays(x, y)
        offsets = np.linspace(-radius, radius, int(n))
        du, dv = (d.ravel() for d in np.meshgrid(offsets, offsets))
        A = np.stack([du, dv, np.ones_like(du)], axis=1)
        fit = np.linalg.pinv(A)  # (3, n*n): plane coefficients from the samples
        Z = self.height(x[..., None] + du, y[..., None] + dv)
        coef = Z @ fit.T
        return normal_from_gradient(coef[..., 0], coef[..., 1])

    def point(self, x, y) -> np.ndarray:
        """p_W = (x, y, z(x, y)) of the top surface: shape (..., 3) [m]."""
        x, y = _as_arrays(x, y)
        return np.stack([x, y, self.height(x, y)], axis=-1)

    def contains(self, x, y, margin: float = 0.0) -> np.ndarray:
        """True where (x, y) lies inside the probed region shrunk by ``margin`` [m]."""
        x, y = _as_arrays(x, y)
        x0, y0, x1, y1 = self.region
        return (x >= x0 + margin) & (x <= x1 - margin) & (y >= y0 + margin) & (y <= y1 - margin)

    @property
    def centre(self) -> tuple[float, float]:
        """Centre (x, y) of the probed region in W [m]."""
        x0, y0, x1, y1 = self.region
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    @property
    def size(self) -> tuple[float, float]:
        """Side lengths (sx, sy) of the probed region [m]."""
        x0, y0, x1, y1 = self.region
        return (x1 - x0, y1 - y0)

    def grid(self, nx: int, ny: int, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """A regular grid over the region shrunk by ``margin``: X, Y of shape (ny, nx) [m]."""
        x0, y0, x1, y1 = self.region
        xs = np.linspace(x0 + margin, x1 - margin, int(nx))
        ys = np.linspace(y0 + margin, y1 - margin, int(ny))
        return np.meshgrid(xs, ys)

    def probe_grid(self, lines: int, points: int, margin: float = 0.0,
                   pad_radius: float = 0.0, region: Region | None = None):
        """Exact contacts of a survey of ``lines`` lines (along y) of ``points`` points (along x)
        over ``region`` (x0, y0, x1, y1) in W [m] (None: the surface's probed region).

        Returns ``(p_W, n_W)``, each of shape (lines, points, 3): line i at
        y = y0 + margin + i * (sy - 2 margin) / (lines - 1), points evenly spaced along x,
        the way the thesis collects lines of points (thesis 5.1). No noise is added.
        n_W is :meth:`normal`, or with ``pad_radius`` > 0 :meth:`pad_normal` over that radius
        (for scanned meshes, whose single faces are noisy; at most ``PAD_FIT_RADIUS`` keeps it
        defined on a whole mesh window).
        """
        if lines < 1 or points < 1:
            raise input_error(
                f"a survey of {lines} lines x {points} points is empty",
                where=f"{self.name} probe_grid", fix="ask for at least 1 line of 1 point")
        x0, y0, x1, y1 = self.region if region is None else region
        xs = np.linspace(x0 + margin, x1 - margin, points) if points > 1 else np.array(
            [0.5 * (x0 + x1)])
        ys = np.linspace(y0 + margin, y1 - margin, lines) if lines > 1 else np.array(
            [0.5 * (y0 + y1)])
        X, Y = np.meshgrid(xs, ys)
        if pad_radius > 0:
            return self.point(X, Y), self.pad_normal(X, Y, radius=pad_radius)
        return self.point(X, Y), self.normal(X, Y)

    def max_slope_deg(self, n: int = 161) -> float:
        """Steepest slope over the region [deg], sampled on an n x n grid (boundary included)."""
        X, Y = self.grid(n, n)
        zx, zy = self.gradient(X, Y)
        return float(np.degrees(np.arctan(np.nanmax(np.hypot(zx, zy)))))

    def height_range(self, n: int = 161) -> tuple[float, float]:
        """(lowest, highest) height over the region [m], sampled on an n x n grid."""
        X, Y = self.grid(n, n)
        Z = self.height(X, Y)
        return float(np.nanmin(Z)), float(np.nanmax(Z))

    # -- the solid ----------------------------------------------------------------------------

    def mesh(self, resolution: int | Sequence[int] = 40,
             extend: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """A closed, outward-oriented triangle mesh of the solid under the top surface, in W.

        The top is the height field sampled on a (nx + 1) x (ny + 1) grid (``resolution`` =
        nx = ny cells, or a pair (nx, ny)) over the region grown by ``extend`` [m] on every side
        (so a pad probing near the region's edge still rests on the surface; the formulas
        continue outside the region), two triangles per cell; four vertical sides join its
        boundary to a flat bottom at z = ``bottom``, whose fan centre is one extra vertex.
        Every edge is shared by exactly two triangles with opposite directions (watertight,
        consistently oriented), the signed volume is positive and every vertex of the top lies
        exactly on the surface (between vertices the error is the chord sag, about
        curvature * cell^2 / 8).

        Returns:
            vertices (N, 3) float [m] and triangles (M, 3) int (counter-clockwise seen from
            outside).
        """
        nx, ny = _resolution_pair(resolution, self.name)
        extend = _scalar(extend, "extend", self.name, 0.0)
        x0, y0, x1, y1 = self.region
        x0, y0, x1, y1 = x0 - extend, y0 - extend, x1 + extend, y1 + extend
        xs = np.linspace(x0, x1, nx + 1)
        ys = np.linspace(y0, y1, ny + 1)
        X, Y = np.meshgrid(xs, ys, indexing="ij")  # X[i, j] = xs[i]
        Z = self.height(X, Y)
        if not np.all(np.isfinite(Z)):
            raise input_error(
                f"the top surface has no height at {int(np.sum(~np.isfinite(Z)))} grid points",
                where=f"surface {self.name!r}, region {self.region} grown by {extend:g} m",
                fix="choose a region (and extend) that lies wholly on the object's top surface")
        if np.min(Z) < self.bottom + MIN_THICKNESS:
            raise input_error(
                f"the top surface comes down to z = {np.min(Z):.4f} m, within "
                f"{MIN_THICKNESS * 1e3:.0f} mm of the bottom z = {self.bottom:.4f} m",
                where=f"surface {self.name!r}",
                fix="raise 'base' or lower 'bottom' so the solid has a thickness")
        top = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)

        def idx(i, j):
            return np.asarray(i) * (ny + 1) + np.asarray(j)

        I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        a, b, c, d = idx(I, J), idx(I + 1, J), idx(I + 1, J + 1), idx(I, J + 1)
        tris_top = np.concatenate([
            np.stack([a, b, c], axis=-1).reshape(-1, 3),
            np.stack([a, c, d], axis=-1).reshape(-1, 3),
        ])
        # Boundary ring, counter-clockwise seen from above, no repeated corner.
        ring = np.concatenate([
            idx(np.arange(0, nx), 0),
            idx(nx, np.arange(0, ny)),
            idx(np.arange(nx, 0, -1), ny),
            idx(0, np.arange(ny, 0, -1)),
        ])
        n_top = top.shape[0]
        n_ring = ring.size
        bottom_ring = top[ring].copy()
        bottom_ring[:, 2] = self.bottom
        centre = np.array([[0.5 * (x0 + x1), 0.5 * (y0 + y1), self.bottom]])
        vertices = np.concatenate([top, bottom_ring, centre])
        t0 = ring
        t1 = np.roll(ring, -1)
        b0 = n_top + np.arange(n_ring)
        b1 = n_top + np.roll(np.arange(n_ring), -1)
        c = np.full(n_ring, n_top + n_ring)
        tris_side = np.concatenate([np.stack([t0, b0, b1], 1), np.stack([t0, b1, t1], 1)])
        tris_bottom = np.stack([c, b1, b0], 1)
        triangles = np.concatenate([tris_top, tris_side, tris_bottom]).astype(np.int64)
        return vertices, triangles

    def write_obj(self, path, resolution: int | Sequence[int] = 40, extend: float = 0.0) -> Path:
        """Write :meth:`mesh` as a Wavefront OBJ (metres, frame W), atomically; return the path."""
        vertices, triangles = self.mesh(resolution, extend)
        return write_obj(path, vertices, triangles, comment=(
            f"palpate surface {self.name!r}: solid under the top surface over region "
            f"{tuple(round(v, 6) for v in self.region)} grown by {extend:g} m, metres, "
            f"frame W (arm base_link)"))


def _resolution_pair(resolution, name: str) -> tuple[int, int]:
    if np.ndim(resolution) == 0:
        pair = (resolution, resolution)
    else:
        pair = tuple(resolution)
    if len(pair) != 2 or not all(float(v).is_integer() and int(v) >= 1 for v in pair):
        raise input_error(
            f"mesh resolution {resolution!r} is not a positive cell count",
            where=f"surface {name!r} mesh", fix="pass an integer >= 1 or a pair (nx, ny)")
    return int(pair[0]), int(pair[1])


def write_obj(path, vertices: np.ndarray, triangles: np.ndarray, comment: str = "") -> Path:
    """Write a triangle mesh as OBJ text (1-based faces, coordinates round-trip exactly),
    atomically, through the one mesh writer (:mod:`palpate.mesh_io`). Units as given."""
    path = Path(path)
    atomic_write_bytes(path, obj_bytes(vertices, triangles, comment=comment, digits=17))
    return path


def _pair(value, key: str, name: str, positive: bool = False) -> tuple[float, float]:
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        pair = ()
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair) or (
            positive and min(pair) <= 0):
        kind = "two positive lengths" if positive else "two coordinates"
        raise input_error(f"{key} is {value!r}, not {kind}", where=f"surface {name!r}, {key}",
                          fix=f"give {key} as [x, y] in metres")
    return pair


def _scalar(value, key: str, name: str, minimum: float | None = None,
            exclusive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    bad = not math.isfinite(v) or (minimum is not None and (
        v <= minimum if exclusive else v < minimum))
    if bad:
        bound = "" if minimum is None else (f" above {minimum:g}" if exclusive
                                            else f" of at least {minimum:g}")
        raise input_error(f"{key} is {value!r}", where=f"surface {name!r}, {key}",
                          fix=f"give a finite number{bound}")
    return v

