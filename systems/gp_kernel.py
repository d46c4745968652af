"""The normal-aware GP's kernel, observation model and hyperparameter search (W, metres).

The model (:mod:`palpate.systems.gp_surface` builds the posterior from it): the height field
z = f(x, y) in W (base_link, x forward, z up) is a plane (fitted to the contacts, the mean) plus
a zero-mean Gaussian process with the squared exponential kernel
k(p, q) = s_f^2 exp(-|p - q|^2 / (2 l^2)) on (x, y). Each contact observes its height and the two
slopes of its tangent plane (df/dx = -n_x / n_z, df/dy = -n_y / n_z from the outward normal n);
derivatives of a GP are jointly Gaussian with it, with covariances the kernel's derivatives
(Rasmussen & Williams 2006, section 9.4), so heights and slopes enter one linear system of 3N
equations. With a footprint r the kernel is convolved with a Gaussian of std r per axis
(:meth:`GPHyper.observed`, :meth:`GPHyper.crossed`).

Noise model (per contact; sigma_p per axis for the position, sigma_n for each tilt of the normal):
var(z) = sigma_p^2 (1 + |g|^2) and var(g_x) = var(g_y) = sigma_n^2 (1 + |g|^2)^2, g the observed
slope. The hyperparameters (l, s_f, sigma_p, sigma_n) maximise the log marginal likelihood plus
weak log-normal priors on the noise levels (analytic gradient, L-BFGS-B),
:func:`search_hyperparameters`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import linalg, optimize
from scipy.linalg import lapack
from scipy.spatial import cKDTree

#: Normals closer to horizontal than this (|n_z| below it) give no slope observation: the slope
#: -n_x/n_z is unbounded there and the surface is not a height field in z_W.
MIN_NZ = 0.2


#: (mean, std) of log sigma_p [log m] and log sigma_n [log rad] under the priors: centred on
#: 0.1 mm and 0.01 rad (0.6 deg), one e-fold per standard deviation.
PRIOR_LOG_SIGMA_P = (float(np.log(1e-4)), 1.0)
PRIOR_LOG_SIGMA_N = (float(np.log(1e-2)), 1.0)
#: Position noise above which a second, low-noise fit is tried and the better one by
#: leave-one-out height error kept [m].
LOW_NOISE_P_M = 2e-4


#: Most contacts the hyperparameter search looks at: with more, it runs on a space-filling subset
#: of this size (farthest-point order from the contact nearest the centroid) and the posterior
#: is then conditioned on every contact. The search's cost grows as n^3 per likelihood
#: evaluation; the hyperparameters are a few numbers that 64 well-spread contacts pin down
#: (bench/bench_surface.py measures the accuracy with and without the subset).
HYPER_SEARCH_MAX = 64


@dataclasses.dataclass
class GPHyper:
    """Hyperparameters: length scale l [m], signal std s_f [m], position noise sigma_p [m] per
    axis, normal tilt noise sigma_n [rad], and the footprint r [m]: each contact observes the
    surface's height and slope averaged with a Gaussian weight of std r per axis about its
    (x, y) (0: a point contact; docs/surface.md, "The pad measurement model")."""

    length_m: float
    signal_m: float
    sigma_p_m: float
    sigma_n_rad: float
    footprint_m: float = 0.0

    def observed(self) -> tuple[float, float]:
        """(length, signal) of the kernel between two footprint-averaged observations: the SE
        kernel convolved twice with the Gaussian footprint, l^2 + 2 r^2 and
        s_f^2 l^2 / (l^2 + 2 r^2) (two dimensions)."""
        a = self.length_m ** 2 / (self.length_m ** 2 + 2.0 * self.footprint_m ** 2)
        return self.length_m / np.sqrt(a), self.signal_m * np.sqrt(a)

    def crossed(self) -> tuple[float, float]:
        """(length, signal) of the kernel between the point surface and an observation: the SE
        kernel convolved once, l^2 + r^2 and s_f^2 l^2 / (l^2 + r^2)."""
        a = self.length_m ** 2 / (self.length_m ** 2 + self.footprint_m ** 2)
        return self.length_m / np.sqrt(a), self.signal_m * np.sqrt(a)


def _blocks(A, B, length, signal, *, want_dlog_l=False):
    """Joint covariance of [f, f_x, f_y] at points A (n, 2) against B (m, 2): (3n, 3m), block
    layout (all f, all f_x, all f_y)."""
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


def _interleave(K, m, k):
    """Block layout (3m, 3k) -> per-contact layout [f_0, f_x0, f_y0, f_1, ...] on both axes."""
    return K.reshape(3, m, 3, k).transpose(1, 0, 3, 2).reshape(3 * m, 3 * k)


def _obs_cov(A, B, hyper: GPHyper):
    """Covariance of the observations (height, slope x, slope y) of contacts at A (m, 2) against
    those at B (k, 2), per-contact layout, (3m, 3k)."""
    length, signal = hyper.observed()
    return _interleave(_blocks(A, B, length, signal), len(A), len(B))


def _query_f_cov(Q, B, hyper: GPHyper):
    """cov(f(q), observations of B): (M, 3k), per-contact columns [f, f_x, f_y]."""
    length, signal = hyper.crossed()
    d = Q[:, None, :] - B[None, :, :]
    inv_l2 = 1.0 / (length * length)
    k = signal * signal * np.exp(-0.5 * np.einsum("nmk,nmk->nm", d, d) * inv_l2)
    kx = k * d[..., 0] * inv_l2
    ky = k * d[..., 1] * inv_l2
    return np.stack([k, kx, ky], axis=-1).reshape(len(Q), 3 * len(B))


def _query_all_cov(Q, B, hyper: GPHyper):
    """cov([f, f_x, f_y](q), observations of B): (3M, 3k), rows in block layout (all f, all
    f_x, all f_y), columns per contact."""
    length, signal = hyper.crossed()
    K = _blocks(Q, B, length, signal)
    m, k = len(Q), len(B)
    return K.reshape(3 * m, 3, k).transpose(0, 2, 1).reshape(3 * m, 3 * k)


def _contact_obs(p_W, n_W, plane):
    """Per-contact observations about the plane mean, per-contact layout: y (3m,) and the
    noise weights (1 + |g|^2 for the height, (1 + |g|^2)^2 for the slopes) and the usable-slope
    mask (3m,)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    G, use_g = slopes_from_normals(n_W)
    a, bx, by = plane
    g2 = np.where(use_g, np.einsum("nk,nk->n", G, G), 0.0)
    wz = 1.0 + g2
    y = np.stack([p_W[:, 2] - a - bx * p_W[:, 0] - by * p_W[:, 1],
                  np.where(use_g, G[:, 0] - bx, 0.0), np.where(use_g, G[:, 1] - by, 0.0)], -1)
    w = np.stack([wz, wz * wz, wz * wz], -1)
    used = np.stack([np.ones(len(p_W), bool), use_g, use_g], -1)
    return y.ravel(), w.ravel(), used.ravel()


