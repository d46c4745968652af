"""A normal-aware surface estimate: a Gaussian process on height with slope observations.

Beyond the thesis (chapter 4 uses only the normals to place Bezier control points between pairs
of contacts). Here every contact contributes, over the whole survey, three observations of the
height field z = f(x, y) in W (base_link, x forward, z up, metres):

- its height z_i at (x_i, y_i), and
- the two slopes of the tangent plane, from the outward normal n = (n_x, n_y, n_z):
  df/dx = -n_x / n_z and df/dy = -n_y / n_z (a plane with normal n has these slopes).

f is a plane (fitted to the data, the mean) plus a zero-mean Gaussian process with the squared
exponential kernel k(p, q) = s_f^2 exp(-|p - q|^2 / (2 l^2)) on (x, y). Derivatives of a GP are
jointly Gaussian with it, with covariances the kernel's derivatives (Rasmussen & Williams 2006,
section 9.4), so heights and slopes enter one linear system of 3N equations.

Noise model (per contact; sigma_p per axis for the position, sigma_n for each tilt of the normal):
a position error moves the point along z and across the slope, so var(z) = sigma_p^2 (1 + |g|^2);
a tilt error d(theta) changes a slope tan(theta) by sec^2(theta) d(theta), so
var(g_x) = var(g_y) = sigma_n^2 (1 + |g|^2)^2, where g is the observed slope.

The hyperparameters (l, s_f, sigma_p, sigma_n) maximise the log marginal likelihood (analytic
gradient, L-BFGS-B) unless fixed by the caller. Contacts may be scattered anywhere (no grid
needed); ``std(x, y)`` is the posterior standard deviation of f, the quantity an adaptive probe
planner maximises. Conservative mode: ``height_upper = mean + k sqrt(std^2 + (beta sigma_p)^2)``
would lie above the truth with probability Phi(k) per point if the model held exactly with
beta = 0; the std is optimistic on real surfaces (heavy tails where the smooth prior is wrong),
so k and beta are calibrated on surfaces and seeds kept apart from those that check them:
k = 4.75, beta = 0.1 hold at most 5 % of the region below the truth on every grid (3x3 to 9x14)
and noise level of the held-out set (docs/surface.md, "Conservative mode").

The kernel, the observation model and the hyperparameter search are in
:mod:`palpate.systems.gp_kernel`; this module holds the posterior (:class:`GPSurface`), its
incremental form (:class:`GPState`, :class:`GPTracker`) and what is read from it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import linalg
from scipy.spatial import ConvexHull, Delaunay

# chi2 imported with the module: a first import mid-survey would stall a real-time loop.
from scipy.stats import chi2

from palpate.systems.gp_kernel import (HYPER_SEARCH_MAX, PLANE_MEANS, GPHyper, _contact_obs,
                                       _noise_diag, _obs_cov, _query_all_cov, _query_f_cov,
                                       plane_mean, search_hyperparameters)

#: Contacts whose extra height noise (contact quality) is above this [m] are left out of the
#: hyperparameter search (edge contacts: their offset is not the surface's relief).
SEARCH_MAX_EXTRA_M = 1e-3
#: Rows of query points evaluated at once (bounds the memory of a query to O(rows x n)).
QUERY_CHUNK = 2048


class GPSurface:
    """Posterior height field z = f(x, y) in W [m] from contacts (positions and normals).

    Build with :func:`fit_gp_surface` or :class:`GPTracker`. Queries take x, y [m] arrays of any
    (equal) shape and are evaluated in chunks of ``QUERY_CHUNK`` points (memory O(chunk x n)).
    ``chol`` is the lower Cholesky factor of the observations' covariance in per-contact layout;
    the object only reads it (a tracker's later contacts are appended below it).
    """

    method = "gp"
    #: Default k and beta of the conservative mode, mean + k sqrt(std^2 + (beta sigma_p)^2):
    #: calibrated on 5 surfaces x 4 grids x (exact, 3 noisy seeds), checked on 6 other surfaces
    #: and 3 other seeds (docs/surface.md, "Conservative mode").
    CONSERVATIVE_K = 4.75
    CONSERVATIVE_NOISE_FRACTION = 0.1

    def __init__(self, X, plane, hyper: GPHyper, chol, alpha,
                 conservative_k: float = CONSERVATIVE_K, nll: float = float("nan"),
                 conservative_noise_fraction: float = CONSERVATIVE_NOISE_FRACTION):
        self.X = X
        self.plane = plane                 # (a, b_x, b_y): z = a + b_x x + b_y y
        self.hyper = hyper
        self._chol = chol
        self._alpha = alpha
        self.conservative_k = float(conservative_k)
        self.conservative_noise_fraction = float(conservative_noise_fraction)
        self.nll = nll
        self._hull_cache: list = []

    def __len__(self) -> int:
        return len(self.X)

    @property
    def _hull(self):
        if not self._hull_cache:
            X = self.X
            ok = len(X) >= 3 and np.linalg.matrix_rank(X - X.mean(0)) == 2
            self._hull_cache.append(Delaunay(X) if ok else None)
        return self._hull_cache[0]

    @staticmethod
    def _points(x, y):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape)
        x, y = np.broadcast_to(x, shape), np.broadcast_to(y, shape)
        return shape, np.stack([x.ravel(), y.ravel()], axis=-1)

    def _plane_at(self, q):
        a, bx, by = self.plane
        return a + bx * q[:, 0] + by * q[:, 1]

    def _height_std(self, q, want_std: bool):
        z = np.empty(len(q))
        s = np.empty(len(q)) if want_std else None
        for i in range(0, len(q), QUERY_CHUNK):
            qc = q[i:i + QUERY_CHUNK]
            Kf = _query_f_cov(qc, self.X, self.hyper)
            z[i:i + len(qc)] = self._plane_at(qc) + Kf @ self._alpha
            if want_std:
                v = linalg.solve_triangular(self._chol, Kf.T, lower=True, check_finite=False)
                var = self.hyper.signal_m ** 2 - np.einsum("ij,ij->j", v, v)
                s[i:i + len(qc)] = np.sqrt(np.maximum(var, 0.0))
        return z, s

    def height(self, x, y) -> np.ndarray:
        """Posterior mean of z_W above (x, y) [m]."""
        shape, q = self._points(x, y)
        return self._height_std(q, False)[0].reshape(shape)

    def std(self, x, y) -> np.ndarray:
        """Posterior standard deviation of z_W above (x, y) [m] (of f, without sensor noise)."""
        shape, q = self._points(x, y)
        return self._height_std(q, True)[1].reshape(shape)

    def height_and_std(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        shape, q = self._points(x, y)
        z, s = self._height_std(q, True)
        return z.reshape(shape), s.reshape(shape)

    def height_grid(self, xs, ys) -> np.ndarray:
        """Posterior mean on the lattice xs (nx,) x ys (ny,) [m], indexing "ij": (nx, ny).

        The SE kernel separates, k = s^2 e_x(dx) e_y(dy), so the lattice's heights are three
        matrix products over the contacts, O(nx ny n) multiply-adds and no exponential per
        lattice point (a 153 x 153 mesh over 400 contacts: about 30 MFLOP)."""
        xs = np.asarray(xs, float).reshape(-1)
        ys = np.asarray(ys, float).reshape(-1)
        length, signal = self.hyper.crossed()
        inv_l2 = 1.0 / (length * length)
        dx = xs[:, None] - self.X[None, :, 0]
        dy = ys[:, None] - self.X[None, :, 1]
        ex = np.exp(-0.5 * dx * dx * inv_l2)
        ey = np.exp(-0.5 * dy * dy * inv_l2)
        w = signal * signal * self._alpha.reshape(-1, 3)
        H = (ex * w[:, 0]) @ ey.T + (ex * dx * (inv_l2 * w[:, 1])) @ ey.T \
            + (ex * w[:, 2]) @ (ey * dy * inv_l2).T
        a, bx, by = self.plane
        return H + a + bx * xs[:, None] + by * ys[None, :]

    def upper_from(self, z, s):
        """The conservative height from the mean z and std s [m] (see :meth:`height_upper`)."""
        floor = self.conservative_noise_fraction * self.hyper.sigma_p_m
        return z + self.conservative_k * np.sqrt(np.square(s) + floor * floor)

    def height_upper(self, x, y) -> np.ndarray:
        """Conservative height mean + k sqrt(std^2 + (beta sigma_p)^2) [m], k =
        ``conservative_k``, beta = ``conservative_noise_fraction``: at most 5 % of a surveyed
        region below the truth with the defaults (calibrated, docs/surface.md)."""
        z, s = self.height_and_std(x, y)
        return self.upper_from(z, s)

    def slopes(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean slopes (df/dx, df/dy) of the surface above (x, y) in W."""
        shape, q = self._points(x, y)
        gx, gy = np.empty(len(q)), np.empty(len(q))
        for i in range(0, len(q), QUERY_CHUNK):
            qc = q[i:i + QUERY_CHUNK]
            m = len(qc)
            pred = _query_all_cov(qc, self.X, self.hyper) @ self._alpha
            gx[i:i + m] = self.plane[1] + pred[m:2 * m]
            gy[i:i + m] = self.plane[2] + pred[2 * m:]
        return gx.reshape(shape), gy.reshape(shape)

    def normal_at(self, x, y) -> np.ndarray:
        """Outward (upward) unit normal of the mean surface above (x, y), W, shape (..., 3)."""
        gx, gy = self.slopes(x, y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def inside(self, x, y) -> np.ndarray:
        """True where (x, y) lies in the convex hull of the contacts (the probed region)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        if self._hull is None:
            return np.zeros(x.shape, dtype=bool)
        return (self._hull.find_simplex(np.stack([x.ravel(), y.ravel()], -1)) >= 0
                ).reshape(x.shape)

    def mesh(self, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the mean over the contacts' convex hull (n x n lattice on its
        bounding box, triangles with all three vertices inside kept). Vertices in W [m];
        triangles counter-clockwise seen from above (outward normal up)."""
        if n < 2:
            raise ValueError(f"mesh: n={n} samples per side; use at least 2")
        lo, hi = self.X.min(axis=0), self.X.max(axis=0)
        xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        keep = self.inside(gx, gy) | _on_boundary(gx, gy, self.X)
        ids = np.arange(n * n).reshape(n, n)
        a, b, c, d = ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]
        tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                              np.stack([a, c, d], -1).reshape(-1, 3)])
        kflat = keep.ravel()
        tri = tri[kflat[tri].all(axis=1)]
        used, inverse = np.unique(tri, return_inverse=True)
        z = self.height_grid(xs, ys)
        verts = np.stack([gx.ravel(), gy.ravel(), z.ravel()], -1)[used]
        return verts, inverse.reshape(-1, 3)

    def to_json(self) -> dict:
        return {"method": self.method, "frame": "W (base_link), metres",
                "hyperparameters": dataclasses.asdict(self.hyper),
                "plane_mean": {"a_m": self.plane[0], "slope_x": self.plane[1],
                               "slope_y": self.plane[2]},
                "contacts": len(self.X), "conservative_k": self.conservative_k,
                "conservative_noise_fraction": self.conservative_noise_fraction,
                "neg_log_marginal_likelihood": self.nll}


