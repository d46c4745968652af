"""The bed-mesh baseline: the bicubic cardinal spline over a probed grid (Klipper's bicubic)."""

import numpy as np
import pytest

from palpate.systems.bed_mesh import BedMesh, cardinal_spline


def grid_contacts(f, lines=4, points=5, angle=0.0):
    u, v = np.meshgrid(np.arange(points), np.arange(lines))
    c, s = np.cos(angle), np.sin(angle)
    x = 0.1 + 0.01 * (c * u - s * v)
    y = -0.02 + 0.01 * (s * u + c * v)
    p = np.stack([x, y, f(u, v)], -1).reshape(-1, 3)
    L, I = np.meshgrid(np.arange(lines), np.arange(points), indexing="ij")
    return p, L.ravel(), I.ravel(), (u, v, x, y)


def test_nodes_are_interpolated_and_catmull_rom_reproduces_lines_inside():
    z = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    s = np.linspace(0, 4, 41)
    np.testing.assert_allclose(cardinal_spline(z, np.arange(5.0), 0.2), z, atol=1e-15)
    # tau = 0.5 (Catmull-Rom): tangent (z_{k+1} - z_{k-1}) / 2 = 1 is exact for a line on the
    # interior segments [1, 3]; the end segments see z_{-1} = z_0.
    inner = (s >= 1) & (s <= 3)
    np.testing.assert_allclose(cardinal_spline(z, s, 0.5)[inner], s[inner], atol=1e-12)
    # tau = 0.2: tangents 0.4 instead of 1, so mid-segment the curve lies off the chord by
    # h10(1/2) (0.4 - 1) + h11(1/2) (0.4 - 1) = 0.125 * (-0.6) - 0.125 * (-0.6) = 0 (symmetric),
    # and at t = 1/4 by (h10 + h11)(1/4) (0.4 - 1) = (9/64 - 3/64) (-0.6).
    assert cardinal_spline(z, np.array(1.5), 0.2) == pytest.approx(1.5, abs=1e-12)
    assert cardinal_spline(z, np.array(1.25), 0.2) == pytest.approx(1.25 - 0.6 * 6 / 64,
                                                                    abs=1e-12)


def test_tension_zero_has_flat_tangents_at_the_nodes():
    z = np.array([0.0, 1.0, 3.0, 2.0])
    h = 1e-6
    for k in (1.0, 2.0):
        d = (cardinal_spline(z, np.array(k + h), 0.0) - cardinal_spline(z, np.array(k - h), 0.0))
        assert abs(d / (2 * h)) < 1e-5


@pytest.mark.parametrize("angle", [0.0, 0.6])
def test_tensor_product_on_a_rotated_grid(angle):
    # z = u + 2 v is reproduced with tau = 0.5 inside the interior cells, on a rotated grid.
    f = lambda u, v: 0.001 * (u + 2.0 * v)           # noqa: E731
    p, L, I, (u, v, x, y) = grid_contacts(f, angle=angle)
    mesh = BedMesh(p, L, I, tension=0.5)
    np.testing.assert_allclose(mesh.height(x, y), f(u, v), atol=1e-12)
    uq, vq = np.meshgrid(np.linspace(1, 3, 7), np.linspace(1, 2, 5))
    c, s = np.cos(angle), np.sin(angle)
    xq, yq = 0.1 + 0.01 * (c * uq - s * vq), -0.02 + 0.01 * (s * uq + c * vq)
    np.testing.assert_allclose(mesh.height(xq, yq), f(uq, vq), atol=1e-12)
    assert np.isnan(mesh.height(np.array(0.0), np.array(0.5)))


def test_a_missing_probe_is_refused():
    p, L, I, _ = grid_contacts(lambda u, v: 0.0 * u)
    with pytest.raises(ValueError, match="missing"):
        BedMesh(p[:-1], L[:-1], I[:-1])
