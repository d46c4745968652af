"""The GP estimator, the public API, mesh export and the SurfaceEstimator LeafSystem."""

import struct

import numpy as np
import pytest

from palpate.systems import gp_kernel as gpk
from palpate.systems.bezier import BezierSurface
from palpate.systems.contact import Contact
from palpate.systems.gp_kernel import GPHyper, plane_mean
from palpate.systems.gp_surface import GPState, GPTracker, RefitPolicy, fit_gp_surface
from palpate.mesh_io import obj_bytes, ply_bytes, read_stl, stl_bytes, write_mesh
from palpate.systems.surface_estimator import (DEFAULT_METHOD, METHODS, SurfaceEstimator,
                                               estimate_surface, parse_method)


def bump(x, y):
    return 0.02 * np.exp(-((x - 0.15) ** 2 + y ** 2) / (2 * 0.04 ** 2))


def bump_grad(x, y):
    z = bump(x, y)
    return -z * (x - 0.15) / 0.04 ** 2, -z * y / 0.04 ** 2


def normals(gx, gy):
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def grid(lines, points):
    X, Y = np.meshgrid(np.linspace(0.08, 0.22, points), np.linspace(-0.07, 0.07, lines))
    p = np.stack([X, Y, bump(X, Y)], -1).reshape(-1, 3)
    n = normals(*bump_grad(X, Y)).reshape(-1, 3)
    L, I = np.meshgrid(np.arange(lines), np.arange(points), indexing="ij")
    return p, n, L.ravel(), I.ravel()


def contacts(lines=5, points=5):
    p, n, L, I = grid(lines, points)
    return tuple(Contact(int(a), int(b), pp, nn, t=float(k))
                 for k, (a, b, pp, nn) in enumerate(zip(L, I, p, n)))


QX, QY = np.meshgrid(np.linspace(0.085, 0.215, 30), np.linspace(-0.065, 0.065, 30))


# -- the GP core -------------------------------------------------------------------------------

def test_kernel_derivative_blocks_match_finite_differences_of_the_kernel():
    rng = np.random.default_rng(0)
    A, B = rng.random((4, 2)) * 0.05, rng.random((3, 2)) * 0.05
    ell, s = 0.03, 0.004
    K = gpk._blocks(A, B, ell, s)

    def k(a, b):
        return s * s * np.exp(-np.sum((a - b) ** 2) / (2 * ell * ell))

    h = 1e-7
    e = np.eye(2) * h
    for i in range(4):
        for j in range(3):
            a, b = A[i], B[j]
            assert K[i, j] == pytest.approx(k(a, b), rel=1e-12)
            for q in range(2):        # cov(f(a), df/dq(b)) and cov(df/dq(a), f(b))
                fd_b = (k(a, b + e[q]) - k(a, b - e[q])) / (2 * h)
                fd_a = (k(a + e[q], b) - k(a - e[q], b)) / (2 * h)
                assert K[i, 3 * 0 + (q + 1) * 3 + j] == pytest.approx(fd_b, rel=1e-5, abs=1e-12)
                assert K[(q + 1) * 4 + i, j] == pytest.approx(fd_a, rel=1e-5, abs=1e-12)
                for r in range(2):    # cov(df/dq(a), df/dr(b))
                    fd = (k(a + e[q], b + e[r]) - k(a + e[q], b - e[r]) - k(a - e[q], b + e[r])
                          + k(a - e[q], b - e[r])) / (4 * h * h)
                    assert K[(q + 1) * 4 + i, (r + 1) * 3 + j] == pytest.approx(
                        fd, rel=1e-3, abs=1e-9)


def test_marginal_likelihood_gradient_matches_finite_differences():
    p, n, _, _ = grid(3, 4)
    X = p[:, :2]
    G, use = gpk.slopes_from_normals(n)
    y = np.concatenate([p[:, 2] - p[:, 2].mean(), G[:, 0], G[:, 1]])
    g2 = np.einsum("nk,nk->n", G, G)
    keep = np.ones(3 * len(X), bool)
    theta = np.log([0.03, 0.005, 2e-4, 0.02])
    _, grad = gpk._neg_log_ml(theta, X, y, g2, use, keep)
    for q in range(4):
        d = np.zeros(4)
        d[q] = 1e-6
        fd = (gpk._neg_log_ml(theta + d, X, y, g2, use, keep)[0]
              - gpk._neg_log_ml(theta - d, X, y, g2, use, keep)[0]) / 2e-6
        assert grad[q] == pytest.approx(fd, rel=1e-4, abs=1e-5)


