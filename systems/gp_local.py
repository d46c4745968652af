"""The normal-aware GP for thousands of contacts: local experts over tiles of the region.

The exact GP (:mod:`palpate.systems.gp_surface`) factors one (3N x 3N) covariance: O(N^3) time
and O(N^2) memory, about 15 s at 400 contacts with the search and out of reach at a few
thousand. Here the contacts' bounding box in W (base_link, x forward, z up, metres) is cut into
a grid of tiles of about ``TILE_CONTACTS`` contacts each; every tile has an expert, an exact GP
(:class:`~palpate.systems.gp_surface.GPState`) of the contacts in the tile grown by a margin on
each side, all with one set of hyperparameters (searched once, on a spread subset of the
contacts, as the exact fit does: :func:`~palpate.systems.gp_kernel.search_hyperparameters`) and
one prior-mean plane of all contacts. Predictions blend the experts with a partition of unity:
in each axis the weight of tile i is 1 inside the tile and falls by a smoothstep across a band
of half-width ``delta`` around each inner tile boundary, where the next tile's weight rises by
the same amount (the weights sum to 1 everywhere; at most 2 x 2 experts at any point). The
margin (two length scales beyond the band, within 0.15-0.3 of a tile side) lets each
expert see the data on both sides of the band it blends over, so the blend agrees with the exact
GP where both run (bench/bench_surface.py: within a few percent of its RMSE).

Cost: O(N k^2) time and O(N k) memory for experts of k contacts (k about 2-3 x TILE_CONTACTS
with the margins; 2,500 contacts: about 30 experts of 100-300): linear in N. Queries cost
O(k^2) per point and expert (std) or O(k).

Mean and std at a point: mu = sum_i w_i mu_i and std^2 = sum_i w_i (std_i^2 + mu_i^2) - mu^2
(the mixture's variance: the experts' disagreement counts). Slopes are the mean's gradient
(including the weights' gradient), so the normal is that of the blended surface.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import linalg

from palpate.systems.gp_kernel import (HYPER_SEARCH_MAX, GPHyper, _query_all_cov, plane_mean,
                                       search_hyperparameters)
from palpate.systems.gp_surface import (QUERY_CHUNK, SEARCH_MAX_EXTRA_M, GPState, GPSurface,
                                        fit_gp_surface, loo_residuals)

#: Above this many contacts fit_gp_surface hands the fit over to the local experts (the exact
#: GP's limit: its factor is 1500 x 1500 at 500 contacts).
EXACT_LIMIT = 500
#: Contacts per tile (before margins) that set the tiles' grid.
TILE_CONTACTS = 50
#: Most contacts the local GP takes (palpate.io.contacts' limit of a contacts file).
MAX_CONTACTS = 200_000
#: Up to this many contacts the experts keep their Cholesky factors (at most about 50 kB per
#: contact: an expert spans at most 1.9 tile sides, 3.6 tiles' contacts); above, only their
#: weights alpha (about 0.1 kB per contact) and each factor is rebuilt when a std or a
#: leave-one-out residual needs it: memory linear with a small constant.
KEEP_FACTORS_BELOW = 5_000
#: Margin beyond the blending band: this many length scales, within [MIN, MAX] x the tile side.
MARGIN_LENGTHS = 2.0
MARGIN_MIN_FRACTION = 0.15
MARGIN_MAX_FRACTION = 0.3
#: Half-width of the blending band, as a fraction of the tile side.
BLEND_FRACTION = 0.15


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _dsmoothstep(u):
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 6.0 * u * (1.0 - u), 0.0)


class _Axis:
    """Tiles along one axis of W: inner boundaries ``cuts`` [m] and the band half-width."""

    def __init__(self, lo: float, hi: float, count: int):
        self.count = count
        self.cuts = np.linspace(lo, hi, count + 1)[1:-1]
        side = (hi - lo) / count if count else 0.0
        self.side = side
        self.delta = BLEND_FRACTION * side

    def weights(self, v):
        """(count, len(v)) weights and their derivatives d/dv [1/m] of the tiles at v."""
        v = np.asarray(v, float).reshape(-1)
        w = np.ones((self.count, len(v)))
        dw = np.zeros((self.count, len(v)))
        for b, c in enumerate(self.cuts):  # boundary between tiles b and b + 1
            u = (v - (c - self.delta)) / (2.0 * self.delta)
            s, ds = _smoothstep(u), _dsmoothstep(u) / (2.0 * self.delta)
            # product rule: each tile's weight is (rise at its left) x (fall at its right)
            dw[b] = dw[b] * (1.0 - s) - w[b] * ds
            w[b] = w[b] * (1.0 - s)
            dw[b + 1] = dw[b + 1] * s + w[b + 1] * ds
            w[b + 1] = w[b + 1] * s
        return w, dw

    def support(self, i: int) -> tuple[float, float]:
        """The open interval [m] where tile i's weight is not zero."""
        lo = -np.inf if i == 0 else self.cuts[i - 1] - self.delta
        hi = np.inf if i == self.count - 1 else self.cuts[i] + self.delta
        return lo, hi

    def weight(self, i: int, v):
        """Tile i's weight at v and its derivative d/dv [1/m] (one row of :meth:`weights`)."""
        v = np.asarray(v, float).reshape(-1)
        w, dw = np.ones(len(v)), np.zeros(len(v))
        if i > 0:  # rising across the boundary with tile i - 1
            u = (v - (self.cuts[i - 1] - self.delta)) / (2.0 * self.delta)
            w, dw = _smoothstep(u), _dsmoothstep(u) / (2.0 * self.delta)
        if i < self.count - 1:  # falling across the boundary with tile i + 1
            u = (v - (self.cuts[i] - self.delta)) / (2.0 * self.delta)
            s, ds = _smoothstep(u), _dsmoothstep(u) / (2.0 * self.delta)
            w, dw = w * (1.0 - s), dw * (1.0 - s) - w * ds
        return w, dw

    def span(self, i: int, margin: float) -> tuple[float, float]:
        """The interval of tile i's expert data [m]: its support grown by ``margin``."""
        lo = -np.inf if i == 0 else self.cuts[i - 1] - self.delta - margin
        hi = np.inf if i == self.count - 1 else self.cuts[i] + self.delta + margin
        return lo, hi