def _on_boundary(gx, gy, X, tol=1e-9):
    """Lattice points on the hull's bounding box edges that coincide with the hull (rectangles)."""
    if len(X) < 3:
        return np.zeros(gx.shape, dtype=bool)
    try:
        hull = ConvexHull(X)
    except Exception:                                       # degenerate (collinear) contacts
        return np.zeros(gx.shape, dtype=bool)
    eq = hull.equations                                     # a x + b y + c <= 0 inside
    val = gx[..., None] * eq[:, 0] + gy[..., None] * eq[:, 1] + eq[:, 2]
    return (val <= tol * max(1.0, float(np.abs(X).max()))).all(axis=-1)


class GPState:
    """The GP posterior's sufficient statistics for a growing set of contacts, with fixed
    hyperparameters and plane mean: contact positions X (n, 2) in W [m], observations y about
    the plane (3n,) and the lower Cholesky factor L (3n, 3n) of their covariance, per-contact
    layout. :meth:`add` appends contacts by extending L (O(n^2) per contact); memory O(n^2)
    (arrays grow by doubling). Rows already written are never changed, so a
    :class:`GPSurface` made by :meth:`surface` stays valid while the state grows."""

    def __init__(self, hyper: GPHyper, plane, capacity: int = 16):
        self.hyper = hyper
        self.plane = tuple(float(v) for v in plane)
        self.n = 0
        cap = max(int(capacity), 1)
        self._X = np.empty((cap, 2))
        self._y = np.empty(3 * cap)
        self._L = np.zeros((3 * cap, 3 * cap))

    def _reserve(self, n: int):
        cap = len(self._X)
        if n <= cap:
            return
        new = max(n, 2 * cap)
        X, y, L = np.empty((new, 2)), np.empty(3 * new), np.zeros((3 * new, 3 * new))
        m = 3 * self.n
        X[:self.n], y[:m], L[:m, :m] = self._X[:self.n], self._y[:m], self._L[:m, :m]
        self._X, self._y, self._L = X, y, L

    def add(self, p_W, n_W, extra_var=None) -> tuple[float, int]:
        """Append contacts p_W (k, 3) [m], n_W (k, 3) (W). Returns (d2, dof): the squared
        Mahalanobis distance of their observations from the prediction of the contacts before
        them, and its degrees of freedom (usable observations; 0 for the first contacts).
        ``extra_var`` (k, 3): variances added to each contact's (height [m^2], slope x,
        slope y) observations (the contact quality's,
        :func:`palpate.systems.contact_quality.quality_noise`)."""
        p_W = np.asarray(p_W, float).reshape(-1, 3)
        k = len(p_W)
        if k == 0:
            return 0.0, 0
        y, w, used = _contact_obs(p_W, n_W, self.plane)
        Xn = p_W[:, :2]
        K22 = _obs_cov(Xn, Xn, self.hyper)
        K22[np.diag_indices_from(K22)] += _noise_diag(w, used, self.hyper)
        if extra_var is not None:
            K22[np.diag_indices_from(K22)] += np.asarray(extra_var, float).reshape(3 * k)
        n0, m0 = self.n, 3 * self.n
        self._reserve(n0 + k)
        d2, dof = 0.0, 0
        if n0:
            L11 = self._L[:m0, :m0]
            K12 = _obs_cov(self._X[:n0], Xn, self.hyper)
            B = linalg.solve_triangular(L11, K12, lower=True, check_finite=False)
            S = K22 - B.T @ B
            v = linalg.solve_triangular(L11, self._y[:m0], lower=True, check_finite=False)
            resid = y - B.T @ v                       # new observations minus their prediction
        else:
            B, S, resid = None, K22, y
        try:
            C = linalg.cholesky(S, lower=True, check_finite=False)
        except linalg.LinAlgError:                    # rounding: S barely not positive definite
            S = S + np.eye(len(S)) * 1e-8 * self.hyper.signal_m ** 2
            C = linalg.cholesky(S, lower=True, check_finite=False)
        if n0:
            u = linalg.solve_triangular(C, resid, lower=True, check_finite=False)
            d2, dof = float(u[used] @ u[used]), int(used.sum())
            self._L[m0:m0 + 3 * k, :m0] = B.T
        self._L[m0:m0 + 3 * k, m0:m0 + 3 * k] = C
        self._X[n0:n0 + k] = Xn
        self._y[m0:m0 + 3 * k] = y
        self.n = n0 + k
        return d2, dof

    def surface(self, *, conservative_k: float = GPSurface.CONSERVATIVE_K,
                nll: float = float("nan")) -> GPSurface:
        """The posterior of the contacts so far (shares the factor; O(n^2) for alpha)."""
        m = 3 * self.n
        L = self._L[:m, :m]
        alpha = linalg.cho_solve((L, True), self._y[:m], check_finite=False)
        return GPSurface(self._X[:self.n], self.plane, self.hyper, L, alpha,
                         conservative_k=conservative_k, nll=nll)


