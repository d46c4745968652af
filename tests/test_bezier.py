"""Biquadratic Bezier patches (thesis 4.3): the Bernstein definition, continuity, surveys,
queries."""

import numpy as np
import pytest

from palpate.systems import bezier
from palpate.systems.bezier import fit_bezier_surface


def de_casteljau(net, u, v):
    """Reference: repeated linear interpolation of a 3x3 net, first along r (u) then s (v)."""
    rows = []
    for s in range(3):
        pts = [net[r, s] for r in range(3)]
        while len(pts) > 1:
            pts = [(1 - u) * a + u * b for a, b in zip(pts[:-1], pts[1:])]
        rows.append(pts[0])
    while len(rows) > 1:
        rows = [(1 - v) * a + v * b for a, b in zip(rows[:-1], rows[1:])]
    return rows[0]


def survey(height, grad, lines=5, points=5, x=(0.08, 0.22), y=(-0.07, 0.07)):
    """Exact contacts of a height field z = height(x, y) on a lines x points grid (W, metres)."""
    X, Y = np.meshgrid(np.linspace(*x, points), np.linspace(*y, lines))
    gx, gy = grad(X, Y)
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    p = np.stack([X, Y, height(X, Y)], -1)
    L, I = np.meshgrid(np.arange(lines), np.arange(points), indexing="ij")
    return p.reshape(-1, 3), n.reshape(-1, 3), L.ravel(), I.ravel()


def bump(x, y):
    return 0.02 * np.exp(-((x - 0.15) ** 2 + y ** 2) / (2 * 0.04 ** 2))


def bump_grad(x, y):
    z = bump(x, y)
    return -z * (x - 0.15) / 0.04 ** 2, -z * y / 0.04 ** 2


def test_bernstein_evaluation_matches_de_casteljau():
    rng = np.random.default_rng(0)
    nets = rng.normal(size=(4, 3, 3, 3))
    u = rng.random(7)
    v = rng.random(5)
    grid = bezier.evaluate_grid(nets, u, v)
    for p in range(4):
        for a in range(7):
            for b in range(5):
                np.testing.assert_allclose(grid[p, a, b], de_casteljau(nets[p], u[a], v[b]),
                                           atol=1e-14)


def test_basis_is_a_partition_of_unity_and_derivatives_match_differences():
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(bezier.bernstein2(t).sum(1), 1.0, atol=1e-15)
    h = 1e-6
    fd = (bezier.bernstein2(t + h) - bezier.bernstein2(t - h)) / (2 * h)
    np.testing.assert_allclose(bezier.bernstein2_d(t), fd, atol=1e-8)
    rng = np.random.default_rng(1)
    nets = rng.normal(size=(3, 3, 3, 3))
    u, v = rng.random(3), rng.random(3)
    _, pu, pv = bezier.evaluate_points(nets, [0, 1, 2], u, v, derivatives=True)
    fu = (bezier.evaluate_points(nets, [0, 1, 2], u + h, v)
          - bezier.evaluate_points(nets, [0, 1, 2], u - h, v)) / (2 * h)
    fv = (bezier.evaluate_points(nets, [0, 1, 2], u, v + h)
          - bezier.evaluate_points(nets, [0, 1, 2], u, v - h)) / (2 * h)
    np.testing.assert_allclose(pu, fu, atol=1e-8)
    np.testing.assert_allclose(pv, fv, atol=1e-8)


@pytest.mark.parametrize("lines,points,patches", [(5, 5, 16), (9, 14, 104), (3, 3, 4)])
def test_survey_patch_counts(lines, points, patches):
    s = fit_bezier_surface(*survey(bump, bump_grad, lines, points))
    assert len(s) == patches and not s.skipped


