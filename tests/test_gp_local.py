"""The local-experts GP (systems/gp_local.py): its partition of unity, agreement with the exact
GP where both run, the blended surface's own slopes, and the hand-over above the exact limit."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.models import surfaces as truth_surfaces
from palpate.systems import gp_local
from palpate.systems.gp_surface import fit_gp_surface, loo_residuals


def _survey(name: str, lines: int, points: int, seed: int):
    """Noisy contacts (0.5 mm per axis, 3 deg tilts: bench_surface's noise) of a truth surface."""
    surf = truth_surfaces.get_surface(name)
    P, N = surf.probe_grid(lines, points)
    p, n = P.reshape(-1, 3), N.reshape(-1, 3)
    rng = np.random.default_rng(seed)
    p = p + rng.normal(0.0, 0.5e-3, p.shape)
    a = np.cross(n, rng.normal(size=n.shape))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    ang = rng.normal(0.0, np.radians(3.0), len(n))[:, None]
    n = n * np.cos(ang) + np.cross(a, n) * np.sin(ang)
    return surf, p, n / np.linalg.norm(n, axis=1, keepdims=True)


def test_tile_weights_are_a_partition_of_unity_with_their_derivatives():
    axis = gp_local._Axis(0.0, 0.1, 4)
    v = np.linspace(-0.01, 0.11, 2401)
    w, dw = axis.weights(v)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(dw.sum(axis=0), 0.0, atol=1e-9)
    assert np.all(w >= 0.0) and np.all((w > 0).sum(axis=0) <= 2)
    h = 1e-7  # the derivative is the weight's slope (central differences, smooth step)
    wp, _ = axis.weights(v + h)
    wm, _ = axis.weights(v - h)
    np.testing.assert_allclose(dw, (wp - wm) / (2 * h), atol=1e-4 * np.abs(dw).max())


@pytest.mark.parametrize("name", ["many_bumps", "waves"])
def test_within_ten_percent_of_the_exact_gp_where_both_run(name):
    surf, p, n = _survey(name, 20, 20, seed=3)
    x0, y0, x1, y1 = surf.region
    qx, qy = np.meshgrid(np.linspace(x0 + 0.02 * (x1 - x0), x1 - 0.02 * (x1 - x0), 40),
                         np.linspace(y0 + 0.02 * (y1 - y0), y1 - 0.02 * (y1 - y0), 40))
    zt = surf.height(qx, qy)
    exact = fit_gp_surface(p, n)
    local = gp_local.fit_local_gp_surface(p, n)
    assert local.axes[0].count * local.axes[1].count >= 4  # really local at 400 contacts
    rmse = [float(np.sqrt(np.mean((g.height(qx, qy) - zt) ** 2))) for g in (exact, local)]
    assert rmse[1] <= 1.10 * rmse[0], rmse
    # and the lattice form is the pointwise one
    xs, ys = qx[0], qy[:, 0]
    np.testing.assert_allclose(local.height_grid(xs, ys), local.height(*np.meshgrid(
        xs, ys, indexing="ij")), atol=1e-12)


def test_slopes_are_the_blended_means_gradient_and_std_is_small_at_contacts():
    _, p, n = _survey("convex_peak", 20, 20, seed=5)
    g = gp_local.fit_local_gp_surface(p, n, tile_contacts=40)
    rng = np.random.default_rng(1)
    lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    x, y = rng.uniform(lo[0], hi[0], 300), rng.uniform(lo[1], hi[1], 300)
    gx, gy = g.slopes(x, y)
    h = 1e-6
    fx = (g.height(x + h, y) - g.height(x - h, y)) / (2 * h)
    fy = (g.height(x, y + h) - g.height(x, y - h)) / (2 * h)
    np.testing.assert_allclose(gx, fx, atol=1e-5)
    np.testing.assert_allclose(gy, fy, atol=1e-5)
    s_at = g.std(p[:, 0], p[:, 1])
    s_far = g.std(np.array([hi[0] + 0.03]), np.array([hi[1] + 0.03]))
    assert np.all(s_at >= 0.0) and np.median(s_at) < 1.0e-3 and s_far[0] > 3 * np.median(s_at)


def test_above_the_exact_limit_the_fit_hands_over_and_leave_one_out_finds_an_outlier():
    _, p, n = _survey("many_bumps", 23, 23, seed=7)  # 529 contacts
    p[260, 2] += 5e-3  # one contact 5 mm high
    g = gp_local.fit_surface_gp(p, n)
    assert isinstance(g, gp_local.LocalGPSurface) and len(g) == 529
    rz, rg = loo_residuals(g)
    assert rz.shape == (529,) and rg.shape == (529, 2)
    assert int(np.argmax(np.abs(rz))) == 260 and rz[260] > 3e-3
    assert g.to_json()["local_experts"]["tiles"][0] >= 2
    with pytest.raises(ValueError, match="above the limit"):
        gp_local.fit_local_gp_surface(np.zeros((gp_local.MAX_CONTACTS + 1, 3)),
                                      np.tile([0.0, 0.0, 1.0], (gp_local.MAX_CONTACTS + 1, 1)))


def test_the_experts_fast_query_is_the_exact_gps_query():
    _, p, n = _survey("waves", 8, 8, seed=2)
    g = fit_gp_surface(p, n)  # an exact GPSurface: the experts are of this class
    q = np.random.default_rng(4).uniform(p[:, :2].min(0), p[:, :2].max(0), (500, 2))
    z, s = gp_local._expert_height_std(g, q, True)
    z0, s0 = g._height_std(q, True)
    np.testing.assert_allclose(z, z0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s, s0, rtol=0, atol=1e-12)