def fit_gp_surface(p_W, n_W, *, hyper: GPHyper | None = None,
                   sigma_p_bounds_m=(1e-5, 1.0e-3), sigma_n_bounds_rad=(1e-3, 0.1),
                   conservative_k: float = GPSurface.CONSERVATIVE_K,
                   warm_start: GPHyper | None = None, footprint_m: float | None = None,
                   max_search_contacts: int = HYPER_SEARCH_MAX, plane: str = "mean",
                   extra_var=None) -> GPSurface:
    """Fit the GP to contacts: p_W (N, 3) positions [m] and n_W (N, 3) outward unit normals, in W.

    Args:
        hyper: fixed hyperparameters (skip the marginal-likelihood fit) or None.
        sigma_p_bounds_m, sigma_n_bounds_rad: search bounds of the two noise levels.
        warm_start: start the search here (e.g. the previous fit when one contact was added).
        footprint_m: the pad's Gaussian footprint std [m] for the search (default: that of
            ``hyper`` or ``warm_start``, else 0, point contacts).
        max_search_contacts: the search runs on at most this many contacts
            (:func:`spread_subset`); the posterior always uses all of them.
        plane: how the prior-mean plane is taken from the contacts (:func:`plane_mean`).
        extra_var: (N, 3) variances added to each contact's (height [m^2], slope x, slope y)
            observations (contact quality); the hyperparameter search then leaves out the
            contacts with more than ``SEARCH_MAX_EXTRA_M`` of extra height noise (edge
            contacts) when at least 4 others remain.
    This is the exact GP (cubic in the contacts); :func:`palpate.systems.gp_local.fit_surface_gp`
    chooses between it and the local experts by the number of contacts.
    Raises ValueError with fewer than 2 contacts or an unknown ``plane``.
    """
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    if len(p_W) < 2:
        raise ValueError(f"fit_gp_surface: {len(p_W)} contact(s); need at least 2")
    nll = float("nan")
    if hyper is None:
        if footprint_m is None:
            footprint_m = warm_start.footprint_m if warm_start is not None else 0.0
        sel = np.ones(len(p_W), bool)
        if extra_var is not None:
            clean = np.asarray(extra_var, float).reshape(-1, 3)[:, 0] < SEARCH_MAX_EXTRA_M ** 2
            if clean.sum() >= 4:
                sel = clean
        hyper, nll = search_hyperparameters(
            p_W[sel], n_W[sel], sigma_p_bounds_m=sigma_p_bounds_m,
            sigma_n_bounds_rad=sigma_n_bounds_rad,
            warm_start=warm_start, footprint_m=footprint_m, max_contacts=max_search_contacts,
            plane=plane)
    state = GPState(hyper, plane_mean(p_W, n_W, plane), capacity=len(p_W))
    state.add(p_W, n_W, extra_var)
    return state.surface(conservative_k=conservative_k, nll=nll)


