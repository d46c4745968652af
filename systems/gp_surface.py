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
planner maximises. Conservative mode: ``height_upper = mean + k std`` would lie above the truth
with probability Phi(k) per point if the model held exactly; the std is optimistic on real
surfaces, so k is calibrated instead: bench/bench_surface.py measures the 95th percentile of
(truth - mean) / std over its noisy cases at 2.48, hence the default k = 2.5 (docs/surface.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import linalg, optimize
from scipy.linalg import lapack
from scipy.spatial import Delaunay, cKDTree

#: Normals closer to horizontal than this (|n_z| below it) give no slope observation: the slope
#: -n_x/n_z is unbounded there and the surface is not a height field in z_W.
MIN_NZ = 0.2


#: (mean, std) of log sigma_p [log m] and log sigma_n [log rad] under the priors: centred on
#: 0.1 mm and 0.01 rad (0.6 deg), one e-fold per standard deviation.
PRIOR_LOG_SIGMA_P = (float(np.log(1e-4)), 1.0)
PRIOR_LOG_SIGMA_N = (float(np.log(1e-2)), 1.0)
#: Ways :func:`fit_gp_surface` takes the plane mean from the data.
PLANE_MEANS = ("mean", "median")
#: Position noise above which a second, low-noise fit is tried and the better one by
#: leave-one-out height error kept [m].
LOW_NOISE_P_M = 2e-4


@dataclasses.dataclass
class GPHyper:
    """Hyperparameters: length scale l [m], signal std s_f [m], position noise sigma_p [m] per
    axis, normal tilt noise sigma_n [rad]."""

    length_m: float
    signal_m: float
    sigma_p_m: float
    sigma_n_rad: float


def _blocks(A, B, length, signal, *, want_dlog_l=False):
    """Joint covariance of [f, f_x, f_y] at points A (n, 2) against B (m, 2): (3n, 3m)."""
    d = A[:, None, :] - B[None, :, :]                     # Delta = a - b
    inv_l2 = 1.0 / (length * length)
    r2 = np.einsum("nmk,nmk->nm", d, d) * inv_l2
    k = signal * signal * np.exp(-0.5 * r2)
    dx, dy = d[..., 0], d[..., 1]
    kfg_x = k * dx * inv_l2                               # cov(f(a), f_x(b))
    kfg_y = k * dy * inv_l2
    kgg_xx = k * (inv_l2 - dx * dx * inv_l2 * inv_l2)
    kgg_yy = k * (inv_l2 - dy * dy * inv_l2 * inv_l2)
    kgg_xy = -k * dx * dy * inv_l2 * inv_l2
    K = np.block([[k, kfg_x, kfg_y],
                  [-kfg_x, kgg_xx, kgg_xy],
                  [-kfg_y, kgg_xy, kgg_yy]])
    if not want_dlog_l:
        return K
    f = r2 - 2.0
    e = k * inv_l2
    dK = np.block([[k * r2, kfg_x * f, kfg_y * f],
                   [-kfg_x * f, kgg_xx * r2 - 2 * e + 4 * e * dx * dx * inv_l2,
                    kgg_xy * r2 + 4 * e * dx * dy * inv_l2],
                   [-kfg_y * f, kgg_xy * r2 + 4 * e * dx * dy * inv_l2,
                    kgg_yy * r2 - 2 * e + 4 * e * dy * dy * inv_l2]])
    return K, dK


class GPSurface:
    """Posterior height field z = f(x, y) in W [m] from contacts (positions and normals).

    Build with :func:`fit_gp_surface`. Queries take x, y [m] arrays of any (equal) shape.
    """

    method = "gp"
    #: Default k of the conservative mode (mean + k std): the benchmark's 95th percentile of
    #: (truth - mean) / std with 0.5 mm / 3 deg contact noise was 2.48 (docs/surface.md).
    CONSERVATIVE_K = 2.5

    def __init__(self, X, obs_resid, plane, hyper: GPHyper, chol, alpha, noise_diag,
                 conservative_k: float = CONSERVATIVE_K, nll: float = float("nan")):
        self.X = X
        self.plane = plane                 # (a, b_x, b_y): z = a + b_x x + b_y y
        self.hyper = hyper
        self._chol = chol
        self._alpha = alpha
        self._obs = obs_resid
        self._noise = noise_diag
        self.conservative_k = float(conservative_k)
        self.nll = nll
        self._hull = Delaunay(X) if len(X) >= 3 and np.linalg.matrix_rank(X - X.mean(0)) == 2 \
            else None

    def __len__(self) -> int:
        return len(self.X)

    def _cross(self, x, y):
        q = np.stack([np.ravel(x), np.ravel(y)], axis=-1).astype(float)
        K = _blocks(q, self.X, self.hyper.length_m, self.hyper.signal_m)   # (3M, 3N)
        return q, K

    def _mean_parts(self, x, y):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        shape = np.broadcast_shapes(x.shape, y.shape)
        x, y = np.broadcast_to(x, shape), np.broadcast_to(y, shape)
        q, K = self._cross(x, y)
        m = len(q)
        pred = K @ self._alpha
        a, bx, by = self.plane
        z = a + bx * q[:, 0] + by * q[:, 1] + pred[:m]
        gx = bx + pred[m:2 * m]
        gy = by + pred[2 * m:]
        return shape, z, gx, gy, K[:m]

    def height(self, x, y) -> np.ndarray:
        """Posterior mean of z_W above (x, y) [m]."""
        shape, z, _, _, _ = self._mean_parts(x, y)
        return z.reshape(shape)

    def std(self, x, y) -> np.ndarray:
        """Posterior standard deviation of z_W above (x, y) [m] (of f, without sensor noise)."""
        shape, _, _, _, Kf = self._mean_parts(x, y)
        v = linalg.solve_triangular(self._chol, Kf.T, lower=True, check_finite=False)
        var = self.hyper.signal_m ** 2 - np.einsum("ij,ij->j", v, v)
        return np.sqrt(np.maximum(var, 0.0)).reshape(shape)

    def height_and_std(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        shape, z, _, _, Kf = self._mean_parts(x, y)
        v = linalg.solve_triangular(self._chol, Kf.T, lower=True, check_finite=False)
        var = self.hyper.signal_m ** 2 - np.einsum("ij,ij->j", v, v)
        return z.reshape(shape), np.sqrt(np.maximum(var, 0.0)).reshape(shape)

    def height_upper(self, x, y) -> np.ndarray:
        """Conservative height mean + k std [m], k = ``conservative_k``."""
        z, s = self.height_and_std(x, y)
        return z + self.conservative_k * s

    def normal_at(self, x, y) -> np.ndarray:
        """Outward (upward) unit normal of the mean surface above (x, y), W, shape (..., 3)."""
        shape, _, gx, gy, _ = self._mean_parts(x, y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return n.reshape(shape + (3,))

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
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n),
                             indexing="ij")
        keep = self.inside(gx, gy) | _on_boundary(gx, gy, self.X)
        z = self.height(gx, gy)
        ids = np.arange(n * n).reshape(n, n)
        a, b, c, d = ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]
        tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                              np.stack([a, c, d], -1).reshape(-1, 3)])
        kflat = keep.ravel()
        tri = tri[kflat[tri].all(axis=1)]
        used, inverse = np.unique(tri, return_inverse=True)
        verts = np.stack([gx.ravel(), gy.ravel(), z.ravel()], -1)[used]
        return verts, inverse.reshape(-1, 3)

    def to_json(self) -> dict:
        return {"method": self.method, "frame": "W (base_link), metres",
                "hyperparameters": dataclasses.asdict(self.hyper),
                "plane_mean": {"a_m": self.plane[0], "slope_x": self.plane[1],
                               "slope_y": self.plane[2]},
                "contacts": len(self.X), "conservative_k": self.conservative_k,
                "neg_log_marginal_likelihood": self.nll}