def test_a_tilted_plane_is_reproduced_with_its_normal():
    X, Y = np.meshgrid(np.linspace(0.1, 0.2, 4), np.linspace(-0.05, 0.05, 3))
    z = 0.03 + 0.15 * X - 0.05 * Y
    p = np.stack([X, Y, z], -1).reshape(-1, 3)
    n = normals(0.15 + 0 * X, -0.05 + 0 * Y).reshape(-1, 3)
    g = fit_gp_surface(p, n)
    np.testing.assert_allclose(g.height(QX, QY), 0.03 + 0.15 * QX - 0.05 * QY, atol=1e-9)
    np.testing.assert_allclose(g.normal_at(0.15, 0.0), normals(np.array(0.15), np.array(-0.05)),
                               atol=1e-9)


def test_gp_with_normals_on_a_5x5_survey_is_sub_0_1_mm():
    # Exact contacts: heights and slopes pin a smooth bump; point-only linear interpolation of the
    # same 25 points is off by about 1 mm RMS on this bump (measured by the benchmark).
    p, n, _, _ = grid(5, 5)
    g = fit_gp_surface(p, n)
    rmse = np.sqrt(np.mean((g.height(QX, QY) - bump(QX, QY)) ** 2))
    assert rmse < 1e-4
    # The slopes matter: the same GP without slope information (vertical normals) is worse.
    flat_n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    g0 = fit_gp_surface(p, flat_n)
    assert np.sqrt(np.mean((g0.height(QX, QY) - bump(QX, QY)) ** 2)) > 10 * rmse


def test_std_is_small_at_contacts_and_grows_away_from_them():
    p, n, _, _ = grid(5, 5)
    g = fit_gp_surface(p, n, hyper=GPHyper(0.03, 0.005, 1e-4, 0.01))
    at = g.std(p[:, 0], p[:, 1])
    between = g.std(p[:, 0] + 0.0175, p[:, 1] + 0.0175)
    far = g.std(np.array([0.4]), np.array([0.3]))
    G, _ = gpk.slopes_from_normals(n)
    sigma_z = 1e-4 * np.sqrt(1 + np.sum(G * G, axis=1))   # the height noise of each contact
    assert (at <= sigma_z).all()
    assert (between > at).mean() > 0.9
    assert far[0] == pytest.approx(0.005, rel=1e-6)   # the prior std, far from everything


def test_scattered_contacts_and_the_conservative_mode():
    rng = np.random.default_rng(5)
    xy = np.column_stack([rng.uniform(0.08, 0.22, 40), rng.uniform(-0.07, 0.07, 40)])
    p = np.column_stack([xy, bump(xy[:, 0], xy[:, 1])]) + rng.normal(0, 5e-4, (40, 3))
    n = normals(*bump_grad(xy[:, 0], xy[:, 1]))
    g = fit_gp_surface(p, n)
    inside = g.inside(QX, QY)
    assert inside.mean() > 0.5
    upper = g.height_upper(QX, QY)
    z, s = g.height_and_std(QX, QY)
    floor = g.conservative_noise_fraction * g.hyper.sigma_p_m
    np.testing.assert_allclose(upper, z + g.conservative_k * np.sqrt(s * s + floor * floor))
    below = np.mean(upper[inside] < bump(QX, QY)[inside])
    assert below <= 0.05                         # the stated probability of the default mode
    V, T = g.mesh(20)
    assert np.isfinite(V).all() and len(T) > 0


def test_fit_needs_two_contacts():
    with pytest.raises(ValueError, match="at least 2"):
        fit_gp_surface(np.zeros((1, 3)), np.array([[0, 0, 1.0]]))


# -- the public API ----------------------------------------------------------------------------

def test_every_method_estimates_the_bump():
    cs = contacts(5, 5)
    for method in METHODS:
        est = estimate_surface(cs, method=method)
        z = est.height(QX, QY)
        ok = np.isfinite(z)
        assert ok.mean() > 0.95, method
        assert np.sqrt(np.mean((z[ok] - bump(QX, QY)[ok]) ** 2)) < 1e-3, method
        assert (est.height_upper(QX, QY)[ok] >= z[ok]).all()
    assert DEFAULT_METHOD in METHODS
    assert parse_method("thesis-literal-m3") == ("thesis", False, "m3")
    with pytest.raises(ValueError, match="not one of"):
        parse_method("bezier")


# -- mesh export -------------------------------------------------------------------------------