@dataclasses.dataclass(frozen=True)
class RefitPolicy:
    """When a :class:`GPTracker` searches its hyperparameters again (each search also resets
    the plane mean and refactors): when the contacts number ``growth`` times those of the last
    search (and at least ``min_new`` more), or when the contacts since then are unlikely under
    the current fit: their summed squared Mahalanobis distance beyond the chi-square quantile
    1 - ``surprise_p`` for their degrees of freedom. Below ``always_below`` contacts every
    contact refits (the hyperparameters are still poorly known and the search is cheap)."""

    growth: float = 1.5
    min_new: int = 4
    surprise_p: float = 1e-3
    always_below: int = 6


class GPTracker:
    """Incremental GP over a growing contact list (W, metres): each new contact extends the
    Cholesky factor (:class:`GPState`); the hyperparameters are searched again only when
    :class:`RefitPolicy` says so, warm-started from the previous search. A pure numpy object
    (the SurfaceEstimator LeafSystem keeps one in its Context's cache)."""

    def __init__(self, policy: RefitPolicy = RefitPolicy(), *, footprint_m: float = 0.0,
                 conservative_k: float = GPSurface.CONSERVATIVE_K, plane: str = "mean"):
        if plane not in PLANE_MEANS:
            raise ValueError(f"GPTracker: plane {plane!r} is not one of {PLANE_MEANS}")
        self.plane = plane
        self.policy = policy
        self.footprint_m = float(footprint_m)
        self.conservative_k = float(conservative_k)
        self.p_W = np.zeros((0, 3))
        self.n_W = np.zeros((0, 3))
        self.state: GPState | None = None
        self.n_at_search = 0
        self.nll = float("nan")
        self.searches = 0
        self.updates = 0
        self._surprise = 0.0
        self._dof = 0

    def __len__(self) -> int:
        return len(self.p_W)

    def _needs_search(self) -> bool:
        n, pol = len(self.p_W), self.policy
        if self.state is None or n < pol.always_below:
            return True
        if n >= max(pol.growth * self.n_at_search, self.n_at_search + pol.min_new):
            return True
        return self._dof > 0 and self._surprise > chi2.isf(pol.surprise_p, self._dof)

    def extend(self, p_W, n_W) -> GPSurface | None:
        """Add contacts p_W (k, 3), n_W (k, 3) (W); returns the posterior of all contacts so
        far (None while fewer than 2)."""
        p_W = np.asarray(p_W, float).reshape(-1, 3)
        n_W = np.asarray(n_W, float).reshape(-1, 3)
        self.p_W = np.concatenate([self.p_W, p_W])
        self.n_W = np.concatenate([self.n_W, n_W])
        if len(self.p_W) < 2:
            return None
        if self.state is not None:
            d2, dof = self.state.add(p_W, n_W)
            self._surprise += d2
            self._dof += dof
            self.updates += len(p_W)
        if self._needs_search():
            warm = self.state.hyper if self.state is not None else None
            hyper, self.nll = search_hyperparameters(self.p_W, self.n_W, warm_start=warm,
                                                     footprint_m=self.footprint_m,
                                                     plane=self.plane)
            self.state = GPState(hyper, plane_mean(self.p_W, self.n_W, self.plane),
                                 capacity=2 * len(self.p_W))
            self.state.add(self.p_W, self.n_W)
            self.n_at_search = len(self.p_W)
            self.searches += 1
            self._surprise, self._dof = 0.0, 0
        return self.state.surface(conservative_k=self.conservative_k, nll=self.nll)