def _on_boundary(gx, gy, X, tol=1e-9):
    """Lattice points on the hull's bounding box edges that coincide with the hull (rectangles)."""
    if len(X) < 3:
        return np.zeros(gx.shape, dtype=bool)
    from scipy.spatial import ConvexHull
    try:
        hull = ConvexHull(X)
    except Exception:                                       # degenerate (collinear) contacts
        return np.zeros(gx.shape, dtype=bool)
    eq = hull.equations                                     # a x + b y + c <= 0 inside
    val = gx[..., None] * eq[:, 0] + gy[..., None] * eq[:, 1] + eq[:, 2]
    return (val <= tol * max(1.0, float(np.abs(X).max()))).all(axis=-1)


def slopes_from_normals(n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slopes (df/dx, df/dy) = (-n_x/n_z, -n_y/n_z), and a mask of usable ones (n_z >= MIN_NZ)."""
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    ok = n_W[:, 2] >= MIN_NZ
    nz = np.where(ok, n_W[:, 2], 1.0)
    return np.stack([-n_W[:, 0] / nz, -n_W[:, 1] / nz], -1), ok


def _neg_log_ml(theta, X, y, g2, use_g, K0cache):
    """NLL and gradient in log-hyperparameters (log l, log s_f, log sigma_p, log sigma_n)."""
    length, signal, sp, sn = np.exp(theta)
    K, dK_l = _blocks(X, X, length, signal, want_dlog_l=True)
    Ks = K.copy()
    n = len(X)
    wz = 1.0 + g2
    nz_diag = sp * sp * wz
    ng_diag = np.where(use_g, sn * sn * wz * wz, 1.0)       # unused slopes: removed below
    noise = np.concatenate([nz_diag, ng_diag, ng_diag])
    jitter = 1e-10 * signal * signal
    K[np.diag_indices_from(K)] += noise + jitter
    keep = K0cache
    full = bool(keep.all())
    if not full:
        K = K[np.ix_(keep, keep)]
        dK_l = dK_l[np.ix_(keep, keep)]
        Ks = Ks[np.ix_(keep, keep)]
    L, info = lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        return 1e30, np.zeros(4)
    yk = y[keep]
    alpha = linalg.cho_solve((L, True), yk, check_finite=False)
    nll = 0.5 * yk @ alpha + np.log(np.diag(L)).sum() + 0.5 * len(yk) * np.log(2 * np.pi)
    Kinv, info = lapack.dpotri(L, lower=1)
    Kinv = np.tril(Kinv) + np.tril(Kinv, -1).T
    W = Kinv - np.outer(alpha, alpha)
    d_sp = np.concatenate([2 * nz_diag, np.zeros(2 * n)])[keep]
    d_sn = np.concatenate([np.zeros(n), 2 * ng_diag, 2 * ng_diag])[keep]
    # tr(W dK) for symmetric W and dK is the sum of their elementwise product.
    grad = 0.5 * np.array([np.einsum("ij,ij->", W, dK_l), 2.0 * np.einsum("ij,ij->", W, Ks),
                           np.diag(W) @ d_sp, np.diag(W) @ d_sn])
    # Weak log-normal priors on the two noise levels (MAP rather than ML): with a handful of
    # contacts the likelihood alone cannot tell a smooth surface from a noisy one.
    for q, (mu, sd) in ((2, PRIOR_LOG_SIGMA_P), (3, PRIOR_LOG_SIGMA_N)):
        nll += 0.5 * ((theta[q] - mu) / sd) ** 2
        grad[q] += (theta[q] - mu) / (sd * sd)
    return nll, grad


def _loo_height_mse(theta, X, y, g2, use_g, keep):
    """Leave-one-out mean squared error of the height observations (closed form:
    r_i = [K^-1 y]_i / [K^-1]_ii, Rasmussen & Williams 2006, eq. 5.12)."""
    length, signal, sp, sn = np.exp(theta)
    K = _blocks(X, X, length, signal)
    wz = 1.0 + g2
    noise = np.concatenate([sp * sp * wz, sn * sn * wz * wz, sn * sn * wz * wz])
    K[np.diag_indices_from(K)] += noise + 1e-10 * signal * signal
    K = K[np.ix_(keep, keep)]
    L, info = lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        return np.inf
    Kinv, _ = lapack.dpotri(L, lower=1)
    Kinv = np.tril(Kinv) + np.tril(Kinv, -1).T
    alpha = Kinv @ y[keep]
    n = len(X)
    r = alpha[:n] / np.diag(Kinv)[:n]
    return float(np.mean(r * r))


def fit_gp_surface(p_W, n_W, *, hyper: GPHyper | None = None,
                   sigma_p_bounds_m=(1e-5, 1.0e-3), sigma_n_bounds_rad=(1e-3, 0.1),
                   conservative_k: float = GPSurface.CONSERVATIVE_K,
                   warm_start: GPHyper | None = None, plane: str = "mean") -> GPSurface:
    """Fit the GP to contacts: p_W (N, 3) positions [m] and n_W (N, 3) outward unit normals, in W.

    Args:
        hyper: fixed hyperparameters (skip the marginal-likelihood fit) or None.
        sigma_p_bounds_m, sigma_n_bounds_rad: search bounds of the two noise levels.
        warm_start: start the search here (e.g. the previous fit when one contact was added).
        plane: how the plane mean is taken from the data: ``"mean"`` (mean slope, offset
            through the centroid) or ``"median"`` (median slope and offset: robust when probes
            cluster on local relief, as an adaptive survey's do; a cluster of probes on a bump
            would otherwise lift the plane, and the estimate, over the flat rest).
    Raises ValueError with fewer than 2 contacts or an unknown ``plane``.
    """
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    if len(p_W) < 2:
        raise ValueError(f"fit_gp_surface: {len(p_W)} contact(s); need at least 2")
    X = p_W[:, :2].copy()
    z = p_W[:, 2].copy()
    G, use_g = slopes_from_normals(n_W)
    if plane not in PLANE_MEANS:
        raise ValueError(f"fit_gp_surface: plane {plane!r} is not one of {PLANE_MEANS}")
    # Plane mean: slope = mean (median) usable slope, offset through the centroid (median).
    centre = np.mean if plane == "mean" else np.median
    b = centre(G[use_g], axis=0) if use_g.any() else np.zeros(2)
    a = float(centre(z - X @ b))
    y = np.concatenate([z - a - X @ b, np.where(use_g, G[:, 0] - b[0], 0.0),
                        np.where(use_g, G[:, 1] - b[1], 0.0)])
    g2 = np.where(use_g, np.einsum("nk,nk->n", G, G), 0.0)
    keep = np.concatenate([np.ones(len(X), bool), use_g, use_g])

    tree = cKDTree(X)
    dist, _ = tree.query(X, k=2)
    spacing = float(np.median(dist[:, 1])) if len(X) > 1 else 1e-2
    spacing = max(spacing, 1e-4)
    extent = float(np.linalg.norm(X.max(0) - X.min(0))) or spacing
    nll = float("nan")
    if hyper is None:
        resid_s = float(np.std(y[:len(X)]))
        slope_s = float(np.std(y[len(X):][keep[len(X):]])) if use_g.any() else 0.0
        s0 = max(resid_s, slope_s * spacing, 1e-4)
        bounds = [(np.log(0.5 * spacing), np.log(10 * extent)), (np.log(1e-6), np.log(1.0)),
                  tuple(np.log(sigma_p_bounds_m)), tuple(np.log(sigma_n_bounds_rad))]
        starts = []
        if warm_start is not None:
            starts.append(np.log([warm_start.length_m, warm_start.signal_m,
                                  warm_start.sigma_p_m, warm_start.sigma_n_rad]))
        else:
            starts.append(np.log([2.0 * spacing, s0, np.exp(PRIOR_LOG_SIGMA_P[0]),
                                  np.exp(PRIOR_LOG_SIGMA_N[0])]))
        def search(bnds):
            best = None
            for t0 in starts:
                t0 = np.clip(t0, [b_[0] for b_ in bnds], [b_[1] for b_ in bnds])
                res = optimize.minimize(_neg_log_ml, t0, args=(X, y, g2, use_g, keep), jac=True,
                                        method="L-BFGS-B", bounds=bnds,
                                        options={"maxiter": 40, "ftol": 1e-7, "gtol": 1e-4})
                if best is None or res.fun < best.fun:
                    best = res
            return best

        best = search(bounds)
        if np.exp(best.x[2]) > LOW_NOISE_P_M:
            # The likelihood may explain structure the slopes cannot see (e.g. probes exactly on
            # the crests and troughs of waves: every normal vertical) as position noise. Refit
            # with low position noise and keep whichever predicts held-out heights better.
            low = list(bounds)
            low[2] = (bounds[2][0], float(np.log(LOW_NOISE_P_M)))
            alt = search(low)
            if _loo_height_mse(alt.x, X, y, g2, use_g, keep) < _loo_height_mse(
                    best.x, X, y, g2, use_g, keep):
                best = alt
        length, signal, sp, sn = np.exp(best.x)
        hyper = GPHyper(float(length), float(signal), float(sp), float(sn))
        nll = float(best.fun)
    K = _blocks(X, X, hyper.length_m, hyper.signal_m)
    wz = 1.0 + g2
    noise = np.concatenate([hyper.sigma_p_m ** 2 * wz, hyper.sigma_n_rad ** 2 * wz * wz,
                            hyper.sigma_n_rad ** 2 * wz * wz])
    K[np.diag_indices_from(K)] += noise + 1e-10 * hyper.signal_m ** 2
    # Unused slope observations: make them uninformative by a huge variance (keeps indexing).
    K[np.diag_indices_from(K)] += np.where(keep, 0.0, 1e12 * hyper.signal_m ** 2 + 1.0)
    chol = linalg.cholesky(K, lower=True, check_finite=False)
    alpha = linalg.cho_solve((chol, True), y, check_finite=False)
    return GPSurface(X, y, (a, float(b[0]), float(b[1])), hyper, chol, alpha, noise,
                     conservative_k=conservative_k, nll=nll)


def loo_residuals(gp: GPSurface) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-out residuals of every observation of ``gp``, in closed form from its Cholesky
    factor (Rasmussen & Williams 2006, eq. 5.12: r_i = [K^-1 y]_i / [K^-1]_ii, with the
    hyperparameters held): heights (N,) [m] and slopes (N, 2) [1] (zero where a contact's slope
    was not observed). A large residual marks a contact the others did not predict: relief
    finer than the contacts around it resolve."""
    n = len(gp.X)
    Kinv_diag = np.sum(linalg.solve_triangular(gp._chol, np.eye(gp._chol.shape[0]), lower=True,
                                               check_finite=False) ** 2, axis=0)
    r = gp._alpha / Kinv_diag
    # Unobserved slopes carry a huge variance: their residual is meaningless, report zero.
    informative = Kinv_diag * gp.hyper.signal_m ** 2 > 1e-9
    r = np.where(informative, r, 0.0)
    return r[:n].copy(), np.stack([r[n:2 * n], r[2 * n:3 * n]], axis=-1)
