"""Adaptive probing: put each next probe where the surface estimate is least certain.

Beyond the thesis (its third objective is fewer probes for the same estimate; chapter 5 takes a
fixed grid of lines of points). A survey starts with a small seed grid (``seed_grid`` lines x
points over the region, visited like :func:`palpate.systems.survey_plan.plan_lines`, serpentine);
then each next probe goes to the candidate (x, y) of a lattice over the region that maximises

    score(x) = a(x) / max a  -  travel_weight * |x - x_last| / diagonal,

among the *feasible* candidates: inside the region, reachable by the arm (a predicate, e.g.
:func:`ik_reach_predicate`), and at least ``min_spacing_m`` from every probe already issued
(contacts and misses alike, so a miss is never retried). ``a`` is the acquisition:

- ``"std"``: the posterior standard deviation of the normal-aware GP
  (:mod:`palpate.systems.gp_surface`) fitted to all contacts so far (positions and normals,
  scattered anywhere). With the GP's stationary kernel this is a space-filling rule: it depends
  on where the contacts are, not on what they measured (only through the hyperparameters).
- ``"curvature"`` (default): ``std(x) * (1 + curvature_weight * k(x) / (mean k + k_0))``, with
  ``k`` the Frobenius norm of the Hessian of the GP mean (central differences on the lattice,
  1/m) and ``k_0 = curvature_floor_per_m`` (1/m: flatter than a 1 m radius counts as flat, so
  round-off curvature of a plane is not amplified). The interpolation error of a smooth surface
  grows with its curvature, so curved places get the probes a flat place would waste; on a
  plane (k = 0) this reduces to ``"std"``.

Stop (``next_target`` returns None) when the probes issued reach ``budget``, when the predicted
error after the seed grid, the RMS of the GP std over the lattice, is at most ``tolerance_m``
*and* the GP passes a calibration check, or when no feasible candidate is left. The check
guards against the overconfidence of a GP fitted to few contacts (measured: after a 2 x 2 seed
on the convex peak the predicted RMS was below 0.5 mm while the true RMSE was 5.7 mm): each of
the last ``check_probes`` contacts is predicted from all the others (same hyperparameters), and
its height must lie within ``check_z`` standard deviations (posterior std and position noise
combined) of that prediction. Too few contacts for the check (fewer than ``check_probes + 3``):
no tolerance stop. Nor before ``min_adaptive_probes`` probes beyond the seed grid: seeds can
alias a periodic surface (measured: 3 x 3 seeds on every crest of ``waves`` fit a flat GP whose
every check passes, predicted RMS 0.001 mm, true 3.6 mm); probes between the seeds expose it.
There is no random source: for the same contacts the planner returns the same target (ties go
to the first candidate in lattice order).

Doubt (issue 33): the acquisition is multiplied by ``1 + doubt_weight * D(x)``, where D sums,
over the places the follow-up planner (:mod:`palpate.systems.follow_up`) would send a second
probe, i.e. between neighbours whose heights and slopes disagree beyond their std, each place's
score over the planner's threshold (at most 3) times a Gaussian of the pad's half width around
it. So the next probe goes where the contacts contradict a smooth surface, which a stationary
GP's std cannot see; without such disagreement (a smooth top) D = 0 and the rule is unchanged.

Frames and units: everything in W (the arm's ``base_link``, x forward, z up), metres. The pure
core is :func:`plan_next`; :class:`AdaptivePlanner` keeps the issued targets and the last GP
hyperparameters (warm start) between calls.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from palpate.checks import check_nonnegative
from palpate.errors import UnreachableError, input_error
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import solve_probe_ik
from palpate.systems.contact import Contact
from palpate.systems.follow_up import FollowUpConfig, propose
from palpate.systems.gp_surface import (PLANE_MEANS, GPHyper, GPSurface, fit_gp_surface,
                                        loo_residuals, posterior_height_cov)
from palpate.systems.survey_plan import ProbeTarget, as_region

ACQUISITIONS = ("std", "curvature", "detail", "ivr")
"""Acquisition functions :func:`acquisition` knows."""

Reachable = Callable[[float, float], bool]
"""A reachability predicate: True if the probe at (x, y) [m, W] can be made."""


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Everything that decides the next probe (frame W, metres)."""

    # Probed region (x0, y0, x1, y1) in W [m].
    region: tuple
    # Most probes to issue, seed grid included (misses count: each costs a probe cycle).
    budget: int
    # Stop when the predicted error (RMS of the GP std over the lattice) is at most this [m].
    tolerance_m: float
    # Seed grid: lines (along x, at evenly spaced y) x points per line, at least 1 x 1.
    seed_grid: tuple = (3, 3)
    # Smallest distance between two probes in the plane [m] (the pad's footprint is ~ 6 mm).
    min_spacing_m: float = 0.004
    # Weight of the travel term: a move across the region's diagonal costs this much score.
    travel_weight: float = 0.05
    # Candidate lattice: this many points along each side of the region.
    lattice: int = 33
    # Acquisition function, one of ACQUISITIONS.
    acquisition: str = "detail"
    # Exploration floor of the "detail" acquisition: the share of the mean detail every place
    # gets, so relief no contact has touched yet is still looked for.
    detail_floor: float = 0.1
    # Plane mean of the GP (gp_surface.PLANE_MEANS): "median" is robust to the cluster of
    # probes an adaptive survey puts on local relief.
    plane: str = "median"
    # Refit the GP hyperparameters every this many new contacts (and whenever the newest
    # contact is more than check_z standard deviations from its prediction); in between, the
    # previous hyperparameters are kept (one Cholesky factorisation, no likelihood search).
    refit_every: int = 4
    # Weight of the curvature factor of the "curvature" acquisition (0: the "std" rule).
    curvature_weight: float = 3.0
    # Curvature added to the mean in that factor's denominator [1/m] (see the module docstring).
    curvature_floor_per_m: float = 1.0
    # Calibration check before a tolerance stop: the last check_probes contacts, each predicted
    # from the others, within check_z standard deviations.
    check_probes: int = 2
    check_z: float = 2.0
    # Fewest probes beyond the seed grid before a tolerance stop.
    min_adaptive_probes: int = 2
    # Weight of the follow-up doubt factor (module docstring; 0: off) and its radius [m] (the
    # pad's half width: a doubt is about what lies under one face).
    doubt_weight: float = 2.0
    doubt_radius_m: float = 0.012

    def __post_init__(self):
        where = "adaptive planner"
        region = as_region(self.region, what=f"region {self.region!r}", where=where,
                           fix="give (x0, y0, x1, y1) in metres")
        object.__setattr__(self, "region", region)
        if isinstance(self.budget, bool) or not isinstance(self.budget, (int, np.integer)) \
                or self.budget < 1:
            raise input_error(f"budget {self.budget!r} is not a whole number >= 1", where=where,
                              fix="give the most probes to take, e.g. --budget 25")
        if not (np.isfinite(self.tolerance_m) and self.tolerance_m >= 0):
            raise input_error(f"tolerance_m {self.tolerance_m!r} is not a finite number >= 0",
                              where=where, fix="give the predicted RMS error to stop at, in "
                                               "metres (0: run to the budget)")
        try:
            lines, points = (int(v) for v in self.seed_grid)
        except (TypeError, ValueError):
            raise input_error(f"seed_grid {self.seed_grid!r} is not two whole numbers",
                              where=where, fix="give (lines, points), e.g. (3, 3)") from None
        if lines < 1 or points < 1:
            raise input_error(f"seed_grid {self.seed_grid!r} has fewer than 1 line or point",
                              where=where, fix="give at least (1, 1); (3, 3) is the default")
        object.__setattr__(self, "seed_grid", (lines, points))
        check_nonnegative(self, ("min_spacing_m", "travel_weight", "curvature_weight",
                                 "curvature_floor_per_m", "check_z", "detail_floor",
                                 "doubt_weight", "doubt_radius_m"), where=where)
        if not isinstance(self.min_adaptive_probes, (int, np.integer)) \
                or self.min_adaptive_probes < 0:
            raise input_error(f"min_adaptive_probes {self.min_adaptive_probes!r} is below 0",
                              where=where, fix="give a whole number >= 0 (2 is the default)")
        if not isinstance(self.check_probes, (int, np.integer)) or self.check_probes < 1:
            raise input_error(f"check_probes {self.check_probes!r} is below 1", where=where,
                              fix="check at least 1 recent contact (2 is the default)")
        if not isinstance(self.lattice, (int, np.integer)) or self.lattice < 3:
            raise input_error(f"lattice {self.lattice!r} is below 3", where=where,
                              fix="use at least 3 candidates per side (33 is the default)")
        if not isinstance(self.refit_every, (int, np.integer)) or self.refit_every < 1:
            raise input_error(f"refit_every {self.refit_every!r} is below 1", where=where,
                              fix="refit at least every 1 contact (4 is the default)")
        if self.plane not in PLANE_MEANS:
            raise input_error(f"plane {self.plane!r} is unknown", where=where,
                              fix="choose one of: " + ", ".join(PLANE_MEANS))
        if self.acquisition not in ACQUISITIONS:
            raise input_error(f"acquisition {self.acquisition!r} is unknown", where=where,
                              fix="choose one of: " + ", ".join(ACQUISITIONS))

    @property
    def diagonal_m(self) -> float:
        x0, y0, x1, y1 = self.region
        return math.hypot(x1 - x0, y1 - y0)