def test_mesh_writers_round_trip(tmp_path):
    est = estimate_surface(contacts(3, 3), method="thesis-highest")
    V, T = est.mesh(4)
    text = obj_bytes(V, T, comment="test").decode()
    vs = np.array([[float(t) for t in line.split()[1:]] for line in text.splitlines()
                   if line.startswith("v ")])
    fs = np.array([[int(t) for t in line.split()[1:]] for line in text.splitlines()
                   if line.startswith("f ")])
    np.testing.assert_allclose(vs, V, atol=1e-9)
    np.testing.assert_array_equal(fs - 1, T)
    ply = ply_bytes(V, T).decode().splitlines()
    assert f"element vertex {len(V)}" in ply and f"element face {len(T)}" in ply
    assert ply[ply.index("end_header") + len(V) + 1].startswith("3 ")
    data = stl_bytes(V, T)
    assert len(data) == 84 + 50 * len(T) and struct.unpack_from("<I", data, 80)[0] == len(T)
    path = write_mesh(tmp_path / "s.stl", V, T)
    nrm, facets = read_stl(path)
    np.testing.assert_allclose(facets, V[T], atol=1e-6)
    assert (nrm[:, 2] > 0).all()
    for suffix in (".obj", ".ply"):
        assert write_mesh(tmp_path / f"s{suffix}", V, T).stat().st_size > 0
    with pytest.raises(ValueError, match="suffix"):
        write_mesh(tmp_path / "s.dae", V, T)
    with pytest.raises(ValueError, match="not finite"):
        obj_bytes(np.array([[np.nan, 0, 0]]), np.zeros((0, 3), int))


# -- the LeafSystem ----------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["thesis-highest", "gp"])
def test_leaf_system_updates_per_new_contact_and_caches(method):
    cs = contacts(4, 4)
    system = SurfaceEstimator(method=method)
    context = system.CreateDefaultContext()
    port_in = system.GetInputPort("contacts")
    port_out = system.GetOutputPort("surface_estimate")
    port_in.FixValue(context, ())
    assert port_out.Eval(context) is None
    fits = 0
    last = None
    for k in (1, 3, 5, 6, 16):
        port_in.FixValue(context, cs[:k])
        est = port_out.Eval(context)
        if k < (6 if method == "thesis-highest" else 2):
            assert est is None                   # thesis: no 2x2 block yet; GP: 1 contact
        else:
            assert est is not None and est is not last
            assert np.isfinite(est.height(cs[0].p_W[0] + 0.001, cs[0].p_W[1] + 0.001))
            last = est
        fits = system.fit_count(context)
    # Same contacts again (a new tuple object with equal contents): no refit, same object.
    port_in.FixValue(context, tuple(cs[:16]))
    assert port_out.Eval(context) is last and system.fit_count(context) == fits
    if method == "thesis-highest":
        assert isinstance(last, BezierSurface) and len(last) == 9
    else:
        z = last.height(QX, QY)
        assert np.sqrt(np.mean((z - bump(QX, QY)) ** 2)) < 2e-3


def test_leaf_system_rejects_an_unknown_method():
    with pytest.raises(ValueError, match="not one of"):
        SurfaceEstimator(method="spline")


def test_leaf_system_keeps_its_memory_in_the_context():
    # Two contexts of one system fed different contacts keep separate estimates; a clone of a
    # context carries its estimate along (nothing is remembered on the system object).
    cs = contacts(4, 4)
    system = SurfaceEstimator(method="gp")
    c1, c2 = system.CreateDefaultContext(), system.CreateDefaultContext()
    port_in, port_out = system.GetInputPort("contacts"), system.GetOutputPort("surface_estimate")
    port_in.FixValue(c1, cs[:16])
    port_in.FixValue(c2, cs[:5])
    assert len(port_out.Eval(c1)) == 16 and len(port_out.Eval(c2)) == 5
    assert system.fit_count(c1) == 1 and system.fit_count(c2) == 1
    c3 = c1.Clone()
    assert len(port_out.Eval(c3)) == 16 and system.fit_count(c3) == 1


def test_leaf_system_estimate_does_not_depend_on_the_evaluation_order():
    # The cache entry is a function of the contact tuple: a context evaluated after every new
    # contact (a survey), one evaluated at three prefixes, one evaluated once at the end and one
    # that saw an unrelated tuple first give the same GP, searches and hyperparameters included.
    # (Extending the tracker by the whole difference at once searched where the evaluations
    # happened to fall: at 3, 11 and 25 contacts vs after contacts 2-5, 9, 14 and 21.)
    cs = contacts(5, 5)
    system = SurfaceEstimator(method="gp")
    port_in, port_out = system.GetInputPort("contacts"), system.GetOutputPort("surface_estimate")
    orders = {"every contact": range(1, 26), "three prefixes": (3, 11, 25), "once": (25,),
              "another tuple first": ("reversed", 25)}
    results = {}
    for name, order in orders.items():
        context = system.CreateDefaultContext()
        for k in order:
            port_in.FixValue(context, cs[::-1][:12] if k == "reversed" else cs[:k])
            port_out.Eval(context)
        est = port_out.Eval(context)
        results[name] = (est.height(QX, QY), est.std(QX, QY), system.searches(context),
                         est.hyper)
    z, std, searches, hyper = results["every contact"]
    assert searches > 3  # the policy searched more than once past always_below
    for name, (z_k, std_k, searches_k, hyper_k) in results.items():
        # Same operations in the same order: equal to rounding (1e-12 m, far below the pad's
        # 0.1 mm resolution).
        assert np.max(np.abs(z_k - z)) < 1e-12, name
        assert np.max(np.abs(std_k - std)) < 1e-12, name
        assert searches_k == searches and hyper_k == hyper, name


