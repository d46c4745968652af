"""Scanned or user meshes as truth surfaces: OBJ reading, placement in W, vertical ray casting.

Frame W, metres (the table top at z = 0); see :class:`MeshSurface`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from palpate.errors import input_error
from palpate.models.surfaces.base import (DEFAULT_CENTRE, DEFAULT_SIZE, PAD_FIT_RADIUS, Region,
                                          Surface, _as_arrays, _pair, _scalar, write_obj)


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of a Wavefront OBJ file, units as stored.

    Reads ``v`` and ``f`` statements (``f 1/2/3 ...`` index forms, negative relative indices,
    polygons split into fans); everything else (normals, texture coordinates, materials, groups)
    is ignored. Raises :class:`InputError` naming the file and line for anything unreadable.
    """
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise input_error(f"cannot read the mesh file ({error.strerror or error})", where=where,
                          fix="give the path of a readable Wavefront .obj file") from None
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            try:
                xyz = [float(t) for t in fields[1:4]]
            except ValueError:
                xyz = []
            if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
                raise input_error(f"vertex {' '.join(fields[1:4])!r} is not three numbers",
                                  where=f"{where} line {number}",
                                  fix="write vertices as 'v x y z'")
            vertices.append(xyz)
        elif fields[0] == "f":
            ids = []
            for token in fields[1:]:
                head = token.split("/")[0]
                try:
                    k = int(head)
                except ValueError:
                    k = 0
                if k == 0:
                    raise input_error(f"face index {token!r} is not a vertex number",
                                      where=f"{where} line {number}",
                                      fix="write faces as 'f i j k' with 1-based vertex numbers")
                k = k - 1 if k > 0 else len(vertices) + k
                if not 0 <= k < len(vertices):
                    raise input_error(
                        f"face index {token!r} names no vertex defined so far "
                        f"({len(vertices)} vertices)", where=f"{where} line {number}",
                        fix="define vertices before the faces that use them")
                ids.append(k)
            if len(ids) < 3:
                raise input_error("a face has fewer than 3 vertices",
                                  where=f"{where} line {number}",
                                  fix="give each face at least 3 vertex numbers")
            faces.extend([ids[0], ids[i], ids[i + 1]] for i in range(1, len(ids) - 1))
    if not faces:
        raise input_error("the file has no faces", where=where,
                          fix="give a triangle mesh in Wavefront .obj format ('v' and 'f' lines)")
    return np.asarray(vertices, float), np.asarray(faces, np.int64)


MESH_SUFFIXES = (".obj", ".stl", ".ply")
"""File types a mesh surface is read from: Wavefront OBJ (our reader), STL and PLY (trimesh)."""