def _expert_height_std(e: GPSurface, q, want_std: bool):
    """An expert's (mean, std or None) at points q (m, 2): GPSurface._height_std's numbers,
    with the kernel's three columns per contact computed from the coordinate differences
    directly (no (m, k, 2) difference array, no stacking for the mean alone)."""
    length, signal = e.hyper.crossed()
    inv_l2 = 1.0 / (length * length)
    dx = q[:, 0, None] - e.X[None, :, 0]
    dy = q[:, 1, None] - e.X[None, :, 1]
    k = (signal * signal) * np.exp(-0.5 * (dx * dx + dy * dy) * inv_l2)
    kx = k * dx * inv_l2
    ky = k * dy * inv_l2
    a = e._alpha.reshape(-1, 3)
    z = e._plane_at(q) + k @ a[:, 0] + kx @ a[:, 1] + ky @ a[:, 2]
    if not want_std:
        return z, None
    Kf = np.empty(k.shape + (3,))
    Kf[..., 0], Kf[..., 1], Kf[..., 2] = k, kx, ky
    v = linalg.solve_triangular(e._chol, Kf.reshape(len(q), -1).T, lower=True,
                                check_finite=False)
    var = e.hyper.signal_m ** 2 - np.einsum("ij,ij->j", v, v)
    return z, np.sqrt(np.maximum(var, 0.0))


