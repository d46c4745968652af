"""The pad measurement model: touch points, bridging, the footprint-averaged GP."""

import numpy as np
import pytest

from palpate.systems import pad_model as pm
from palpate.systems.gp_kernel import GPHyper
from palpate.systems.gp_surface import fit_gp_surface

R_SPHERE = 0.05


def cap(x, y):
    """A sphere cap of radius 50 mm, top at (0.15, 0.0, 0.03), W [m]."""
    return 0.03 - R_SPHERE + np.sqrt(R_SPHERE ** 2 - (x - 0.15) ** 2 - y ** 2)


def cap_normal(x, y):
    n = np.stack([x - 0.15, y, cap(x, y) - (0.03 - R_SPHERE)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_a_face_tangent_to_a_sphere_touches_at_the_tangent_point():
    # The face plane tangent to the cap at q, centre displaced 3 mm along the plane: the touch
    # point search on the true surface finds q (lattice step 24 mm / 48 = 0.5 mm), and the face
    # floats above the surface at its centre by the sphere's sag, R - sqrt(R^2 - e^2) ~ 0.09 mm.
    model = pm.PadModel(lattice=49)
    q = np.array([0.16, 0.005])
    n = cap_normal(*q)
    g = -n[:2] / n[2]
    e = np.array([0.003, 0.0])
    c = np.array([*(q + e), cap(*q) + g @ e])
    qq, gap, excess = pm.touch_points(c[None], n[None], cap, model)
    assert np.linalg.norm(qq[0, :2] - q) < 0.5e-3
    assert excess[0] == pytest.approx(0.0, abs=1e-6)
    sag = R_SPHERE - np.sqrt(R_SPHERE ** 2 - (e @ e) * (1 + g[0] ** 2))
    assert gap[0] == pytest.approx(sag, rel=0.1)
    assert pm.bridging_flags(c[None], qq, gap, model)[0]        # offset 3 mm > 2 mm


def test_a_face_on_a_plane_does_not_bridge_and_one_over_a_dip_does():
    model = pm.PadModel()
    plane = lambda x, y: 0.02 + 0.1 * x - 0.05 * y        # noqa: E731
    n = np.array([-0.1, 0.05, 1.0]) / np.linalg.norm([-0.1, 0.05, 1.0])
    c = np.array([[0.15, 0.0, plane(0.15, 0.0)]])
    q, gap, excess = pm.touch_points(c, n[None], plane, model)
    assert abs(gap[0]) < 1e-12 and abs(excess[0]) < 1e-12
    assert not pm.bridging_flags(c, c, gap, model)[0]
    # A dip 1 mm deep, 8 mm wide under a flat face resting on its rim: the face floats 1 mm
    # above the surface at its centre.
    dip = lambda x, y: -0.001 * np.exp(-((x - 0.15) ** 2 + y ** 2) / (2 * 0.004 ** 2))  # noqa
    c = np.array([[0.15, 0.0, 0.0]])
    q, gap, excess = pm.touch_points(c, np.array([[0.0, 0.0, 1.0]]), dip, model)
    assert gap[0] == pytest.approx(0.001, rel=1e-6)
    assert excess[0] == pytest.approx(0.0, abs=1e-6)
    assert pm.bridging_flags(c, q, gap, model)[0]


def test_tilt_offset_moves_the_point_uphill_along_the_face_plane():
    n = np.array([[-0.2, 0.0, 1.0]]) / np.linalg.norm([-0.2, 0.0, 1.0])  # surface rises to +x
    q = pm.tilt_offset_touch_points(np.array([[0.15, 0.0, 0.02]]), n, 0.01)
    assert q[0, 0] > 0.15 and q[0, 2] > 0.02
    assert (q[0, 2] - 0.02) / (q[0, 0] - 0.15) == pytest.approx(0.2, rel=1e-12)


def test_footprint_gp_undoes_the_pads_smoothing():
    # A bump 8 mm wide seen through a Gaussian footprint of std 4 mm: each contact observes the
    # footprint-averaged height and slope (computed by quadrature). A GP told about the
    # footprint recovers the point surface; one that takes the averages as point values
    # reports the smoothed bump (its peak (8^2 / (8^2 + 4^2)) = 80 % of the truth's).
    r, w, A = 0.004, 0.008, 0.002
    f = lambda x, y: A * np.exp(-((x - 0.03) ** 2 + (y - 0.03) ** 2) / (2 * w * w))  # noqa
    xs = np.linspace(0.0, 0.06, 13)
    X, Y = np.meshgrid(xs, xs)
    u = np.linspace(-4 * r, 4 * r, 41)
    U, V = np.meshgrid(u, u)
    wgt = np.exp(-(U ** 2 + V ** 2) / (2 * r * r))
    wgt /= wgt.sum()
    h = 1e-6
    z = np.array([(f(x + U, y + V) * wgt).sum() for x, y in zip(X.ravel(), Y.ravel())])
    gx = np.array([((f(x + U + h, y + V) - f(x + U - h, y + V)) * wgt).sum() / (2 * h)
                   for x, y in zip(X.ravel(), Y.ravel())])
    gy = np.array([((f(x + U, y + V + h) - f(x + U, y + V - h)) * wgt).sum() / (2 * h)
                   for x, y in zip(X.ravel(), Y.ravel())])
    p = np.column_stack([X.ravel(), Y.ravel(), z])
    n = np.column_stack([-gx, -gy, np.ones_like(gx)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    Q = np.meshgrid(np.linspace(0.01, 0.05, 21), np.linspace(0.01, 0.05, 21))
    truth = f(*Q)
    point = fit_gp_surface(p, n, hyper=GPHyper(w, A, 1e-6, 1e-4, 0.0))
    pad = fit_gp_surface(p, n, hyper=GPHyper(w, A, 1e-6, 1e-4, r))
    e_point = np.sqrt(np.mean((point.height(*Q) - truth) ** 2))
    e_pad = np.sqrt(np.mean((pad.height(*Q) - truth) ** 2))
    assert point.height(0.03, 0.03) == pytest.approx(0.8 * A, rel=0.02)
    assert pad.height(0.03, 0.03) == pytest.approx(A, rel=0.02)
    assert e_pad < 0.1 * e_point


def test_footprint_likelihood_gradient_matches_finite_differences():
    from palpate.systems import gp_kernel as gpk
    rng = np.random.default_rng(2)
    X = rng.uniform(0, 0.05, (8, 2))
    G = rng.normal(0, 0.1, (8, 2))
    y = np.concatenate([rng.normal(0, 1e-3, 8), G[:, 0], G[:, 1]])
    g2 = (G * G).sum(1)
    use = np.ones(8, bool)
    keep = np.ones(24, bool)
    theta = np.log([0.02, 0.003, 2e-4, 0.02])
    _, grad = gpk._neg_log_ml(theta, X, y, g2, use, keep, 0.006)
    for q in range(4):
        d = np.zeros(4)
        d[q] = 1e-6
        fd = (gpk._neg_log_ml(theta + d, X, y, g2, use, keep, 0.006)[0]
              - gpk._neg_log_ml(theta - d, X, y, g2, use, keep, 0.006)[0]) / 2e-6
        assert grad[q] == pytest.approx(fd, rel=1e-4, abs=1e-5)


class _Parabola:
    """z = a (x - c)^2 + b (x - c) in W [m], with a constant std: a known surface for the
    footprint model."""

    def __init__(self, a, b, c, std=1e-5):
        self.a, self.b, self.c, self.s = a, b, c, std

    def height(self, x, y):
        u = np.asarray(x, float) - self.c
        return self.a * u * u + self.b * u + 0.0 * np.asarray(y, float)

    def std(self, x, y):
        return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, self.s)

    def normal_at(self, x, y):
        g = 2 * self.a * (np.asarray(x, float) - self.c) + self.b
        n = np.stack([-g, np.zeros_like(g), np.ones_like(g)], -1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_footprint_normal_error_is_the_normal_where_a_level_face_rests_on_a_parabola():
    from palpate.models.tactile_module import PAD_SIZE
    from palpate.systems.pad_model import PadModel, footprint_normal_error

    c, h = 0.15, 0.5 * PAD_SIZE[0]
    p = np.array([[c, 0.0, 0.0]])                       # yaw 0: the face's edges along x, y
    n = np.array([[0.0, 0.0, 1.0]])
    # symmetric concave relief: the face rests on both edges x = c +- h, centroid at the centre
    err, lift, sd = footprint_normal_error(p, n, _Parabola(10.0, 0.0, c))
    assert err[0] < 1e-9 and lift[0] == pytest.approx(10.0 * h * h, rel=1e-9)
    assert sd[0] == pytest.approx(1e-5)
    # tilted relief: it rests on the uphill edge x = c + h, where the slope is 2 a h + b
    a, b = 10.0, 0.05
    err, lift, _ = footprint_normal_error(p, n, _Parabola(a, b, c), PadModel(gap_threshold_m=1e-6))
    assert np.degrees(err[0]) == pytest.approx(np.degrees(np.arctan(2 * a * h + b)), abs=1e-6)
    assert lift[0] == pytest.approx(a * h * h + b * h, rel=1e-9)
    # a plane under the face: no lift, no error
    err, lift, _ = footprint_normal_error(p, n, _Parabola(0.0, 0.0, c))
    assert err[0] < 1e-9 and abs(lift[0]) < 1e-12