def _check_stl_layout(path: Path) -> None:
    """Refuse an STL that is neither binary (an 80-byte header, a uint32 triangle count N, then
    N 50-byte records: exactly 84 + 50 N bytes) nor ASCII text starting with ``solid``, with a
    sentence naming what the bytes say (trimesh would otherwise guess an encoding)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(84)
    except OSError:
        return                                  # read_mesh names the OSError itself
    if head.lstrip()[:5].lower() == b"solid":
        try:
            path.read_bytes().decode("ascii")
            return                              # ASCII STL: trimesh parses it
        except UnicodeDecodeError as error:
            if size >= 84 and size == 84 + 50 * int.from_bytes(head[80:84], "little"):
                return                          # a binary STL whose header says "solid"
            raise input_error(f"starts like an ASCII STL ('solid') but byte {error.start} is "
                              "not ASCII text, and its size fits no binary STL", where=str(path),
                              fix="export the mesh again as ASCII or binary STL") from None
    if size < 84:
        raise input_error(f"is {size} bytes: too short for a binary STL (84-byte header) and "
                          "not ASCII STL text", where=str(path),
                          fix="export the mesh again as a binary or ASCII STL")
    n = int.from_bytes(head[80:84], "little")
    if size != 84 + 50 * n:
        raise input_error(f"is not a whole binary STL: its header counts {n} triangles, i.e. "
                          f"{84 + 50 * n} bytes, but the file has {size} (truncated or corrupt), "
                          "and it is not ASCII STL text", where=str(path),
                          fix="export the mesh again as a binary or ASCII STL")


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of an OBJ, STL (ASCII or binary) or PLY file, units
    as stored. OBJ goes through :func:`read_obj`; STL and PLY through trimesh (vertices merged
    as stored, no repair). Raises :class:`InputError` naming the file for anything unreadable."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix not in MESH_SUFFIXES:
        raise input_error(f"{path.name!r} is not a mesh file this reader knows "
                          f"({suffix or 'no suffix'})", where=str(path),
                          fix="give a .obj, .stl or .ply triangle mesh")
    if suffix == ".stl":
        _check_stl_layout(path)
    try:
        import trimesh

        mesh = trimesh.load(str(path), file_type=suffix[1:], force="mesh", process=False)
        vertices = np.asarray(mesh.vertices, float)
        faces = np.asarray(mesh.faces, np.int64)
    except OSError as error:
        raise input_error(f"cannot read the mesh file ({error.strerror or error})",
                          where=str(path),
                          fix=f"give the path of a readable {suffix} file") from None
    except Exception as error:   # trimesh raises plain exceptions on malformed files
        raise input_error(f"cannot parse the mesh ({type(error).__name__}: {error})",
                          where=str(path),
                          fix=f"give a valid {suffix[1:].upper()} triangle mesh") from None
    if faces.ndim != 2 or len(faces) == 0 or faces.shape[1] != 3:
        raise input_error("the file has no triangles", where=str(path),
                          fix=f"give a {suffix[1:].upper()} file with triangle faces")
    if not np.all(np.isfinite(vertices)):
        raise input_error("the file has non-finite vertex coordinates", where=str(path),
                          fix="remove NaN or infinite vertices")
    return vertices, faces


def write_mesh(path, vertices: np.ndarray, triangles: np.ndarray, comment: str = "") -> Path:
    """Write a triangle mesh as OBJ (coordinates round-trip exactly), STL (binary) or PLY
    (ASCII) by the path's suffix, atomically, through the one mesh writer
    (:mod:`palpate.io.meshes`); units as given."""
    from palpate.io import meshes as mesh_io

    path = Path(path)
    options = {"digits": 17} if path.suffix.lower() == ".obj" else {}
    return mesh_io.write_mesh(path, vertices, triangles, comment=comment, **options)


def rotation_rpy(rpy_deg: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for fixed-axis roll, pitch, yaw in degrees (Drake's RPY)."""
    r, p, y = np.radians(np.asarray(rpy_deg, float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


class VerticalRayCaster:
    """Top hits of vertical rays (downward, from z = +inf) on a triangle mesh in W.

    The triangles' footprints are binned into a uniform grid over their xy bounding box (cell
    half the median footprint size); a query tests only the triangles of its cell with a
    2-D barycentric point-in-triangle test (edges inclusive to 1e-12) and keeps the highest
    hit. Vertical triangles (|n_z| < 1e-12 |n|) are never hit. Vectorised in chunks.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray):
        self.vertices = np.asarray(vertices, float)
        self.triangles = np.asarray(triangles, np.int64)
        p0, p1, p2 = (self.vertices[self.triangles[:, k]] for k in range(3))
        n = np.cross(p1 - p0, p2 - p0)
        norm = np.linalg.norm(n, axis=1)
        usable = np.abs(n[:, 2]) > 1e-12 * np.maximum(norm, 1e-300)
        self._ids = np.flatnonzero(usable)
        p0, p1, p2, n = p0[usable], p1[usable], p2[usable], n[usable]
        self._p0 = p0[:, :2]
        self._e1 = (p1 - p0)[:, :2]
        self._e2 = (p2 - p0)[:, :2]
        self._det = self._e1[:, 0] * self._e2[:, 1] - self._e1[:, 1] * self._e2[:, 0]
        # Plane z = a x + b y + c of each triangle.
        self._a = -n[:, 0] / n[:, 2]
        self._b = -n[:, 1] / n[:, 2]
        self._c = p0[:, 2] - self._a * p0[:, 0] - self._b * p0[:, 1]
        lo = np.minimum(np.minimum(p0, p1), p2)[:, :2]
        hi = np.maximum(np.maximum(p0, p1), p2)[:, :2]
        self._origin = lo.min(axis=0)
        extent = hi.max(axis=0) - self._origin
        size = 0.5 * float(np.median(np.max(hi - lo, axis=1))) if len(lo) else 1.0
        size = max(size, float(np.max(extent)) / 2048, 1e-9)
        self._cell = size
        self._shape = np.maximum(np.ceil(extent / size).astype(int), 1)
        i0 = np.clip(((lo - self._origin) // size).astype(int), 0, self._shape - 1)
        i1 = np.clip(((hi - self._origin) // size).astype(int), 0, self._shape - 1)
        nx_, ny_ = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        count = nx_ * ny_
        tri = np.repeat(np.arange(len(lo)), count)
        offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        cx = i0[tri, 0] + offset % nx_[tri]
        cy = i0[tri, 1] + offset // nx_[tri]
        cell = cx * self._shape[1] + cy
        order = np.argsort(cell, kind="stable")
        self._cell_tris = tri[order]
        self._starts = np.searchsorted(cell[order], np.arange(self._shape[0] * self._shape[1] + 1))

    def cast(self, x, y, chunk: int = 4000) -> tuple[np.ndarray, np.ndarray]:
        """Highest hit under each (x, y): (z [m], triangle index into ``triangles`` or -1).

        Misses give z = NaN and index -1. Shapes follow the broadcast inputs.
        """
        x, y = _as_arrays(x, y)
        shape = x.shape
        xf, yf = x.ravel(), y.ravel()
        z = np.full(xf.size, np.nan)
        tri = np.full(xf.size, -1, np.int64)
        for s in range(0, xf.size, chunk):
            qx, qy = xf[s:s + chunk], yf[s:s + chunk]
            zi, ti = self._cast_chunk(qx, qy)
            z[s:s + chunk] = zi
            tri[s:s + chunk] = ti
        return z.reshape(shape), tri.reshape(shape)

    def _cast_chunk(self, qx, qy):
        nq = qx.size
        z = np.full(nq, np.nan)
        out = np.full(nq, -1, np.int64)
        gx = np.floor((qx - self._origin[0]) / self._cell).astype(np.int64)
        gy = np.floor((qy - self._origin[1]) / self._cell).astype(np.int64)
        ok = (gx >= 0) & (gx < self._shape[0]) & (gy >= 0) & (gy < self._shape[1]) & (
            np.isfinite(qx) & np.isfinite(qy))
        q = np.flatnonzero(ok)
        if q.size == 0:
            return z, out
        cell = gx[q] * self._shape[1] + gy[q]
        start = self._starts[cell]
        count = self._starts[cell + 1] - start
        pq = np.repeat(q, count)
        pos = np.repeat(start - (np.cumsum(count) - count), count) + np.arange(count.sum())
        t = self._cell_tris[pos]
        dx = qx[pq] - self._p0[t, 0]
        dy = qy[pq] - self._p0[t, 1]
        det = self._det[t]
        l1 = (dx * self._e2[t, 1] - dy * self._e2[t, 0]) / det
        l2 = (self._e1[t, 0] * dy - self._e1[t, 1] * dx) / det
        tol = 1e-12
        inside = (l1 >= -tol) & (l2 >= -tol) & (l1 + l2 <= 1 + tol)
        pq, t = pq[inside], t[inside]
        if pq.size == 0:
            return z, out
        zh = self._a[t] * qx[pq] + self._b[t] * qy[pq] + self._c[t]
        order = np.lexsort((zh, pq))
        pq, t, zh = pq[order], t[order], zh[order]
        last = np.flatnonzero(np.r_[pq[1:] != pq[:-1], True])
        z[pq[last]] = zh[last]
        out[pq[last]] = self._ids[t[last]]
        return z, out

    def plane(self, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) of the given triangles' planes; NaN for index -1."""
        tri = np.asarray(tri, np.int64)
        lookup = np.full(len(self.triangles), -1, np.int64)
        lookup[self._ids] = np.arange(self._ids.size)
        k = np.where(tri >= 0, lookup[np.maximum(tri, 0)], -1)
        a = np.where(k >= 0, self._a[np.maximum(k, 0)], np.nan)
        b = np.where(k >= 0, self._b[np.maximum(k, 0)], np.nan)
        return a, b


def _largest_rectangle(good: np.ndarray) -> tuple[int, int, int, int]:
    """(r0, c0, r1, c1) inclusive of the largest all-True axis-aligned block of a 2-D mask."""
    rows, cols = good.shape
    heights = np.zeros(cols, int)
    best = (0, (0, 0, -1, -1))
    for r in range(rows):
        heights = np.where(good[r], heights + 1, 0)
        stack: list[int] = []
        for c in range(cols + 1):
            h = heights[c] if c < cols else 0
            while stack and heights[stack[-1]] >= h:
                top = stack.pop()
                height = heights[top]
                left = stack[-1] + 1 if stack else 0
                area = height * (c - left)
                if area > best[0]:
                    best = (area, (r - height + 1, left, r, c - 1))
            stack.append(c)
    return best[1]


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
        vertices_O, triangles = _read_obj_cached(self.path)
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
        from scipy import ndimage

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
        r0, c0, r1, c1 = _largest_rectangle(good)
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


_OBJ_CACHE: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}


def _read_obj_cached(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_mesh`, remembered per (resolved path, size, mtime) for this process."""
    try:
        stat = path.stat()
        key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    except OSError:
        return read_mesh(path)  # raises the InputError naming the file
    if key not in _OBJ_CACHE:
        if len(_OBJ_CACHE) >= 8:
            _OBJ_CACHE.pop(next(iter(_OBJ_CACHE)))
        _OBJ_CACHE[key] = read_mesh(path)
    vertices, triangles = _OBJ_CACHE[key]
    return vertices.copy(), triangles.copy()




def mesh_surface(*, path, rpy_deg=(0.0, 0.0, 0.0), scale=1.0, centre=DEFAULT_CENTRE,
                 bottom=0.0, window=None, max_slope_deg=30.0, max_size=DEFAULT_SIZE,
                 name=None) -> MeshSurface:
    """Any OBJ file laid on the table (``--surface-mesh FILE.obj``); see :class:`MeshSurface`."""
    return MeshSurface(path, name=name, rpy_deg=rpy_deg, scale=scale, centre=centre,
                       bottom=bottom, window=window, max_slope_deg=max_slope_deg,
                       max_size=max_size)