# -- the incremental GP --------------------------------------------------------------------------

def test_extending_the_cholesky_factor_equals_the_batch_posterior():
    # Same hyperparameters and plane: adding contacts one at a time (and two at once) gives the
    # batch posterior up to rounding (the factor of a matrix is unique).
    p, n, _, _ = grid(5, 5)
    hyper = GPHyper(0.03, 0.005, 1e-4, 0.01)
    plane = plane_mean(p, n)
    batch = GPState(hyper, plane, capacity=25)
    batch.add(p, n)
    inc = GPState(hyper, plane, capacity=2)          # forces the arrays to grow
    for k in range(23):
        inc.add(p[k], n[k])
    inc.add(p[23:], n[23:])
    zb, sb = batch.surface().height_and_std(QX, QY)
    zi, si = inc.surface().height_and_std(QX, QY)
    np.testing.assert_allclose(zi, zb, atol=1e-12)
    np.testing.assert_allclose(si, sb, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(inc.surface().normal_at(QX, QY), batch.surface().normal_at(QX, QY),
                               atol=1e-10)


def test_a_surface_handed_out_stays_valid_while_the_state_grows():
    p, n, _, _ = grid(5, 5)
    state = GPState(GPHyper(0.03, 0.005, 1e-4, 0.01), plane_mean(p, n), capacity=30)
    state.add(p[:10], n[:10])
    early = state.surface()
    before = early.height(QX, QY)
    state.add(p[10:], n[10:])
    np.testing.assert_array_equal(early.height(QX, QY), before)
    assert len(early) == 10 and len(state.surface()) == 25


def test_mahalanobis_of_a_new_contact_is_chi_square_when_the_model_holds():
    # Contacts drawn from the GP prior itself: the squared Mahalanobis distance of each new
    # contact's 3 observations is chi-square with 3 dof, mean 3 (tolerance: 5 sigma of the mean
    # of 60 samples, sd sqrt(6 / 60) = 0.32).
    rng = np.random.default_rng(3)
    hyper = GPHyper(0.03, 0.003, 2e-4, 0.02)
    xy = rng.uniform(0.0, 0.15, (61, 2))
    K = gpk._obs_cov(xy, xy, hyper)
    K[np.diag_indices_from(K)] += np.tile([2e-4 ** 2, 0.02 ** 2, 0.02 ** 2], 61)
    obs = np.linalg.cholesky(K) @ rng.normal(size=3 * 61)
    z, gx, gy = obs[0::3], obs[1::3], obs[2::3]
    # Slopes near 0: the (1 + |g|^2) noise weights are ~1, as the draw assumed.
    p = np.column_stack([xy, z])
    nn = normals(gx, gy)
    state = GPState(hyper, (0.0, 0.0, 0.0))
    state.add(p[0], nn[0])
    d2 = [state.add(p[k], nn[k])[0] for k in range(1, 61)]
    assert abs(np.mean(d2) - 3.0) < 5 * np.sqrt(6.0 / 60)


def test_tracker_searches_rarely_and_when_surprised():
    p, n, _, _ = grid(9, 14)
    tracker = GPTracker(RefitPolicy(growth=1.5, min_new=4, always_below=6))
    for k in range(len(p)):
        est = tracker.extend(p[k], n[k])
    # Searches at 2..5 (always), then at 1.5x growth: 8 or 9, 13, 20, 30, 45, 68, 102: about 12,
    # far fewer than the 125 updates.
    assert tracker.searches <= 14 and tracker.updates >= len(p) - 2
    rmse = np.sqrt(np.mean((est.height(QX, QY) - bump(QX, QY)) ** 2))
    assert rmse < 1e-4
    # A contact 5 mm off the surface is far outside the posterior: the next extend searches.
    before = tracker.searches
    q = p[40] + [0.001, 0.001, 0.005]
    tracker.extend(q, n[40])
    assert tracker.searches == before + 1


def test_lattice_heights_by_separable_products_equal_pointwise_heights():
    p, n, _, _ = grid(5, 5)
    g = fit_gp_surface(p, n, hyper=GPHyper(0.03, 0.005, 1e-4, 0.01, 0.002))
    xs, ys = np.linspace(0.07, 0.23, 17), np.linspace(-0.08, 0.08, 11)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    np.testing.assert_allclose(g.height_grid(xs, ys), g.height(X, Y), atol=1e-12)