def loo_residuals(gp: GPSurface) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-out residuals of every observation of ``gp``, in closed form from its Cholesky
    factor (Rasmussen & Williams 2006, eq. 5.12: r_i = [K^-1 y]_i / [K^-1]_ii, hyperparameters
    held): heights (N,) [m] and slopes (N, 2) [1] (zero where a contact's slope was not
    observed). A large residual marks a contact the others did not predict: relief finer than
    the contacts around it resolve. Observations are laid out per contact (z, g_x, g_y)."""
    if hasattr(gp, "loo_residuals"):  # the local experts' (systems/gp_local.py)
        return gp.loo_residuals()
    L = gp._chol
    n = len(gp.X)
    Kinv_diag = np.sum(linalg.solve_triangular(L, np.eye(L.shape[0]), lower=True,
                                               check_finite=False) ** 2, axis=0)
    r = gp._alpha / Kinv_diag
    # Unobserved slopes carry a huge variance: their residual is meaningless, report zero.
    r = np.where(Kinv_diag * gp.hyper.signal_m ** 2 > 1e-9, r, 0.0).reshape(n, 3)
    return r[:, 0].copy(), r[:, 1:].copy()


def posterior_height_cov(gp: GPSurface, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Posterior covariance of the heights f at points A (m, 2) and B (k, 2) in W [m^2]:
    k(A, B) - k(A, X) K^-1 k(X, B) with the SE kernel of ``gp``'s hyperparameters (the point
    heights, not footprint averages)."""
    A = np.asarray(A, float).reshape(-1, 2)
    B = np.asarray(B, float).reshape(-1, 2)
    h = gp.hyper
    Va = linalg.solve_triangular(gp._chol, _query_f_cov(A, gp.X, h).T, lower=True,
                                 check_finite=False)
    Vb = linalg.solve_triangular(gp._chol, _query_f_cov(B, gp.X, h).T, lower=True,
                                 check_finite=False)
    d2 = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
    return h.signal_m ** 2 * np.exp(-0.5 * d2 / (h.length_m * h.length_m)) - Va.T @ Vb