@dataclasses.dataclass(frozen=True)
class Decision:
    """One planning step: the target (or None) and why.

    ``reason``: ``"seed"`` (a seed-grid point), ``"acquisition"`` (the best feasible candidate),
    ``"budget"``, ``"tolerance"`` or ``"exhausted"`` (no feasible candidate left; all three stop).
    ``predicted_rms_m``: RMS of the GP std over the lattice [m] (NaN before a GP could be fitted).
    ``score``: the winning candidate's score (NaN for seeds and stops). ``gp``: the fitted
    estimate (None before 2 contacts). ``check_z``: the calibration statistic, the largest
    |z-score| of the last contacts predicted from the others (NaN when not computed).
    ``refit``: whether this step searched the GP hyperparameters (else it kept the previous).
    """

    target: tuple | None
    reason: str
    predicted_rms_m: float = float("nan")
    score: float = float("nan")
    gp: GPSurface | None = None
    check_z: float = float("nan")
    refit: bool = False


def seed_points(region, seed_grid) -> np.ndarray:
    """Seed grid (x, y) [m] in visiting order, shape (lines * points, 2): line l at constant y
    (evenly spaced over [y0, y1]), points along x, every other line backwards (serpentine).
    A single line or point sits at the region's middle."""
    x0, y0, x1, y1 = (float(v) for v in region)
    lines, points = seed_grid
    xs = np.linspace(x0, x1, points) if points > 1 else np.array([0.5 * (x0 + x1)])
    ys = np.linspace(y0, y1, lines) if lines > 1 else np.array([0.5 * (y0 + y1)])
    out = []
    for l, y in enumerate(ys):
        order = xs[::-1] if l % 2 else xs
        out.extend((float(x), float(y)) for x in order)
    return np.array(out, dtype=float).reshape(-1, 2)