def _noise_diag(w, used, hyper: GPHyper):
    """Diagonal added to the observations' covariance: sensor noise, a jitter, and a huge
    variance on unusable slopes (uninformative, keeps the indexing)."""
    s2 = hyper.signal_m ** 2
    sig = np.tile([hyper.sigma_p_m ** 2, hyper.sigma_n_rad ** 2, hyper.sigma_n_rad ** 2],
                  len(w) // 3)
    return sig * w + 1e-10 * s2 + np.where(used, 0.0, 1e12 * s2 + 1.0)


def slopes_from_normals(n_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slopes (df/dx, df/dy) = (-n_x/n_z, -n_y/n_z), and a mask of usable ones (n_z >= MIN_NZ)."""
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    ok = n_W[:, 2] >= MIN_NZ
    nz = np.where(ok, n_W[:, 2], 1.0)
    return np.stack([-n_W[:, 0] / nz, -n_W[:, 1] / nz], -1), ok


def _neg_log_ml(theta, X, y, g2, use_g, K0cache, footprint_m=0.0):
    """NLL and gradient in log-hyperparameters (log l, log s_f, log sigma_p, log sigma_n); block
    layout; ``footprint_m`` fixed (the kernel between observations is the footprint-convolved
    one, :meth:`GPHyper.observed`)."""
    length, signal, sp, sn = np.exp(theta)
    # Footprint: K = s^2 a B(L), L^2 = l^2 + 2 r^2, a = l^2 / L^2, so
    # dK/dlog l = 2 (1 - a) K + a dK/dlog L.
    a = length * length / (length * length + 2.0 * footprint_m * footprint_m)
    K, dK_L = _blocks(X, X, length / np.sqrt(a), signal * np.sqrt(a), want_dlog_l=True)
    dK_l = a * dK_L + 2.0 * (1.0 - a) * K if a < 1.0 else dK_L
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


def _loo_height_mse(theta, X, y, g2, use_g, keep, footprint_m=0.0):
    """Leave-one-out mean squared error of the height observations (closed form:
    r_i = [K^-1 y]_i / [K^-1]_ii, Rasmussen & Williams 2006, eq. 5.12)."""
    length, signal, sp, sn = np.exp(theta)
    h = GPHyper(length, signal, sp, sn, footprint_m)
    K = _blocks(X, X, *h.observed())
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


#: Ways :func:`plane_mean` takes the prior-mean plane from the contacts.
PLANE_MEANS = ("mean", "median")


def plane_mean(p_W, n_W, plane: str = "mean") -> tuple[float, float, float]:
    """The GP's prior mean, a plane z = a + b_x x + b_y y in W: slope = mean usable slope of the
    contacts, offset through their centroid (``plane="mean"``); or the median slope and offset
    (``"median"``: robust when probes cluster on local relief, as an adaptive survey's do: a
    cluster of probes on a bump would otherwise lift the plane, and the estimate, over the flat
    rest). Raises ValueError for another ``plane``."""
    if plane not in PLANE_MEANS:
        raise ValueError(f"plane_mean: plane {plane!r} is not one of {PLANE_MEANS}")
    centre = np.mean if plane == "mean" else np.median
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    G, use_g = slopes_from_normals(n_W)
    b = centre(G[use_g], axis=0) if use_g.any() else np.zeros(2)
    a = float(centre(p_W[:, 2] - p_W[:, :2] @ b))
    return a, float(b[0]), float(b[1])


def spread_subset(X: np.ndarray, m: int) -> np.ndarray:
    """Indices of m of the points X (n, 2) in farthest-point order from the one nearest their
    centroid (a space-filling subset; all of them when n <= m), sorted."""
    n = len(X)
    if n <= m:
        return np.arange(n)
    first = int(np.argmin(((X - X.mean(0)) ** 2).sum(1)))
    chosen = [first]
    d2 = ((X - X[first]) ** 2).sum(1)
    for _ in range(m - 1):
        i = int(np.argmax(d2))
        chosen.append(i)
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(1))
    return np.sort(np.asarray(chosen))


def search_hyperparameters(p_W, n_W, *, sigma_p_bounds_m=(1e-5, 1.0e-3),
                           sigma_n_bounds_rad=(1e-3, 0.1), warm_start: GPHyper | None = None,
                           footprint_m: float = 0.0, max_contacts: int = HYPER_SEARCH_MAX,
                           plane: str = "mean") -> tuple[GPHyper, float]:
    """Maximum a posteriori hyperparameters of the GP on contacts p_W, n_W (W, metres) and the
    negative log marginal likelihood (plus priors) there; on at most ``max_contacts`` of them
    (:func:`spread_subset`). ``footprint_m`` is kept fixed (a calibrated property of the pad)."""
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    n_W = np.asarray(n_W, dtype=float).reshape(-1, 3)
    X_all = p_W[:, :2]
    tree = cKDTree(X_all)
    dist, _ = tree.query(X_all, k=2)
    spacing = max(float(np.median(dist[:, 1])), 1e-4)
    extent = float(np.linalg.norm(X_all.max(0) - X_all.min(0))) or spacing
    sub = spread_subset(X_all, max_contacts)
    p_W, n_W = p_W[sub], n_W[sub]
    X = p_W[:, :2].copy()
    a, bx, by = plane_mean(p_W, n_W, plane)
    G, use_g = slopes_from_normals(n_W)
    y = np.concatenate([p_W[:, 2] - a - X @ np.array([bx, by]),
                        np.where(use_g, G[:, 0] - bx, 0.0), np.where(use_g, G[:, 1] - by, 0.0)])
    g2 = np.where(use_g, np.einsum("nk,nk->n", G, G), 0.0)
    keep = np.concatenate([np.ones(len(X), bool), use_g, use_g])
    resid_s = float(np.std(y[:len(X)]))
    slope_s = float(np.std(y[len(X):][keep[len(X):]])) if use_g.any() else 0.0
    s0 = max(resid_s, slope_s * spacing, 1e-4)
    bounds = [(np.log(0.5 * spacing), np.log(10 * extent)), (np.log(1e-6), np.log(1.0)),
              tuple(np.log(sigma_p_bounds_m)), tuple(np.log(sigma_n_bounds_rad))]
    if warm_start is not None:
        t0 = np.log([warm_start.length_m, warm_start.signal_m, warm_start.sigma_p_m,
                     warm_start.sigma_n_rad])
    else:
        t0 = np.log([2.0 * spacing, s0, np.exp(PRIOR_LOG_SIGMA_P[0]),
                     np.exp(PRIOR_LOG_SIGMA_N[0])])
    args = (X, y, g2, use_g, keep, footprint_m)

    def search(bnds):
        start = np.clip(t0, [b_[0] for b_ in bnds], [b_[1] for b_ in bnds])
        return optimize.minimize(_neg_log_ml, start, args=args, jac=True, method="L-BFGS-B",
                                 bounds=bnds, options={"maxiter": 40, "ftol": 1e-7,
                                                       "gtol": 1e-4})

    best = search(bounds)
    if np.exp(best.x[2]) > LOW_NOISE_P_M:
        # The likelihood may explain structure the slopes cannot see (e.g. probes exactly on
        # the crests and troughs of waves: every normal vertical) as position noise. Refit
        # with low position noise and keep whichever predicts held-out heights better.
        low = list(bounds)
        low[2] = (bounds[2][0], float(np.log(LOW_NOISE_P_M)))
        alt = search(low)
        if _loo_height_mse(alt.x, *args) < _loo_height_mse(best.x, *args):
            best = alt
    length, signal, sp, sn = np.exp(best.x)
    return GPHyper(float(length), float(signal), float(sp), float(sn), float(footprint_m)), \
        float(best.fun)
