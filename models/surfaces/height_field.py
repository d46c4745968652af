"""The height field of a triangle mesh in W (metres): the top hits of vertical rays
(:class:`VerticalRayCaster`: z and the hit triangle's plane) and the largest all-True block of
a sample mask (the probe-able window of a mesh surface, the free part of a placement grid).
"""

from __future__ import annotations

import numpy as np

from palpate.models.surfaces.base import _as_arrays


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


def largest_rectangle(good: np.ndarray) -> tuple[int, int, int, int]:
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