def test_neighbouring_patches_share_edges_exactly():
    s = fit_bezier_surface(*survey(bump, bump_grad, 5, 6))
    index = {tuple(k): p for p, k in enumerate(s.keys)}
    t = np.linspace(0, 1, 33)
    checked = 0
    for (a, b), p in index.items():
        if (a, b + 1) in index:                       # along the line: u = 1 meets u = 0
            q = index[(a, b + 1)]
            np.testing.assert_array_equal(s.nets[p][2], s.nets[q][0])
            np.testing.assert_array_equal(s.point(p, 1.0, t), s.point(q, 0.0, t))
            checked += 1
        if (a + 1, b) in index:                       # across lines: v = 1 meets v = 0
            q = index[(a + 1, b)]
            np.testing.assert_array_equal(s.nets[p][:, 2], s.nets[q][:, 0])
            np.testing.assert_array_equal(s.point(p, t, 1.0), s.point(q, t, 0.0))
            checked += 1
    assert checked == 4 * 4 + 3 * 5


def test_corners_are_the_contacts():
    p, n, L, I = survey(bump, bump_grad, 4, 4)
    s = fit_bezier_surface(p, n, L, I)
    for k, (a, b) in enumerate(s.keys):
        row = lambda aa, bb: p[(L == aa) & (I == bb)][0]  # noqa: E731
        np.testing.assert_array_equal(s.point(k, 0, 0)[0], row(a, b))
        np.testing.assert_array_equal(s.point(k, 1, 1)[0], row(a + 1, b + 1))


def test_a_plane_is_reproduced_exactly():
    def plane(x, y):
        return 0.03 + 0.2 * (x - 0.15) - 0.1 * y

    p, n, L, I = survey(plane, lambda x, y: (0.2 + 0 * x, -0.1 + 0 * y), 4, 5)
    s = fit_bezier_surface(p, n, L, I)
    assert s.rule_counts["parallel"] == sum(s.rule_counts.values())
    X, Y = np.meshgrid(np.linspace(0.085, 0.215, 30), np.linspace(-0.065, 0.065, 30))
    np.testing.assert_allclose(s.height(X, Y), plane(X, Y), atol=1e-12)
    nrm = s.normal_at(X, Y)
    expected = np.array([-0.2, 0.1, 1.0]) / np.linalg.norm([-0.2, 0.1, 1.0])
    np.testing.assert_allclose(nrm.reshape(-1, 3), np.broadcast_to(expected, (900, 3)),
                               atol=1e-12)


def test_cylinder_patch_centre_has_the_conic_error_in_closed_form():
    # Lying cylinder of radius R along y, lines across it: a quadratic edge whose control point
    # is the tangent intersection of an arc of half angle a peaks at R (cos a + sec a) / 2.
    R, a = 0.05, np.radians(20)

    def cyl(x, y):
        return np.sqrt(R ** 2 - (x - 0.15) ** 2) + 0 * y

    def cyl_grad(x, y):
        return -(x - 0.15) / cyl(x, y), 0 * y

    half = R * np.sin(a)
    s = fit_bezier_surface(*survey(cyl, cyl_grad, 3, 2, x=(0.15 - half, 0.15 + half),
                                   y=(-0.02, 0.02)))
    peak = s.point(0, 0.5, 0.5)[0]
    assert peak[0] == pytest.approx(0.15, abs=1e-12)
    assert peak[2] == pytest.approx(R * (np.cos(a) + 1 / np.cos(a)) / 2, abs=1e-12)


def test_height_query_inverts_the_parametrisation():
    s = fit_bezier_surface(*survey(bump, bump_grad, 5, 5))
    rng = np.random.default_rng(2)
    patch = rng.integers(0, len(s), 500)
    u, v = rng.random(500), rng.random(500)
    pts = s.point(patch, u, v)
    np.testing.assert_allclose(s.height(pts[:, 0], pts[:, 1]), pts[:, 2], atol=1e-12)
    found, uu, vv = s.locate(pts[:, 0], pts[:, 1])
    same = found == patch
    np.testing.assert_allclose(uu[same], u[same], atol=1e-9)
    assert same.mean() > 0.95        # the rest lie on shared boundaries within rounding
    assert np.isnan(s.height(np.array([0.5, 0.15]), np.array([0.0, 0.5]))).all()


def test_normals_are_unit_outward_and_perpendicular_to_the_surface():
    s = fit_bezier_surface(*survey(bump, bump_grad, 5, 5))
    rng = np.random.default_rng(4)
    patch, u, v = rng.integers(0, len(s), 100), rng.random(100), rng.random(100)
    n = s.normal(patch, u, v)
    _, pu, pv = bezier.evaluate_points(s.nets, patch, u, v, derivatives=True)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    assert np.abs(np.einsum("nk,nk->n", n, pu)).max() < 1e-12
    assert np.abs(np.einsum("nk,nk->n", n, pv)).max() < 1e-12
    assert (n[:, 2] > 0).all()


