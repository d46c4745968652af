"""Adaptive probing planner (systems/adaptive.py): choice, constraints, stops, determinism, gain."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.models.surfaces import get_surface
from palpate.systems.adaptive import (AdaptivePlanner, PlannerConfig, acquisition,
                                      calibration_z, candidate_lattice, curvature_norm,
                                      ik_reach_predicate, plan_next, seed_points)
from palpate.systems.contact import Contact
from palpate.systems.gp_surface import fit_gp_surface

REGION = (0.11, -0.04, 0.19, 0.04)


def plane(x, y):
    """z = 0.03 + 0.1 x - 0.05 y and its outward normal (W, metres)."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    z = 0.03 + 0.1 * (x - 0.15) - 0.05 * y
    n = np.stack([-0.1 * np.ones_like(x), 0.05 * np.ones_like(x), np.ones_like(x)], -1)
    return z, n / np.linalg.norm(n, axis=-1, keepdims=True)


def bump(x, y, c=(0.165, 0.018), s=0.007, a=0.008):
    """A narrow Gaussian bump off the region's centre on a flat base, with its normal."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    g = a * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2) / (2 * s * s))
    z = 0.03 + g
    zx, zy = -g * (x - c[0]) / (s * s), -g * (y - c[1]) / (s * s)
    n = np.stack([-zx, -zy, np.ones_like(z)], -1)
    return z, n / np.linalg.norm(n, axis=-1, keepdims=True)


def contact(truth, x, y, k=0):
    z, n = truth(x, y)
    return Contact(0, k, np.array([x, y, float(z)]), np.asarray(n, float).reshape(3))


def run(planner, truth, limit=200):
    contacts, targets = [], []
    for _ in range(limit):
        xy = planner.next_target(contacts)
        if xy is None:
            break
        targets.append(xy)
        contacts.append(contact(truth, *xy, k=len(contacts)))
    return targets, contacts


def rmse(contacts, truth, n=30, plane="mean"):
    gp = fit_gp_surface([c.p_W for c in contacts], [c.n_W for c in contacts], plane=plane)
    X, Y = np.meshgrid(np.linspace(REGION[0], REGION[2], n), np.linspace(REGION[1], REGION[3], n))
    return float(np.sqrt(np.mean((gp.height(X, Y) - truth(X, Y)[0]) ** 2)))


def test_seed_points_serpentine_cover_the_region_corners():
    s = seed_points(REGION, (3, 3))
    assert s.shape == (9, 2)
    np.testing.assert_allclose(s[:3, 0], [0.11, 0.15, 0.19])
    np.testing.assert_allclose(s[3:6, 0], [0.19, 0.15, 0.11])       # second line backwards
    np.testing.assert_allclose(s[::3, 1], [-0.04, 0.0, 0.04])
    np.testing.assert_allclose(seed_points(REGION, (1, 1)), [[0.15, 0.0]])


def test_curvature_norm_of_a_quadratic_is_exact():
    X, Y = candidate_lattice(REGION, 21)
    Z = 3.0 * X ** 2 + 2.0 * X * Y - Y ** 2          # Hessian [[6, 2], [2, -2]]
    k = curvature_norm(Z, X[1, 0] - X[0, 0], Y[0, 1] - Y[0, 0])
    # Central differences are exact for quadratics inside; the border is one-sided.
    np.testing.assert_allclose(k[2:-2, 2:-2], np.sqrt(36 + 2 * 4 + 4), rtol=1e-9)


def test_picks_the_most_uncertain_feasible_candidate():
    # Contacts cover only the left third of the region (x <= 0.135): the far edge x = 0.19 is
    # the most uncertain; a reach limit at x <= 0.17 moves the choice to the limit.
    xs, ys = np.linspace(0.11, 0.135, 3), np.linspace(-0.04, 0.04, 3)
    cs = [contact(plane, x, y, k) for k, (x, y) in enumerate(itertools.product(xs, ys))]
    p = np.array([c.p_W for c in cs])
    n = np.array([c.n_W for c in cs])
    cfg = PlannerConfig(region=REGION, budget=50, tolerance_m=0.0, seed_grid=(1, 1),
                        travel_weight=0.0, acquisition="std", lattice=17)
    X, Y = candidate_lattice(REGION, 17)
    issued = np.array([[0.15, 0.0]])           # the 1x1 seed: already taken
    for limit in (None, 0.17):
        feasible = np.ones(X.shape, bool) if limit is None else X <= limit + 1e-12
        d = plan_next(p, n, issued, cfg, feasible)
        assert d.reason == "acquisition"
        # Independent check: the GP's own std over the feasible, well-spaced lattice.
        s = d.gp.std(X, Y)
        far = np.hypot(X - 0.15, Y - 0.0) >= cfg.min_spacing_m
        best = s[feasible & far].max()
        assert float(d.gp.std(*d.target)) == pytest.approx(best, rel=1e-9)
        assert d.target[0] == pytest.approx(0.19 if limit is None else 0.17, abs=1e-9)


def test_respects_spacing_region_and_reach():
    def reach(x, y):                    # the upper-right quarter is out of reach
        return x <= 0.175 or y < 0.0
    pl = AdaptivePlanner(REGION, 12, 0.0, (3, 3), reachable=reach, min_spacing_m=0.006,
                         lattice=17)
    targets, _ = run(pl, bump)
    assert len(targets) == 12
    # The unreachable seeds (0.19, 0.0) and (0.19, 0.04) are skipped, not issued.
    assert sum(1 for d in pl.decisions if d.reason == "seed") == 7
    t = np.array(targets)
    assert np.all((t[:, 0] >= REGION[0]) & (t[:, 0] <= REGION[2]))
    assert np.all((t[:, 1] >= REGION[1]) & (t[:, 1] <= REGION[3]))
    assert all(reach(x, y) for x, y in targets)
    d = np.linalg.norm(t[:, None] - t[None], axis=-1)[np.triu_indices(len(t), 1)]
    assert d.min() >= 0.006 - 1e-12


def test_stops_at_budget_and_stays_stopped():
    pl = AdaptivePlanner(REGION, 12, 0.0, (3, 3), lattice=17)
    targets, contacts = run(pl, plane)
    assert len(targets) == 12
    assert pl.last.reason == "budget"
    assert pl.next_target(contacts) is None


def test_stops_at_tolerance_after_the_seed_grid():
    # A plane is fitted exactly by 3x3 contacts with normals: the predicted RMS falls below
    # 0.1 mm, so the planner stops after the seeds and the 2 probes the check needs.
    pl = AdaptivePlanner(REGION, 40, 1e-4, (3, 3), lattice=17)
    targets, _ = run(pl, plane)
    assert len(targets) == 9 + pl.config.min_adaptive_probes
    assert pl.last.reason == "tolerance"
    assert pl.last.predicted_rms_m <= 1e-4
    assert pl.last.check_z <= pl.config.check_z
    # With a tolerance of 0 it goes on to the budget.
    pl = AdaptivePlanner(REGION, 11, 0.0, (3, 3), lattice=17)
    assert len(run(pl, plane)[0]) == 11


def test_deterministic():
    a = run(AdaptivePlanner(REGION, 11, 0.0, (3, 3), lattice=17), bump)[0]
    b = run(AdaptivePlanner(REGION, 11, 0.0, (3, 3), lattice=17), bump)[0]
    assert a == b


def test_misses_are_not_retried_and_space_fills_without_contacts():
    pl = AdaptivePlanner(REGION, 12, 0.0, (2, 2), lattice=9)
    got = [pl.next_target([]) for _ in range(6)]        # every probe missed
    assert len(set(got)) == 6
    np.testing.assert_allclose(got[:4], seed_points(REGION, (2, 2)))
    assert got[4] == pytest.approx((0.15, 0.0))          # farthest from the four corners


def test_next_probe_numbers_seed_lines_and_adaptive_points():
    pl = AdaptivePlanner(REGION, 6, 0.0, (2, 2), lattice=9)
    contacts, probes = [], []
    while (tg := pl.next_probe(contacts)) is not None:
        probes.append(tg)
        contacts.append(contact(bump, tg.x, tg.y, len(contacts)))
    assert [(t.line, t.index) for t in probes] == [(0, 0), (0, 1), (1, 1), (1, 0), (2, 0),
                                                    (2, 1)]


def test_bad_settings_name_the_field():
    with pytest.raises(InputError, match="budget"):
        AdaptivePlanner(REGION, 0, 1e-4)
    with pytest.raises(InputError, match="acquisition"):
        AdaptivePlanner(REGION, 5, 1e-4, acquisition="entropy")
    with pytest.raises(InputError, match="tolerance_m"):
        AdaptivePlanner(REGION, 5, float("nan"))
    with pytest.raises(InputError, match="region"):
        AdaptivePlanner((0.2, 0.0, 0.1, 0.1), 5, 1e-4)
    with pytest.raises(InputError, match="seed_grid"):
        AdaptivePlanner(REGION, 5, 1e-4, seed_grid=(0, 3))


def test_ik_reach_predicate_matches_the_arm():
    reach = ik_reach_predicate((0.08, 0.02))
    assert reach(0.15, 0.0)                              # inside SURVEY_SAFE_BOX
    assert not reach(0.40, 0.0)                          # beyond the 380 mm reach
    assert not reach(0.0, 0.0)                           # on joint1's axis, under the base


def test_curvature_acquisition_reduces_to_std_on_a_plane():
    xs, ys = np.linspace(0.11, 0.19, 3), np.linspace(-0.04, 0.04, 3)
    cs = [contact(plane, x, y) for x, y in itertools.product(xs, ys)]
    gp = fit_gp_surface([c.p_W for c in cs], [c.n_W for c in cs])
    X, Y = candidate_lattice(REGION, 9)
    a, s = acquisition(gp, X, Y, "curvature")
    # The GP reproduces the plane: its curvature is numerically ~0 relative to the bump scale.
    assert np.allclose(a, s, rtol=1e-3, atol=1e-9)


@pytest.mark.slow
def test_adaptive_beats_every_regular_grid_on_a_narrow_bump():
    """Probes to reach 0.3 mm RMSE: adaptive (2x2 seed) needs fewer than any L x P grid."""
    tol = 3e-4
    pl = AdaptivePlanner(REGION, 40, 0.0, (2, 2), lattice=25)
    contacts = []
    adaptive = None
    while (xy := pl.next_target(contacts)) is not None:
        contacts.append(contact(bump, *xy, k=len(contacts)))
        # The planner's own estimate: the GP with the median prior plane (clustered probes).
        if len(contacts) >= 4 and rmse(contacts, bump, plane="median") <= tol:
            adaptive = len(contacts)
            break
    assert adaptive is not None
    # Every grid of at most as many probes misses the tolerance.
    for lines, points in itertools.product(range(2, adaptive // 2 + 1), repeat=2):
        if lines * points > adaptive:
            continue
        xs = np.linspace(REGION[0], REGION[2], points)
        ys = np.linspace(REGION[1], REGION[3], lines)
        cs = [contact(bump, x, y) for x, y in itertools.product(xs, ys)]
        assert rmse(cs, bump) > tol, (lines, points, adaptive)


def test_seed_plan_and_stateless_decide_match_the_stateful_planner():
    pl = AdaptivePlanner(REGION, 8, 0.0, (2, 3), lattice=17)
    plan = pl.seed_plan()
    assert [(t.line, t.index) for t in plan] == [(0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0)]
    contacts = [contact(bump, t.x, t.y, k) for k, t in enumerate(plan)]
    issued = [(t.x, t.y) for t in plan]
    twin = AdaptivePlanner(REGION, 8, 0.0, (2, 3), lattice=17)
    got = [twin.next_target(contacts[:k]) for k in range(6)]
    np.testing.assert_allclose(got, issued)
    d = pl.decide(contacts, issued, warm_start=twin.hyper)
    assert d.reason == "acquisition" and pl.issued == []          # decide changes nothing
    assert twin.next_target(contacts) == d.target


def test_calibration_z_flags_a_contact_the_others_do_not_predict():
    xs, ys = np.linspace(0.11, 0.19, 4), np.linspace(-0.04, 0.04, 4)
    cs = [contact(plane, x, y) for x, y in itertools.product(xs, ys)]
    p = np.array([c.p_W for c in cs])
    n = np.array([c.n_W for c in cs])
    gp = fit_gp_surface(p, n)
    assert calibration_z(p, n, gp, 2) < 2.0
    bad = p.copy()
    bad[-1, 2] += 0.005                                     # 5 mm off the plane the rest define
    # The refit absorbs part of it as noise (sigma_p ~ 1 mm); the check still fails it.
    assert calibration_z(bad, n, fit_gp_surface(bad, n), 2) > 3.0
    assert calibration_z(p[:4], n[:4], gp, 2) == float("inf")   # too few to check


@pytest.mark.slow
def test_tolerance_stop_is_not_fooled_by_seeds_aliased_with_waves():
    """3x3 seeds sit on every crest of the waves surface; without the check the GP looked flat
    (predicted 0.001 mm, true 3.6 mm). The planner must probe on and stop near the tolerance."""
    surf = get_surface("waves")
    pl = AdaptivePlanner(surf.region, 40, 0.5e-3, (3, 3), lattice=25)
    contacts = []
    while (xy := pl.next_target(contacts)) is not None:
        contacts.append(Contact(0, len(contacts), np.ravel(surf.point(*xy)),
                                np.ravel(surf.normal(*xy))))
    assert pl.last.reason == "tolerance"
    x0, y0, x1, y1 = surf.region
    X, Y = np.meshgrid(np.linspace(x0, x1, 30), np.linspace(y0, y1, 30))
    err = np.sqrt(np.mean((pl.last.gp.height(X, Y) - surf.height(X, Y)) ** 2))
    assert err <= 1.0e-3                                    # 2x the tolerance; 3.6 mm unchecked


def test_ivr_acquisition_prefers_the_middle_and_its_covariance_matches_the_std():
    """Integrated variance reduction (acquisition "ivr"): with 4 corner contacts on a plane the
    probe that removes the most variance is the region's centre (the std rule would also take
    an edge midpoint); its posterior covariance's diagonal is the GP's variance."""
    from palpate.systems.adaptive import detail_variance_reduction
    from palpate.systems.gp_surface import posterior_height_cov

    cs = [contact(plane, x, y, k) for k, (x, y) in enumerate(seed_points(REGION, (2, 2)))]
    gp = fit_gp_surface([c.p_W for c in cs], [c.n_W for c in cs])
    X, Y = candidate_lattice(REGION, 17)
    a, s = detail_variance_reduction(gp, X, Y, REGION)
    assert np.all(a >= 0) and np.all(np.isfinite(a))
    i, j = np.unravel_index(int(np.argmax(a)), a.shape)
    assert abs(i - 8) <= 1 and abs(j - 8) <= 1, (i, j)
    q = np.stack([X.ravel(), Y.ravel()], -1)[::37]
    P = posterior_height_cov(gp, q, q)
    assert np.allclose(np.diag(P), gp.std(q[:, 0], q[:, 1]) ** 2, rtol=1e-6,
                       atol=1e-12 * gp.hyper.signal_m ** 2)
    pl = AdaptivePlanner(REGION, 6, 0.0, (2, 2), acquisition="ivr", lattice=17)
    targets, _ = run(pl, plane)
    assert len(targets) == 6