def candidate_lattice(region, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lattice X, Y of shape (n, n) over the region (boundary included), indexing "ij"
    (X varies along axis 0) [m]."""
    x0, y0, x1, y1 = (float(v) for v in region)
    return np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n), indexing="ij")


def curvature_norm(Z: np.ndarray, hx: float, hy: float) -> np.ndarray:
    """Frobenius norm of the Hessian of a height lattice Z (indexing "ij", spacings hx, hy [m])
    by central differences (one-sided at the border) [1/m]."""
    zx, zy = np.gradient(Z, hx, hy)
    zxx, zxy = np.gradient(zx, hx, hy)
    _, zyy = np.gradient(zy, hx, hy)
    return np.sqrt(zxx * zxx + 2.0 * zxy * zxy + zyy * zyy)


def detail_map(gp: GPSurface, X: np.ndarray, Y: np.ndarray, region) -> np.ndarray:
    """Where the measured relief is finer than the contacts resolve [m], on the lattice X, Y:
    each contact's leave-one-out residual (height, and slope times the mean contact spacing
    rho = sqrt(area / N), combined in quadrature), spread by a Gaussian of width rho and
    normalised (a kernel-weighted average of the nearby contacts' residuals)."""
    r_z, r_g = loo_residuals(gp)
    x0, y0, x1, y1 = region
    rho = math.sqrt(max((x1 - x0) * (y1 - y0), 1e-12) / max(len(gp.X), 1))
    e = np.sqrt(r_z ** 2 + rho ** 2 * np.sum(r_g ** 2, axis=-1))
    q = np.stack([np.ravel(X), np.ravel(Y)], axis=-1)
    d2 = ((q[:, None, :] - gp.X[None, :, :]) ** 2).sum(-1)
    w = np.exp(-(d2 - d2.min(axis=1, keepdims=True)) / (2.0 * rho * rho))
    return ((w @ e) / w.sum(axis=1)).reshape(np.shape(X))


#: Side of the lattice over which "ivr" integrates the variance reduction.
IVR_LATTICE = 17


def detail_variance_reduction(gp: GPSurface, X: np.ndarray, Y: np.ndarray, region,
                              detail_floor: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(a, std) on the candidate lattice X, Y: the detail-weighted integrated variance
    reduction of a height observation at each candidate c,
    a(c) = sum_q w(q) cov(q, c)^2 / (var(c) + sigma_p^2), over an IVR_LATTICE^2 lattice q of the
    region, with w = detail_floor * mean d + d (:func:`detail_map`). Unlike the std it does not
    favour the border (a probe there reduces the variance of fewer places), and it puts probes
    where the measured relief is finer than the contacts resolve."""
    if region is None:
        region = (float(np.min(X)), float(np.min(Y)), float(np.max(X)), float(np.max(Y)))
    x0, y0, x1, y1 = region
    Qx, Qy = candidate_lattice(region, IVR_LATTICE)
    q = np.stack([Qx.ravel(), Qy.ravel()], -1)
    c = np.stack([np.ravel(X), np.ravel(Y)], -1)
    P = posterior_height_cov(gp, c, q)                    # (candidates, lattice) [m^2]
    var_c = np.maximum(gp.std(c[:, 0], c[:, 1]) ** 2, 0.0)
    d = detail_map(gp, Qx, Qy, region).ravel()
    w = detail_floor * float(np.mean(d)) + d + 1e-15
    a = (P * P) @ w / (var_c + gp.hyper.sigma_p_m ** 2)
    s = np.sqrt(var_c)
    return a.reshape(np.shape(X)), s.reshape(np.shape(X))


def acquisition(gp: GPSurface, X: np.ndarray, Y: np.ndarray, kind: str = "detail",
                curvature_weight: float = 1.0, curvature_floor_per_m: float = 1.0, *,
                region=None, detail_floor: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(a, std) on the lattice X, Y (indexing "ij") [m]; see the module docstring for ``kind``."""
    if kind == "ivr":
        return detail_variance_reduction(gp, X, Y, region, detail_floor)
    z, s = gp.height_and_std(X, Y)
    if kind == "std":
        return s, s
    if kind == "detail":
        if region is None:
            region = (float(np.min(X)), float(np.min(Y)), float(np.max(X)), float(np.max(Y)))
        d = detail_map(gp, X, Y, region)
        floor = detail_floor * float(np.mean(d)) + 1e-12
        return s * (floor + d), s
    if kind != "curvature":
        raise ValueError(f"acquisition {kind!r} is not one of {ACQUISITIONS}")
    if curvature_weight == 0.0:
        return s, s
    hx = float(X[1, 0] - X[0, 0])
    hy = float(Y[0, 1] - Y[0, 0])
    k = curvature_norm(z, hx, hy)
    k_ref = float(k.mean()) + curvature_floor_per_m
    if not np.isfinite(k_ref) or k_ref <= 0.0:
        return s, s
    return s * (1.0 + curvature_weight * k / k_ref), s


def doubt_factor(p_W: np.ndarray, n_W: np.ndarray, X: np.ndarray, Y: np.ndarray,
                 config: PlannerConfig) -> np.ndarray:
    """``1 + doubt_weight * D`` on the lattice X, Y (W) [-]: D the sum over the disagreeing
    neighbour pairs of :func:`palpate.systems.follow_up.pair_doubts` (contacts as recorded,
    all ``ok``) of min(score / threshold, 3) times exp(-r^2 / 2 doubt_radius_m^2) around the
    follow-up planner's place for the pair; ones where nothing disagrees."""
    if config.doubt_weight <= 0.0 or len(p_W) < 3 or config.doubt_radius_m <= 0.0:
        return np.ones_like(X)
    cfg = FollowUpConfig()
    props = [f for f in propose(p_W, n_W, ["ok"] * len(p_W), cfg) if len(f.sources) == 2]
    D = np.zeros_like(X)
    for f in props:
        w = min(f.score / cfg.disagree_sigmas, 3.0)
        D += w * np.exp(-((X - f.x) ** 2 + (Y - f.y) ** 2) / (2.0 * config.doubt_radius_m ** 2))
    return 1.0 + config.doubt_weight * D


def predicted_rms(std: np.ndarray) -> float:
    """Predicted vertical RMS error [m]: RMS of the posterior std over the lattice."""
    return float(np.sqrt(np.mean(np.square(std))))


def plan_next(p_W: np.ndarray, n_W: np.ndarray, issued_xy: np.ndarray, config: PlannerConfig,
              feasible: np.ndarray, *, warm_start: GPHyper | None = None,
              refit_at: int | None = None) -> Decision:
    """Pure planning step.

    Args:
        p_W, n_W: contacts so far, positions (N, 3) [m] and outward unit normals (N, 3), in W.
        issued_xy: every target issued so far, in order, (K, 2) [m] (contacts and misses).
        config: the planner's settings.
        feasible: (lattice, lattice) bool mask of the candidates inside the region the arm can
            reach (spacing is applied here).
        warm_start: GP hyperparameters to start the fit from (the previous step's).
        refit_at: how many contacts there were when the hyperparameters were last searched
            (None: never). With ``warm_start`` given and fewer than ``config.refit_every``
            contacts since, ``warm_start`` is kept unless the newest contact is more than
            ``config.check_z`` standard deviations from its prediction by the others.
    Returns the :class:`Decision` (``refit`` says whether the hyperparameters were searched).
    """
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    issued_xy = np.asarray(issued_xy, float).reshape(-1, 2)
    k = len(issued_xy)
    if k >= config.budget:
        return Decision(None, "budget")
    seeds = seed_points(config.region, config.seed_grid)
    X, Y = candidate_lattice(config.region, config.lattice)
    cand = np.stack([X.ravel(), Y.ravel()], -1)
    for xy in seeds:
        if not _near_any(xy, issued_xy, 1e-9) and _feasible_point(xy, cand, feasible):
            return Decision((float(xy[0]), float(xy[1])), "seed")
    gp, refit = None, False
    if len(p_W) >= 2:
        if (warm_start is not None and refit_at is not None
                and len(p_W) - refit_at < config.refit_every):
            gp = fit_gp_surface(p_W, n_W, hyper=warm_start, plane=config.plane)
            if calibration_z(p_W, n_W, gp, 1, plane=config.plane) > config.check_z:
                gp = None                      # the newest contact surprised the model: refit
        if gp is None:
            gp, refit = fit_surface(p_W, n_W, warm_start=warm_start, plane=config.plane), True
    ok = feasible.ravel().copy()
    taken = np.concatenate([issued_xy, p_W[:, :2]]) if len(p_W) else issued_xy
    if len(taken):
        d2 = ((cand[:, None, :] - taken[None, :, :]) ** 2).sum(-1).min(axis=1)
        ok &= d2 >= config.min_spacing_m ** 2 * (1.0 - 1e-9)
    if gp is None:
        # Fewer than 2 contacts (seeds missed): fill space, farthest from every probe issued.
        if not ok.any():
            return Decision(None, "exhausted")
        a = np.sqrt(d2) if len(taken) else np.ones(len(cand))
        i = int(np.argmax(np.where(ok, a, -np.inf)))
        return Decision((float(cand[i, 0]), float(cand[i, 1])), "acquisition", score=float(a[i]))
    a, s = acquisition(gp, X, Y, config.acquisition, config.curvature_weight,
                       config.curvature_floor_per_m, region=config.region,
                       detail_floor=config.detail_floor)
    a = a * doubt_factor(p_W, n_W, X, Y, config)
    rms = predicted_rms(s)
    cz = float("nan")
    n_seeded = sum(1 for xy in issued_xy if _near_any(xy, seeds, 1e-9))
    if rms <= config.tolerance_m and k - n_seeded >= config.min_adaptive_probes:
        cz = calibration_z(p_W, n_W, gp, config.check_probes, plane=config.plane)
        if cz <= config.check_z:
            return Decision(None, "tolerance", rms, gp=gp, check_z=cz, refit=refit)
    if not ok.any():
        return Decision(None, "exhausted", rms, gp=gp, check_z=cz, refit=refit)
    a = a.ravel()
    a_max = float(a[ok].max())
    score = a / a_max if a_max > 0 else np.zeros_like(a)
    if config.travel_weight > 0 and k:
        score = score - config.travel_weight * np.linalg.norm(cand - issued_xy[-1], axis=1) \
            / config.diagonal_m
    score = np.where(ok, score, -np.inf)
    i = int(np.argmax(score))
    return Decision((float(cand[i, 0]), float(cand[i, 1])), "acquisition", rms,
                    float(score[i]), gp, cz, refit)


def calibration_z(p_W: np.ndarray, n_W: np.ndarray, gp: GPSurface, m: int, *,
                  plane: str = "median") -> float:
    """Largest |z_j - mean_-j| / sqrt(std_-j^2 + sigma_p^2) over the last ``m`` contacts j,
    each predicted by the GP refitted without it (``gp``'s hyperparameters, W, metres); +inf
    with fewer than m + 3 contacts (too few to check)."""
    n = len(p_W)
    if n < m + 3:
        return float("inf")
    worst = 0.0
    for j in range(n - m, n):
        keep = np.arange(n) != j
        g = fit_gp_surface(p_W[keep], n_W[keep], hyper=gp.hyper, plane=plane)
        z, s = g.height_and_std(p_W[j, 0], p_W[j, 1])
        sd = math.sqrt(float(s) ** 2 + gp.hyper.sigma_p_m ** 2)
        worst = max(worst, abs(float(p_W[j, 2]) - float(z)) / sd)
    return worst


def fit_surface(p_W: np.ndarray, n_W: np.ndarray, *,
                warm_start: GPHyper | None = None, plane: str = "median") -> GPSurface:
    """The GP of :func:`palpate.systems.gp_surface.fit_gp_surface` on the contacts (W, metres),
    its hyperparameters searched from the default start and, when given, from ``warm_start``
    too; the fit with the lower negative log marginal likelihood wins. (A warm start alone can
    stay in a long-length-scale optimum that seeds aliased with a periodic surface suggest.)"""
    cold = fit_gp_surface(p_W, n_W, plane=plane)
    if warm_start is None:
        return cold
    warm = fit_gp_surface(p_W, n_W, warm_start=warm_start, plane=plane)
    return warm if warm.nll < cold.nll else cold


def _near_any(xy, pts: np.ndarray, tol: float) -> bool:
    return bool(len(pts)) and bool((np.abs(pts - xy).max(axis=1) <= tol).any())


def _feasible_point(xy, cand: np.ndarray, feasible: np.ndarray) -> bool:
    """A seed is feasible if its nearest lattice candidate is (seeds sit on the lattice when
    (lattice - 1) is a multiple of (points - 1) and (lines - 1))."""
    i = int(np.argmin(((cand - xy) ** 2).sum(-1)))
    return bool(feasible.ravel()[i])


def _contact_arrays(contacts: Sequence[Contact]) -> tuple[np.ndarray, np.ndarray]:
    if not contacts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    p = np.array([c.p_W for c in contacts], dtype=float).reshape(-1, 3)
    n = np.array([c.n_W for c in contacts], dtype=float).reshape(-1, 3)
    return p, n


def feasible_mask(config: PlannerConfig, reachable: Reachable | None) -> np.ndarray:
    """(lattice, lattice) mask of the candidates the arm can probe (all True without a
    predicate)."""
    X, Y = candidate_lattice(config.region, config.lattice)
    if reachable is None:
        return np.ones(X.shape, dtype=bool)
    return np.vectorize(lambda x, y: bool(reachable(float(x), float(y))), otypes=[bool])(X, Y)


def ik_reach_predicate(z_levels_m: Sequence[float], *, p_ET=None) -> Reachable:
    """Reachability by the probe IK: (x, y) is reachable if the face centre F (or the point
    ``p_ET`` fixed in E) can be put at (x, y, z) with x_E straight down for every z in
    ``z_levels_m`` [m] (e.g. the transit height and the lowest the descent may go, as the probe
    controller checks before moving). Uses :func:`palpate.systems.arm_ik.solve_probe_ik`."""
    zs = [float(z) for z in z_levels_m]
    if not zs:
        raise input_error("no heights to check reach at", where="ik_reach_predicate",
                          fix="give the transit and lowest descent heights [m]")
    p = P_EF if p_ET is None else p_ET

    def reachable(x: float, y: float) -> bool:
        q = None
        try:
            for z in zs:
                q = solve_probe_ik((x, y, z), p_ET=p, q_current=q)
        except UnreachableError:
            return False
        return True

    return reachable


class AdaptivePlanner:
    """The next-probe planner the probe controller calls after each probe.

    ``AdaptivePlanner(region, budget, tolerance_m, seed_grid=(3, 3), reachable=None, **kw)``
    (``kw``: the other :class:`PlannerConfig` fields). ``next_target(contacts)`` takes every
    contact recorded so far and returns the next (x, y) [m, W] or None to stop; each target it
    returns counts as issued (a miss at it is not retried). ``next_probe`` gives the same as a
    :class:`~palpate.systems.survey_plan.ProbeTarget`: seed probes carry their grid (line,
    index); adaptive probes line ``seed lines`` (one extra "line" of scattered points), index
    0, 1, ... in visiting order. ``decisions`` lists every :class:`Decision`.
    """

    def __init__(self, region, budget: int, tolerance_m: float, seed_grid=(3, 3), *,
                 reachable: Reachable | None = None, **config):
        self.config = PlannerConfig(region=region, budget=budget, tolerance_m=tolerance_m,
                                    seed_grid=seed_grid, **config)
        self.feasible = feasible_mask(self.config, reachable)
        self.issued: list[tuple[float, float]] = []
        self.decisions: list[Decision] = []
        self._hyper: GPHyper | None = None
        self._refit_at: int | None = None
        self._seeds = seed_points(self.config.region, self.config.seed_grid)

    @property
    def hyper(self) -> GPHyper | None:
        """The last fitted GP hyperparameters (the next fit's warm start), or None."""
        return self._hyper

    @property
    def last(self) -> Decision | None:
        return self.decisions[-1] if self.decisions else None

    def seed_plan(self) -> list[ProbeTarget]:
        """The seed grid as probe targets in visiting order (line l at constant y, index along
        +x, serpentine), the same layout as ``plan_lines``; unreachable seeds left out."""
        X, Y = candidate_lattice(self.config.region, self.config.lattice)
        cand = np.stack([X.ravel(), Y.ravel()], -1)
        lines, points = self.config.seed_grid
        out = []
        for i, xy in enumerate(self._seeds[:self.config.budget]):
            if _feasible_point(xy, cand, self.feasible):
                line, k = divmod(i, points)
                out.append(ProbeTarget(line, points - 1 - k if line % 2 else k,
                                       float(xy[0]), float(xy[1])))
        return out

    def decide(self, contacts: Sequence[Contact], issued_xy, *,
               warm_start: GPHyper | None = None, refit_at: int | None = None) -> Decision:
        """Stateless step for a caller that keeps the history itself (e.g. in a controller's
        state): the :class:`Decision` for these contacts and these targets issued so far
        ((K, 2) [m]), without changing this planner."""
        p, n = _contact_arrays(contacts)
        return plan_next(p, n, np.asarray(issued_xy, float).reshape(-1, 2), self.config,
                         self.feasible, warm_start=warm_start, refit_at=refit_at)

    def next_target(self, contacts: Sequence[Contact]) -> tuple[float, float] | None:
        """Next probe (x, y) in W [m] given all contacts so far, or None (stop)."""
        if self.decisions and self.decisions[-1].target is None:
            return None
        d = self.decide(contacts, self.issued, warm_start=self._hyper, refit_at=self._refit_at)
        if d.gp is not None:
            self._hyper = d.gp.hyper
        if d.refit:
            self._refit_at = len(contacts)
        self.decisions.append(d)
        if d.target is not None:
            self.issued.append(d.target)
        return d.target

    def next_probe(self, contacts: Sequence[Contact]) -> ProbeTarget | None:
        """:meth:`next_target` as a ProbeTarget (line, index, x, y)."""
        xy = self.next_target(contacts)
        if xy is None:
            return None
        lines, points = self.config.seed_grid
        if self.decisions[-1].reason == "seed":
            i = int(np.argmin(((self._seeds - np.array(xy)) ** 2).sum(-1)))
            line, k = divmod(i, points)
            index = points - 1 - k if line % 2 else k
            return ProbeTarget(line, index, xy[0], xy[1])
        n_adaptive = sum(1 for d in self.decisions if d.reason == "acquisition")
        return ProbeTarget(lines, n_adaptive - 1, xy[0], xy[1])