def test_lines_numbered_against_y_still_give_outward_normals_and_mesh():
    p, n, L, I = survey(bump, bump_grad, 4, 4)
    s = fit_bezier_surface(p, n, L.max() - L, I)       # line 0 now at the largest y
    assert s.flip.all()
    assert (s.normal(np.arange(len(s)), 0.5, 0.5)[:, 2] > 0).all()
    V, T = s.mesh(5)
    tri_n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    assert (tri_n[:, 2] > 0).all()


def test_mesh_is_welded_along_shared_edges():
    s = fit_bezier_surface(*survey(bump, bump_grad, 5, 6))
    n = 7
    V, T = s.mesh(n)
    assert len(V) == (4 * (n - 1) + 1) * (5 * (n - 1) + 1)
    assert len(T) == len(s) * 2 * (n - 1) ** 2
    # Every interior edge is shared by exactly two triangles (no cracks, no duplicates).
    e = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert set(counts.tolist()) <= {1, 2}
    boundary = (counts == 1).sum()
    assert boundary == 2 * (4 + 5) * (n - 1)
    tri_n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    assert (tri_n[:, 2] > 0).all()


def test_missing_probe_and_ragged_lines_skip_and_report():
    p, n, L, I = survey(bump, bump_grad, 4, 5)
    hole = (L == 1) & (I == 2)
    short = (L == 3) & (I >= 3)                       # line 3 ends after index 2
    keep = ~(hole | short)
    s = fit_bezier_surface(p[keep], n[keep], L[keep], I[keep])
    keys = {tuple(k) for k in s.keys}
    around_hole = {(0, 1), (0, 2), (1, 1), (1, 2)}
    assert not keys & around_hole
    assert not keys & {(2, 2), (2, 3)}
    assert len(s) == 3 * 4 - 4 - 2
    reasons = {(sk.line, sk.index): sk.reason for sk in s.skipped}
    assert "(1, 2)" in reasons[(0, 1)] and "(3, 3)" in reasons[(2, 2)]


def test_missing_line_and_duplicate_probe_are_reported():
    p, n, L, I = survey(bump, bump_grad, 4, 3)
    keep = L != 2
    s = fit_bezier_surface(p[keep], n[keep], L[keep], I[keep])
    assert len(s) == 2
    assert any("line 2 is missing" in sk.reason for sk in s.skipped)
    # A probe recorded twice: the later row wins and the duplicate is reported.
    p2 = np.vstack([p, p[:1] + [0, 0, 0.001]])
    s2 = fit_bezier_surface(p2, np.vstack([n, n[:1]]), np.append(L, L[0]), np.append(I, I[0]))
    np.testing.assert_allclose(s2.nets[0, 0, 0], p[0] + [0, 0, 0.001])
    assert any("twice" in sk.reason for sk in s2.skipped)


def test_highest_middle_rule_is_at_least_every_other_rule():
    data = survey(lambda x, y: -bump(x, y), lambda x, y: tuple(-g for g in bump_grad(x, y)))
    nets = {r: fit_bezier_surface(*data, middle=r).nets for r in ("m1", "m2", "m3", "m4",
                                                                  "highest")}
    mids = np.stack([nets[r][:, 1, 1, 2] for r in ("m1", "m2", "m3", "m4")])
    np.testing.assert_allclose(nets["highest"][:, 1, 1, 2], mids.max(axis=0))
    # Only the middle differs between rules: the edges are shared.
    np.testing.assert_array_equal(nets["m1"][:, 0], nets["m3"][:, 0])


def test_empty_survey_gives_an_empty_surface():
    p, n, L, I = survey(bump, bump_grad, 1, 4)
    s = fit_bezier_surface(p, n, L, I)
    assert len(s) == 0
    V, T = s.mesh(4)
    assert V.shape == (0, 3) and T.shape == (0, 3)
    assert np.isnan(s.height(0.1, 0.0))