class LocalGPSurface(GPSurface):
    """Posterior height field z = f(x, y) in W [m] blended from local exact GPs (experts).

    Same reading interface as :class:`~palpate.systems.gp_surface.GPSurface` (height, std,
    slopes, normal_at, height_grid, mesh, inside, to_json, conservative mode); ``experts[i][j]``
    is tile (i, j)'s :class:`GPSurface` and ``owners[i][j]`` the indices of its contacts.
    """

    def __init__(self, X, plane, hyper: GPHyper, axes, experts, owners, *,
                 conservative_k: float = GPSurface.CONSERVATIVE_K, nll: float = float("nan"),
                 refactor=None):
        super().__init__(X, plane, hyper, None, None, conservative_k=conservative_k, nll=nll)
        self.axes = axes
        self.experts = experts
        self.owners = owners
        self._refactor = refactor  # (i, j) -> the expert's Cholesky factor, when not kept

    def _expert(self, i: int, j: int, want_factor: bool) -> GPSurface:
        """Tile (i, j)'s expert, with its factor when ``want_factor`` (rebuilt when the fit
        kept only the weights alpha: linear memory for many contacts)."""
        e = self.experts[i][j]
        if want_factor and e._chol is None:
            e = GPSurface(e.X, e.plane, e.hyper, self._refactor(i, j), e._alpha,
                          conservative_k=e.conservative_k, nll=e.nll)
        return e

    def _blend(self, q, want_std: bool, want_slopes: bool = False):
        """(z, std or None, (gx, gy) or None) at points q (m, 2): expert by expert over the
        points in its support (each expert's factor rebuilt at most once per call)."""
        ax, ay = self.axes
        m = len(q)
        z = np.zeros(m)
        second = np.zeros(m) if want_std else None
        gx = np.zeros(m) if want_slopes else None
        gy = np.zeros(m) if want_slopes else None
        order = np.argsort(q[:, 0], kind="stable")
        x_sorted = q[order, 0]
        for i in range(ax.count):
            lo, hi = ax.support(i)
            ids = order[np.searchsorted(x_sorted, lo, "right"):
                        np.searchsorted(x_sorted, hi, "left")]
            if not len(ids):
                continue
            wx, dwx = ax.weight(i, q[ids, 0])
            for j in range(ay.count):
                wy, dwy = ay.weight(j, q[ids, 1])
                w = wx * wy
                use = np.flatnonzero(w > 0.0)
                if not len(use):
                    continue
                e = self._expert(i, j, want_std)
                for c in range(0, len(use), QUERY_CHUNK):
                    u = use[c:c + QUERY_CHUNK]
                    at, qc, wu = ids[u], q[ids[u]], w[u]
                    if want_slopes:  # heights and slopes from one covariance
                        k = len(qc)
                        pred = _query_all_cov(qc, e.X, e.hyper) @ e._alpha
                        zi = e._plane_at(qc) + pred[:k]
                        gxi, gyi = e.plane[1] + pred[k:2 * k], e.plane[2] + pred[2 * k:]
                        if want_std:
                            si = e._height_std(qc, True)[1]
                    else:
                        zi, si = _expert_height_std(e, qc, want_std)
                    z[at] += wu * zi
                    if want_std:
                        second[at] += wu * (si * si + zi * zi)
                    if want_slopes:
                        gx[at] += wu * gxi + dwx[u] * wy[u] * zi
                        gy[at] += wu * gyi + wx[u] * dwy[u] * zi
        std = None
        if want_std:
            std = np.sqrt(np.maximum(second - z * z, 0.0))
        return z, std, (gx, gy)

    def _height_std(self, q, want_std: bool):
        z, s, _ = self._blend(q, want_std)
        return z, s

    def slopes(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Slopes (df/dx, df/dy) of the blended mean surface above (x, y) in W."""
        shape, q = self._points(x, y)
        _, _, (gx, gy) = self._blend(q, False, want_slopes=True)
        return gx.reshape(shape), gy.reshape(shape)

    def height_grid(self, xs, ys) -> np.ndarray:
        """Posterior mean on the lattice xs (nx,) x ys (ny,) [m], "ij" indexing: each expert
        on the sub-lattice where its weight is not zero (:meth:`GPSurface.height_grid`)."""
        xs = np.asarray(xs, float).reshape(-1)
        ys = np.asarray(ys, float).reshape(-1)
        ax, ay = self.axes
        wx, _ = ax.weights(xs)
        wy, _ = ay.weights(ys)
        H = np.zeros((len(xs), len(ys)))
        for i in range(ax.count):
            ix = np.flatnonzero(wx[i] > 0.0)
            if not len(ix):
                continue
            for j in range(ay.count):
                iy = np.flatnonzero(wy[j] > 0.0)
                if not len(iy):
                    continue
                Hij = self.experts[i][j].height_grid(xs[ix], ys[iy])
                H[np.ix_(ix, iy)] += wx[i][ix][:, None] * wy[j][iy][None, :] * Hij
        return H

    def loo_residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """Leave-one-out residuals (heights (N,) [m], slopes (N, 2)) of every contact within
        the expert of the tile that holds it (closed form, R&W eq. 5.12, per expert)."""
        rz = np.zeros(len(self.X))
        rg = np.zeros((len(self.X), 2))
        ax, ay = self.axes
        home_x = np.searchsorted(ax.cuts, self.X[:, 0])
        home_y = np.searchsorted(ay.cuts, self.X[:, 1])
        for i in range(ax.count):
            for j in range(ay.count):
                own = self.owners[i][j]
                home = (home_x[own] == i) & (home_y[own] == j)
                if not home.any():
                    continue
                ez, eg = loo_residuals(self._expert(i, j, True))
                rz[own[home]] = ez[home]
                rg[own[home]] = eg[home]
        return rz, rg

    def to_json(self) -> dict:
        out = super().to_json()
        sizes = [len(o) for row in self.owners for o in row]
        out["local_experts"] = {
            "tiles": [self.axes[0].count, self.axes[1].count],
            "contacts_per_expert": [int(min(sizes)), int(max(sizes))],
            "blend_half_width_m": [float(self.axes[0].delta), float(self.axes[1].delta)],
            "note": "local exact GPs over tiles, blended (systems/gp_local.py)"}
        return out


def tile_counts(n: int, width: float, height: float,
                tile_contacts: int = TILE_CONTACTS) -> tuple[int, int]:
    """(tiles along x, along y) for n contacts over a width x height [m] box: about
    ``tile_contacts`` contacts per tile, tiles as square as the box allows."""
    tiles = max(1, n / tile_contacts)
    width, height = max(width, 1e-12), max(height, 1e-12)
    nx = max(1, int(round(math.sqrt(tiles * width / height))))
    ny = max(1, int(round(tiles / nx)))
    return nx, ny


def fit_local_gp_surface(p_W, n_W, *, hyper: GPHyper | None = None,
                         sigma_p_bounds_m=(1e-5, 1.0e-3), sigma_n_bounds_rad=(1e-3, 0.1),
                         conservative_k: float = GPSurface.CONSERVATIVE_K,
                         warm_start: GPHyper | None = None, footprint_m: float | None = None,
                         max_search_contacts: int = HYPER_SEARCH_MAX, plane: str = "mean",
                         extra_var=None, tile_contacts: int = TILE_CONTACTS) -> LocalGPSurface:
    """Fit the local-experts GP to contacts p_W (N, 3) [m], n_W (N, 3) outward unit normals in
    W; the arguments as :func:`palpate.systems.gp_surface.fit_gp_surface`'s (the same search of
    the hyperparameters on a spread subset), ``tile_contacts`` the contacts per tile. Raises
    ValueError with fewer than 2 contacts or more than ``MAX_CONTACTS``."""
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    n = len(p_W)
    if n < 2:
        raise ValueError(f"fit_local_gp_surface: {n} contact(s); need at least 2")
    if n > MAX_CONTACTS:
        raise ValueError(f"fit_local_gp_surface: {n} contacts, above the limit of "
                         f"{MAX_CONTACTS}")
    extra = None if extra_var is None else np.asarray(extra_var, float).reshape(-1, 3)
    nll = float("nan")
    if hyper is None:
        if footprint_m is None:
            footprint_m = warm_start.footprint_m if warm_start is not None else 0.0
        sel = np.ones(n, bool)
        if extra is not None:
            clean = extra[:, 0] < SEARCH_MAX_EXTRA_M ** 2
            if clean.sum() >= 4:
                sel = clean
        hyper, nll = search_hyperparameters(
            p_W[sel], n_W[sel], sigma_p_bounds_m=sigma_p_bounds_m,
            sigma_n_bounds_rad=sigma_n_bounds_rad, warm_start=warm_start,
            footprint_m=footprint_m, max_contacts=max_search_contacts, plane=plane)
    plane_coef = plane_mean(p_W, n_W, plane)
    X = p_W[:, :2]
    lo, hi = X.min(axis=0), X.max(axis=0)
    nx, ny = tile_counts(n, *(hi - lo), tile_contacts=tile_contacts)
    axes = (_Axis(lo[0], hi[0], nx), _Axis(lo[1], hi[1], ny))
    length = hyper.crossed()[0]
    margins = [float(np.clip(MARGIN_LENGTHS * length, MARGIN_MIN_FRACTION * a.side,
                             MARGIN_MAX_FRACTION * a.side)) for a in axes]
    keep = n <= KEEP_FACTORS_BELOW
    experts, owners = [], []

    def factor(own):
        state = GPState(hyper, plane_coef, capacity=len(own))
        state.add(p_W[own], n_W[own], None if extra is None else extra[own])
        return state

    for i in range(nx):
        x0, x1 = axes[0].span(i, margins[0])
        in_x = (X[:, 0] >= x0) & (X[:, 0] <= x1)
        row_e, row_o = [], []
        for j in range(ny):
            y0, y1 = axes[1].span(j, margins[1])
            own = np.flatnonzero(in_x & (X[:, 1] >= y0) & (X[:, 1] <= y1))
            if len(own) < 2:  # an empty corner of the box: take the nearest contacts
                centre = np.array([(max(x0, lo[0]) + min(x1, hi[0])) / 2,
                                   (max(y0, lo[1]) + min(y1, hi[1])) / 2])
                own = np.argsort(np.sum((X - centre) ** 2, axis=1))[:min(n, 8)]
            e = factor(own).surface(conservative_k=conservative_k, nll=nll)
            if not keep:
                e._chol = None
            row_e.append(e)
            row_o.append(own)
        experts.append(row_e)
        owners.append(row_o)
    def refactor(i, j):
        return factor(owners[i][j]).surface()._chol

    return LocalGPSurface(X, plane_coef, hyper, axes, experts, owners,
                          conservative_k=conservative_k, nll=nll, refactor=refactor)


def fit_surface_gp(p_W, n_W, **options) -> GPSurface | LocalGPSurface:
    """The GP of contacts p_W (N, 3) [m], n_W (N, 3) outward unit normals in W, with the
    options of :func:`palpate.systems.gp_surface.fit_gp_surface`: that exact GP up to
    ``EXACT_LIMIT`` contacts, above it the local experts of :func:`fit_local_gp_surface` (the
    same interface: height, slopes, std, leave-one-out residuals)."""
    if len(np.asarray(p_W, dtype=float).reshape(-1, 3)) > EXACT_LIMIT:
        return fit_local_gp_surface(p_W, n_W, **options)
    return fit_gp_surface(p_W, n_W, **options)
