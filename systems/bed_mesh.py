"""A 3D-printer bed-mesh interpolator: the bicubic cardinal spline over a probed grid.

The benchmark baseline 3D-printer users rely on (Klipper's ``bed_mesh`` ``algorithm: bicubic``,
``bicubic_tension: 0.2`` by default), written here from the spline's definition:

- along one grid direction, between nodes z_k and z_{k+1} (parameter t in [0, 1]), the cubic
  Hermite curve with the cardinal tangents m_k = tau (z_{k+1} - z_{k-1}):
  z(t) = h00(t) z_k + h10(t) m_k + h01(t) z_{k+1} + h11(t) m_{k+1},
  h00 = 2t^3 - 3t^2 + 1, h10 = t^3 - 2t^2 + t, h01 = -2t^3 + 3t^2, h11 = t^3 - t^2
  (tau = 0.5 is the Catmull-Rom spline, tau = 0 piecewise cubic with flat tangents);
- at the grid's ends the missing neighbour is the end node itself (z_{-1} = z_0);
- the surface is the tensor product: the spline along each line evaluated at the query's
  index parameter, then the spline across the lines through those values.

It uses the heights only (a bed probe measures no normal). Frames: contacts and queries in W
(``base_link``), metres. The grid is the survey's (line, index) lattice; (x, y) maps to the
lattice parameters (index u, line v) by the affine least-squares fit of the contacts' x, y to
their (u, v), so a rotated or slightly irregular grid works; NaN outside the grid.
"""

from __future__ import annotations

import numpy as np

#: Klipper's default ``bicubic_tension``.
DEFAULT_TENSION = 0.2


def _hermite_weights(t: np.ndarray) -> np.ndarray:
    t2, t3 = t * t, t * t * t
    return np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2], -1)


def cardinal_spline(values: np.ndarray, s: np.ndarray, tension: float = DEFAULT_TENSION
                    ) -> np.ndarray:
    """Evaluate the cardinal spline through ``values`` (..., K) on nodes 0..K-1 at parameters
    s (...) in [0, K-1] (broadcast against values' leading axes)."""
    values = np.asarray(values, float)
    K = values.shape[-1]
    if K == 1:
        return np.broadcast_to(values[..., 0], np.broadcast_shapes(values.shape[:-1],
                                                                   np.shape(s)))
    s = np.clip(s, 0.0, K - 1.0)
    k = np.minimum(np.floor(s).astype(int), K - 2)
    t = s - k
    padded = np.concatenate([values[..., :1], values, values[..., -1:]], axis=-1)  # z_-1 = z_0
    shape = np.broadcast_shapes(values.shape[:-1], s.shape)
    padded = np.broadcast_to(padded, shape + (K + 2,))
    k, t = np.broadcast_to(k, shape), np.broadcast_to(t, shape)

    def node(j):                                  # z_j for j in [-1, K]
        return np.take_along_axis(padded, (j + 1)[..., None], axis=-1)[..., 0]

    z0, z1 = node(k), node(k + 1)
    m0 = tension * (z1 - node(k - 1))
    m1 = tension * (node(k + 2) - z0)
    w = _hermite_weights(t)
    return w[..., 0] * z0 + w[..., 1] * m0 + w[..., 2] * z1 + w[..., 3] * m1


class BedMesh:
    """Bicubic cardinal-spline height field over a probed grid (see the module docstring)."""

    method = "bed_mesh_bicubic"

    def __init__(self, p_W, lines, indices, tension: float = DEFAULT_TENSION):
        p_W = np.asarray(p_W, float).reshape(-1, 3)
        lines = np.asarray(lines, int)
        indices = np.asarray(indices, int)
        self.lines = np.unique(lines)
        self.indices = np.unique(indices)
        Z = np.full((len(self.lines), len(self.indices)), np.nan)
        v = np.searchsorted(self.lines, lines)
        u = np.searchsorted(self.indices, indices)
        Z[v, u] = p_W[:, 2]
        if not np.isfinite(Z).all():
            raise ValueError("BedMesh: the survey is not a full grid (a probe is missing)")
        self.Z = Z
        self.tension = float(tension)
        # Affine map (u, v, 1) -> (x, y) by least squares, and its inverse.
        A = np.column_stack([u, v, np.ones(len(u))]).astype(float)
        M, *_ = np.linalg.lstsq(A, p_W[:, :2], rcond=None)          # (3, 2)
        J = M[:2].T                                                  # d(x, y)/d(u, v)
        if abs(np.linalg.det(J)) < 1e-15:
            raise ValueError("BedMesh: the grid needs 2 or more lines and points")
        self._J_inv = np.linalg.inv(J)
        self._offset = M[2]

    def height(self, x, y) -> np.ndarray:
        """Interpolated z_W above (x, y) [m]; NaN outside the grid."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        uv = (np.stack([x, y], -1) - self._offset) @ self._J_inv.T
        u, v = uv[..., 0], uv[..., 1]
        nu, nv = len(self.indices) - 1, len(self.lines) - 1
        eps = 1e-9
        inside = (u >= -eps) & (u <= nu + eps) & (v >= -eps) & (v <= nv + eps)
        # Along each line at u, then across the lines at v.
        rows = cardinal_spline(self.Z[None, :, :], u.reshape(-1)[:, None], self.tension)  # (M, L)
        z = cardinal_spline(rows, v.reshape(-1), self.tension).reshape(x.shape)
        return np.where(inside, z, np.nan)
