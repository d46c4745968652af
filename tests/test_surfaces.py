"""Ground-truth surfaces: closed forms, normals, watertight meshes, registry errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.models import surfaces as S

ANALYTIC = S.ANALYTIC_SURFACES


def _edges_and_volume(vertices, triangles):
    """Directed-edge counts and the signed volume of a triangle mesh."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    volume = float(np.sum(np.einsum("ij,ij->i", v0, np.cross(v1, v2))) / 6.0)
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return directed, volume


def assert_closed_outward(vertices, triangles):
    """Every edge used once in each direction (closed, consistently oriented), volume > 0."""
    directed, volume = _edges_and_volume(vertices, triangles)
    keys = directed[:, 0] * (len(vertices) + 1) + directed[:, 1]
    assert np.unique(keys).size == keys.size, "a directed edge is used twice (flipped triangle)"
    reverse = directed[:, 1] * (len(vertices) + 1) + directed[:, 0]
    assert np.all(np.isin(reverse, keys)), "an edge has no opposite half-edge (a hole)"
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    assert areas.min() > 1e-12, "a degenerate triangle"
    assert volume > 0
    return volume


# ---- closed forms -----------------------------------------------------------------------------


def test_closed_forms_at_known_points():
    peak = S.get_surface("convex_peak")
    assert peak.height(0.15, 0.0) == pytest.approx(0.025 + 0.015, abs=1e-15)
    # One width (sigma = 20 mm) out along x: A exp(-1/2), slope -A/sigma exp(-1/2).
    assert peak.height(0.17, 0.0) == pytest.approx(0.025 + 0.015 * math.exp(-0.5), abs=1e-15)
    zx, zy = peak.gradient(0.17, 0.0)
    assert zx == pytest.approx(-0.015 / 0.02 * math.exp(-0.5), rel=1e-12)
    assert zy == pytest.approx(0.0, abs=1e-15)
    dip = S.get_surface("concave_dip")
    assert dip.height(0.15, 0.0) == pytest.approx(0.025, abs=1e-15)
    cyl = S.get_surface("cylinder")
    # Crest: base + R - sqrt(R^2 - a^2) with R = 50 mm, a = 25 mm.
    assert cyl.height(0.15, 0.02) == pytest.approx(0.025 + 0.05 - math.sqrt(0.05**2 - 0.025**2))
    assert cyl.height(0.125, -0.03) == pytest.approx(0.025, abs=1e-15)
    n = cyl.normal(0.125, 0.0)  # 30 deg off vertical, leaning toward -x
    assert np.degrees(np.arccos(n[2])) == pytest.approx(30.0, abs=1e-9)
    assert n[0] < 0 and n[1] == pytest.approx(0.0)
    cap = S.get_surface("sphere_cap")
    # The normal of a sphere points away from its centre: (p - c) / R.
    p = cap.point(0.17, 0.01)
    c = np.array([0.15, 0.0, cap.height(0.15, 0.0) - 0.12])
    np.testing.assert_allclose(cap.normal(0.17, 0.01), (p - c) / 0.12, atol=1e-12)
    plane = S.get_surface("tilted_plane", slope_deg=20, azimuth_deg=90)
    n = plane.normal(0.14, 0.03)
    np.testing.assert_allclose(n, [0, -math.sin(math.radians(20)), math.cos(math.radians(20))],
                               atol=1e-12)
    assert plane.height(0.13, -0.04) == pytest.approx(0.025, abs=1e-15)
    waves = S.get_surface("waves")
    assert waves.height(0.15, 0.0) == pytest.approx(0.031)
    assert waves.height(0.16, 0.0) == pytest.approx(0.028)  # a quarter period: mean height
    ramp = S.get_surface("curved_ramp")
    assert ramp.height(0.11, 0.0) == pytest.approx(0.025)
    assert ramp.height(0.19, 0.04) == pytest.approx(0.025 + 0.015 + 0.004)
    flat = S.get_surface("flat", base=0.03)
    np.testing.assert_allclose(flat.normal([0.12, 0.18], [0.0, 0.02]), [[0, 0, 1], [0, 0, 1]])


def test_peanut_is_the_blended_sphere_surface():
    pea = S.get_surface("peanut")
    X, Y = pea.grid(15, 31)
    P = pea.point(X, Y)
    zc = pea.parameters()["centres_z"]
    c1 = np.array([0.15, -0.03, zc])
    c2 = np.array([0.15, 0.03, zc])
    d1 = np.linalg.norm(P - c1, axis=-1) - 0.045
    d2 = np.linalg.norm(P - c2, axis=-1) - 0.045
    h = np.clip(0.5 + 0.5 * (d2 - d1) / 0.02, 0, 1)
    F = d2 * (1 - h) + d1 * h - 0.02 * h * (1 - h)
    assert np.max(np.abs(F)) < 1e-11  # every point lies on the implicit surface F = 0
    # Far from the waist the blend is inactive, so the surface is the sphere itself.
    p = pea.point(0.15, -0.04)
    assert np.linalg.norm(p - c1) == pytest.approx(0.045, abs=1e-12)
    assert pea.height_range()[0] == pytest.approx(0.025, abs=1e-6)
    # The waist is a saddle: lower than the crests.
    assert pea.height(0.15, 0.0) < pea.height(0.15, -0.03) - 0.003


@pytest.mark.parametrize("name", ANALYTIC)
def test_gradient_matches_finite_differences_and_normal_formula(name):
    surface = S.get_surface(name)
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = surface.region
    x = rng.uniform(x0, x1, 200)
    y = rng.uniform(y0, y1, 200)
    h = 1e-6
    fx = (surface.height(x + h, y) - surface.height(x - h, y)) / (2 * h)
    fy = (surface.height(x, y + h) - surface.height(x, y - h)) / (2 * h)
    zx, zy = surface.gradient(x, y)
    # Central differences: truncation ~ z''' h^2 (< 1e-7 here), rounding ~ 1e-16 / h = 1e-10.
    np.testing.assert_allclose(zx, fx, atol=2e-7)
    np.testing.assert_allclose(zy, fy, atol=2e-7)
    n = surface.normal(x, y)
    expected = np.stack([-fx, -fy, np.ones_like(fx)], -1)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    np.testing.assert_allclose(n, expected, atol=3e-7)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-14)
    assert np.all(n[:, 2] > 0)  # outward = upward for a top surface


@pytest.mark.parametrize("name", ANALYTIC)
def test_default_sizes_fit_the_pad(name):
    """Workspace-sized defaults: base 20-30 mm, relief at most 25 mm, slopes at most ~30 deg."""
    surface = S.get_surface(name)
    lo, hi = surface.height_range()
    assert 0.020 <= lo <= 0.030
    assert hi - lo <= 0.025
    assert surface.max_slope_deg() <= 30.2
    x0, y0, x1, y1 = surface.region
    assert 0.053 <= x0 and x1 <= 0.238  # the pad's reach at y = 0 facing straight down


@pytest.mark.parametrize("name", ANALYTIC + S.YCB_SURFACES)
def test_default_regions_are_reachable_with_the_pad_facing_down(name):
    """The pad face centre F reaches every edge of the default region, at the surface and on an
    approach 20 mm above its highest point (docs/arm.md), with x_E straight down."""
    arm_ik = pytest.importorskip("palpate.systems.arm_ik")
    surface = S.get_surface(name)
    x0, y0, x1, y1 = surface.region
    t = np.linspace(0.0, 1.0, 5)
    edge_x = np.concatenate([x0 + (x1 - x0) * t, x0 + (x1 - x0) * t, np.full(5, x0),
                             np.full(5, x1)])
    edge_y = np.concatenate([np.full(5, y0), np.full(5, y1), y0 + (y1 - y0) * t,
                             y0 + (y1 - y0) * t])
    z_top = surface.height_range(41)[1]
    for x, y, z in zip(edge_x, edge_y, surface.height(edge_x, edge_y)):
        for height in (z, z_top + 0.02):
            candidates = arm_ik.ik_candidates((x, y, height), p_ET=arm_ik.P_EF,
                                              pitch=arm_ik.PITCH_DOWN)
            assert any(c.valid for c in candidates), (x, y, height)


def test_vectorised_shapes():
    surface = S.get_surface("many_bumps")
    X, Y = surface.grid(7, 5)
    assert surface.height(X, Y).shape == (5, 7)
    assert surface.normal(X, Y).shape == (5, 7, 3)
    assert surface.normal(0.15, 0.0).shape == (3,)
    assert surface.height(np.array([0.12, 0.13]), 0.0).shape == (2,)
    p, n = surface.probe_grid(3, 4, margin=0.005)
    assert p.shape == n.shape == (3, 4, 3)
    assert p[0, 0, 0] == pytest.approx(surface.region[0] + 0.005)
    assert p[-1, 0, 1] == pytest.approx(surface.region[3] - 0.005)


def test_placement_overrides():
    base = S.get_surface("convex_peak")
    moved = S.get_surface("convex_peak", centre=(0.17, 0.02), base=0.03, scale=0.5,
                          size=(0.06, 0.04))
    assert moved.region == pytest.approx((0.14, 0.0, 0.2, 0.04))
    assert moved.height(0.17, 0.02) == pytest.approx(0.03 + 0.5 * 0.015)
    # Features scale with the size: one width out is 0.5 * half size in each axis.
    assert moved.height(0.185, 0.02) == pytest.approx(moved.height(0.17, 0.03))
    zx, _ = moved.gradient(0.185, 0.02)
    assert zx == pytest.approx(-0.5 * 0.015 / 0.015 * math.exp(-0.5))
    assert base.height(0.15, 0.0) == pytest.approx(0.04)  # defaults untouched
    cyl = S.get_surface("cylinder", axis="x")
    assert cyl.size == pytest.approx((0.08, 0.05))
    assert cyl.gradient(0.17, 0.0)[0] == pytest.approx(0.0)
    assert cyl.gradient(0.15, 0.02)[1] < 0


# ---- meshes -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ANALYTIC)
def test_mesh_is_closed_outward_and_on_the_surface(name):
    surface = S.get_surface(name)
    vertices, triangles = surface.mesh(24)
    volume = assert_closed_outward(vertices, triangles)
    top = vertices[:25 * 25]
    np.testing.assert_allclose(top[:, 2], surface.height(top[:, 0], top[:, 1]), atol=1e-15)
    assert np.min(vertices[:, 2]) == pytest.approx(surface.bottom)
    # The signed volume equals the integral of (z - bottom) over the region (trapezoid rule on a
    # finer grid: both converge as h^2; the mesh's own error is its chord sag).
    X, Y = surface.grid(401, 401)
    Z = surface.height(X, Y) - surface.bottom
    integral = np.trapezoid(np.trapezoid(Z, X[0], axis=1), Y[:, 0])
    assert volume == pytest.approx(integral, rel=2e-3)
    # Top triangles face up, so the surface can be probed from above.
    t = triangles[: 2 * 24 * 24]
    n = np.cross(vertices[t[:, 1]] - vertices[t[:, 0]], vertices[t[:, 2]] - vertices[t[:, 0]])
    assert np.all(n[:, 2] > 0)


def test_mesh_resolution_pair_and_errors():
    surface = S.get_surface("waves")
    vertices, triangles = surface.mesh((10, 4))
    assert len(vertices) == 11 * 5 + 2 * (10 + 4) + 1
    assert len(triangles) == 2 * 40 + 2 * 2 * (10 + 4) + 2 * (10 + 4)
    with pytest.raises(InputError, match="resolution"):
        surface.mesh(0)
    with pytest.raises(InputError, match="bottom"):
        S.get_surface("flat", base=0.0).mesh(4)
    assert_closed_outward(*S.get_surface("flat", base=0.0, bottom=-0.01).mesh(4))


def test_write_obj_round_trip(tmp_path):
    surface = S.get_surface("sphere_cap")
    path = surface.write_obj(tmp_path / "cap.obj", resolution=8)
    vertices, triangles = surface.mesh(8)
    lines = path.read_text().splitlines()
    v = np.array([[float(t) for t in ln.split()[1:]] for ln in lines if ln.startswith("v ")])
    f = np.array([[int(t) - 1 for t in ln.split()[1:]] for ln in lines if ln.startswith("f ")])
    np.testing.assert_allclose(v, vertices, atol=1e-9)
    np.testing.assert_array_equal(f, triangles)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_drake_hydroelastic_contact_with_the_mesh(tmp_path):
    """A compliant box resting on the rigid mesh: the contact lies on the surface, normal +-n_W."""
    pytest.importorskip("pydrake")
    from pydrake.geometry import (AddCompliantHydroelasticProperties,
                                  AddRigidHydroelasticProperties, Box, Mesh, ProximityProperties)
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    surface = S.get_surface("tilted_plane", slope_deg=10)
    path = surface.write_obj(tmp_path / "plane.obj", resolution=10)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.002)
    plant.set_contact_model(ContactModel.kHydroelastic)
    rigid = ProximityProperties()
    AddRigidHydroelasticProperties(0.002, rigid)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), Mesh(str(path)),
                                    "surface", rigid)
    pad = plant.AddRigidBody("pad", SpatialInertia.SolidBoxWithMass(0.01, 0.02, 0.02, 0.01))
    soft = ProximityProperties()
    AddCompliantHydroelasticProperties(0.005, 1e5, soft)
    plant.RegisterCollisionGeometry(pad, RigidTransform(), Box(0.02, 0.02, 0.01), "pad", soft)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    z = surface.height(0.15, 0.0) + 0.004  # box half height 5 mm: 1 mm penetration
    plant.SetFreeBodyPose(plant_context, pad, RigidTransform([0.15, 0.0, z]))
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    surfaces = query.ComputeContactSurfaces(
        plant.get_contact_surface_representation())
    assert len(surfaces) == 1
    mesh = surfaces[0].tri_mesh_W() if surfaces[0].is_triangle() else surfaces[0].poly_mesh_W()
    centroid = np.asarray(mesh.centroid())
    n = np.asarray(mesh.face_normal(0))
    n_true = surface.normal(0.15, 0.0)
    assert abs(abs(float(n @ n_true)) - 1.0) < 1e-9  # the face normal is the plane's normal
    # The contact patch lies on the plane (the rigid mesh's surface) under the box.
    assert centroid[2] == pytest.approx(float(surface.height(centroid[0], centroid[1])),
                                        abs=1e-6)


# ---- registry ---------------------------------------------------------------------------------


def test_registry_and_errors():
    assert set(S.THESIS_SURFACES) <= set(S.SURFACES)
    assert {"cylinder", "sphere_cap", "peanut", "flat"} <= set(S.SURFACES)
    with pytest.raises(InputError) as info:
        S.get_surface("teapot")
    message = str(info.value)
    assert "teapot" in message and all(name in message for name in S.SURFACES)
    with pytest.raises(InputError, match="'radius'"):
        S.get_surface("convex_peak", radius=0.1)
    with pytest.raises(InputError, match="centre"):
        S.get_surface("convex_peak", centre=(0.1,))
    with pytest.raises(InputError, match="size"):
        S.get_surface("flat", size=(0.08, -0.01))
    with pytest.raises(InputError, match="scale"):
        S.get_surface("waves", scale=0)
    with pytest.raises(InputError, match="radius"):
        S.get_surface("cylinder", radius=0.02)
    with pytest.raises(InputError, match="outline"):
        S.get_surface("peanut", size=(0.08, 0.08))
    with pytest.raises(InputError, match="axis"):
        S.get_surface("cylinder", axis="z")
    # YAML hands lists, not tuples.
    assert S.get_surface("flat", centre=[0.1, 0.0]).centre == pytest.approx((0.1, 0.0))
    params = S.get_surface("peanut").parameters()
    assert params["name"] == "peanut" and params["radius"] == 0.045


# ---- mesh surfaces ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ycb():
    return {name: S.get_surface(name) for name in S.YCB_SURFACES}


def _brute_force_top(vertices, triangles, x, y):
    """Highest hit of vertical rays at (x, y) against every triangle (no acceleration)."""
    p0, p1, p2 = (vertices[triangles[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    n = np.cross(e1, e2)
    ok = np.abs(n[:, 2]) > 1e-12 * np.linalg.norm(n, axis=1)
    out = np.full(len(x), np.nan)
    for i, (qx, qy) in enumerate(zip(x, y)):
        dx, dy = qx - p0[ok, 0], qy - p0[ok, 1]
        l1 = (dx * e2[ok, 1] - dy * e2[ok, 0]) / det[ok]
        l2 = (e1[ok, 0] * dy - e1[ok, 1] * dx) / det[ok]
        inside = (l1 >= -1e-12) & (l2 >= -1e-12) & (l1 + l2 <= 1 + 1e-12)
        if np.any(inside):
            z = p0[ok, 2] + l1 * e1[ok, 2] + l2 * e2[ok, 2]
            out[i] = np.max(z[inside])
    return out


@pytest.mark.parametrize("name", S.YCB_SURFACES)
def test_ycb_ray_hits_lie_on_the_hit_triangles(ycb, name):
    surface = ycb[name]
    vertices, triangles = surface.placed_mesh()
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = surface.region
    x = rng.uniform(x0, x1, 500)
    y = rng.uniform(y0, y1, 500)
    z, tri = surface.cast(x, y)
    assert np.all(tri >= 0) and np.all(np.isfinite(z))
    p = np.stack([x, y, z], 1)
    a, b, c = (vertices[triangles[tri, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.max(np.abs(np.einsum("ij,ij->i", p - a, n))) < 1e-12  # on the triangle's plane
    # Barycentric coordinates of the hit point: inside the triangle.
    m = np.stack([b - a, c - a, n], axis=2)
    lam = np.linalg.solve(m, (p - a)[..., None])[..., 0]
    assert lam[:, :2].min() > -1e-9 and (lam[:, 0] + lam[:, 1]).max() < 1 + 1e-9
    # The normal is the hit face's, turned up, and consistent with the gradient.
    normal = surface.normal(x, y)
    np.testing.assert_allclose(normal, n * np.sign(n[:, 2:3]), atol=1e-12)
    zx, zy = surface.gradient(x, y)
    np.testing.assert_allclose(normal, S.normal_from_gradient(zx, zy), atol=1e-15)


@pytest.mark.parametrize("name", S.YCB_SURFACES)
def test_ycb_height_field_agrees_with_brute_force(ycb, name):
    surface = ycb[name]
    vertices, triangles = surface.placed_mesh()
    rng = np.random.default_rng(11)
    bx0, by0, _, bx1, by1, _ = surface.bounds
    # Points over the whole footprint and beyond it (misses must be NaN too).
    x = rng.uniform(bx0 - 0.005, bx1 + 0.005, 120)
    y = rng.uniform(by0 - 0.005, by1 + 0.005, 120)
    expected = _brute_force_top(vertices, triangles, x, y)
    got = surface.height(x, y)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    ok = ~np.isnan(expected)
    assert ok.sum() > 60
    np.testing.assert_allclose(got[ok], expected[ok], atol=1e-12)


@pytest.mark.parametrize("name", S.YCB_SURFACES)
def test_ycb_windows_are_probe_able(ycb, name):
    surface = ycb[name]
    x0, y0, x1, y1 = surface.region
    sx, sy = surface.size
    assert sx >= 0.02 and sy >= 0.07  # wide enough for a 3 x 3 survey, long for 9 x 14
    assert 0.053 <= x0 and x1 <= 0.238
    X, Y = surface.grid(41, 41)
    Z = surface.height(X, Y)
    assert np.all(np.isfinite(Z))
    # The object rests on the table and its top is a few centimetres up.
    assert surface.bounds[2] == pytest.approx(0.0, abs=1e-12)
    assert 0.05 < np.min(Z) and np.max(Z) < 0.075
    # Pad-sized normals stay within the slope limit; face normals are noisier but unit, upward.
    pad = surface.pad_normal(X, Y)
    assert np.degrees(np.arccos(pad[..., 2])).max() <= 31.0
    assert np.all(surface.normal(X, Y)[..., 2] > 0)
    assert_closed_outward(*surface.mesh(30))


def test_ycb_placement_moves_object_and_window(ycb):
    can = ycb["ycb_soup_can"]
    assert can.object_centre == S.YCB_CENTRE
    moved = S.get_surface("ycb_soup_can", centre=(S.YCB_CENTRE[0] + 0.01, 0.01))
    np.testing.assert_allclose(np.array(moved.region) - can.region, [0.01, 0.01] * 2,
                               atol=1e-12)
    X, Y = can.grid(9, 9, margin=0.001)
    np.testing.assert_allclose(moved.height(X + 0.01, Y + 0.01), can.height(X, Y), atol=1e-12)
    # Lying on its side: the can's crest runs along y at about its radius times two.
    cx, cy = S.YCB_CENTRE
    assert can.height(cx, cy) == pytest.approx(0.0677, abs=0.001)
    assert abs(can.pad_normal(cx, cy)[0]) < 0.05


def test_mesh_surface_reproduces_an_analytic_solid(tmp_path):
    """An analytic surface's own OBJ, read back as a MeshSurface, gives back its truth."""
    plane = S.get_surface("tilted_plane", slope_deg=12, azimuth_deg=30)
    path = plane.write_obj(tmp_path / "plane.obj", resolution=16)
    mesh = S.get_surface("mesh", path=str(path))
    X, Y = plane.grid(23, 23, margin=1e-4)
    np.testing.assert_allclose(mesh.height(X, Y), plane.height(X, Y), atol=1e-9)
    np.testing.assert_allclose(mesh.normal(X, Y), plane.normal(X, Y), atol=1e-9)
    Xi, Yi = plane.grid(23, 23, margin=2e-3)
    np.testing.assert_allclose(mesh.pad_normal(Xi, Yi, radius=1e-3), plane.normal(Xi, Yi),
                               atol=1e-9)
    assert np.all(np.isnan(mesh.pad_normal(X[0], Y[0], radius=1e-3)))  # half off the object
    # The automatic window: the whole top but the smoothing border and margin.
    wx0, wy0, wx1, wy1 = mesh.region
    rx0, ry0, rx1, ry1 = plane.region
    border = mesh.smoothing + mesh.margin + 2 * mesh.spacing
    assert rx0 < wx0 <= rx0 + border and rx1 - border <= wx1 < rx1
    assert ry0 < wy0 <= ry0 + border and ry1 - border <= wy1 < ry1
    # A peak's vertices lie on the peak; between them the chord sag stays below h^2 k / 8.
    peak = S.get_surface("convex_peak")
    path = peak.write_obj(tmp_path / "peak.obj", resolution=80)
    again = S.get_surface("mesh", path=str(path))
    X, Y = peak.grid(81, 81)
    np.testing.assert_allclose(again.height(X, Y), peak.height(X, Y), atol=1e-9)
    curvature = 0.015 / 0.02**2  # |z''| at the top of the Gaussian
    Xm, Ym = X[:-1, :-1] + 0.0005, Y[:-1, :-1] + 0.0005
    sag = np.max(np.abs(again.height(Xm, Ym) - peak.height(Xm, Ym)))
    assert sag < curvature * 0.001**2 / 8 * 2.5


def test_mesh_surface_pose_and_scale(tmp_path):
    box = S.get_surface("flat", base=0.02, size=(0.04, 0.02), centre=(0.0, 0.0))
    v, t = box.mesh(4)
    path = S.write_obj(tmp_path / "box_mm.obj", v * 1000.0, t)  # a file in millimetres
    lying = S.get_surface("mesh", path=str(path), scale=0.001, rpy_deg=(0, 0, 90),
                          centre=(0.15, 0.02), window=(0.145, 0.01, 0.155, 0.03))
    assert lying.bounds == pytest.approx((0.14, 0.0, 0.0, 0.16, 0.04, 0.02), abs=1e-9)
    assert lying.height(0.15, 0.02) == pytest.approx(0.02, abs=1e-12)
    np.testing.assert_allclose(lying.normal(0.15, 0.03), [0, 0, 1], atol=1e-12)
    upside = S.get_surface("mesh", path=str(path), scale=0.001, rpy_deg=(180, 0, 0))
    np.testing.assert_allclose(upside.normal(0.15, 0.0), [0, 0, 1], atol=1e-12)
    R = S.rotation_rpy((10, 20, 30))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(S.rotation_rpy((0, 0, 90)) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_obj_reader_errors_and_forms(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        S.read_obj(tmp_path / "missing.obj")
    with pytest.raises(InputError, match="cannot read"):
        S.get_surface("mesh", path=str(tmp_path / "missing.obj"))
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 zero\n")
    with pytest.raises(InputError, match="line 2"):
        S.read_obj(bad)
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n")
    with pytest.raises(InputError, match="line 4.*'4'"):
        S.read_obj(bad)
    bad.write_text("v 0 0 0\n# only a comment\n")
    with pytest.raises(InputError, match="no faces"):
        S.read_obj(bad)
    good = tmp_path / "quad.obj"
    good.write_text("o q\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\n"
                    "f 1//1 2//1 3//1 4//1\nf -4 -3 -2\n")
    v, t = S.read_obj(good)
    assert v.shape == (4, 3)
    np.testing.assert_array_equal(t, [[0, 1, 2], [0, 2, 3], [0, 1, 2]])


def test_mesh_window_errors(tmp_path):
    steep = S.get_surface("tilted_plane", slope_deg=45, size=(0.04, 0.04))
    path = steep.write_obj(tmp_path / "steep.obj", resolution=4)
    with pytest.raises(InputError, match="no part"):
        S.get_surface("mesh", path=str(path))
    assert S.get_surface("mesh", path=str(path), max_slope_deg=50).size[0] > 0.02
    cx = S.YCB_CENTRE[0]  # the can lies across x = cx, radius 34 mm
    with pytest.raises(InputError, match="misses the object"):
        S.get_surface("ycb_soup_can", window=(cx - 0.05, -0.01, cx - 0.03, 0.01))
    with pytest.raises(InputError, match="slopes"):
        S.get_surface("ycb_soup_can", window=(cx - 0.029, -0.01, cx - 0.015, 0.01))
    with pytest.raises(InputError, match="rpy_deg"):
        S.get_surface("mesh", path=str(path), rpy_deg=(0, 90))
    with pytest.raises(InputError, match="missing key 'path'"):
        S.get_surface("mesh")
    with pytest.raises(InputError, match="'pose'"):
        S.get_surface("ycb_soup_can", pose=(0, 0, 0))


def test_ycb_attribution_is_bundled(repo_root):
    folder = repo_root / "data" / "ycb"
    readme = (folder / "README.md").read_text()
    assert "CC" in readme or "Creative Commons" in readme
    assert "Calli" in readme
    assert (folder / "LICENSE.txt").read_text().startswith("Attribution 4.0 International")
    for preset in S.YCB_PRESETS.values():
        assert (folder / preset.file).is_file() and preset.file in readme


def test_mesh_extend_and_from_file(tmp_path):
    ramp = S.get_surface("curved_ramp")
    vertices, triangles = ramp.mesh(20, extend=0.01)
    assert_closed_outward(vertices, triangles)
    x0, y0, x1, y1 = ramp.region
    assert vertices[:, 0].min() == pytest.approx(x0 - 0.01)
    assert vertices[:, 1].max() == pytest.approx(y1 + 0.01)
    top = vertices[: 21 * 21]
    np.testing.assert_allclose(top[:, 2], ramp.height(top[:, 0], top[:, 1]), atol=1e-15)
    with pytest.raises(InputError, match="extend"):
        ramp.mesh(4, extend=-0.01)
    with pytest.raises(InputError, match="no height"):
        S.get_surface("ycb_soup_can").mesh(10, extend=0.05)
    # from_file: the origin goes to xyz exactly (never moved); how far it sinks is reported.
    flat = S.get_surface("flat", base=0.02, centre=(0.0, 0.0), size=(0.04, 0.04))
    path = flat.write_obj(tmp_path / "block.obj", resolution=2)
    sunk = S.MeshSurface.from_file(path, xyz=(0.14, 0.01, -0.05))
    np.testing.assert_allclose(sunk.p_WO, [0.14, 0.01, -0.05], atol=1e-15)
    assert sunk.height(0.14, 0.01) == pytest.approx(-0.03)
    assert sunk.below_bottom_m == pytest.approx(0.05)
    assert S.MeshSurface.from_file(path).height(0.0, 0.0) == pytest.approx(0.02)  # stays put
    lifted = S.MeshSurface.from_file(path, xyz=(0.14, 0.01, 0.01))
    assert lifted.height(0.14, 0.01) == pytest.approx(0.03)
    assert lifted.centre == pytest.approx((0.14, 0.01), abs=lifted.spacing)  # window on a grid
    with pytest.raises(InputError, match="xyz"):
        S.MeshSurface.from_file(path, xyz=(0.1, 0.0))
    assert "centre" in S.accepted_keys("ycb_soup_can")
    assert "base" not in S.accepted_keys("ycb_soup_can")
    assert {"centre", "size", "base", "scale", "bottom", "radius", "axis"} <= set(
        S.accepted_keys("cylinder"))


@pytest.mark.parametrize("which", ["window", "placed"])
def test_drake_hydroelastic_contact_with_the_scanned_can(tmp_path, which):
    """The can's window solid and the whole placed (open) scan both work as rigid hydroelastic
    meshes; a pad pressed onto the crest gets the pad-fitted normal within 1 deg."""
    pytest.importorskip("pydrake")
    from pydrake.geometry import (AddCompliantHydroelasticProperties,
                                  AddRigidHydroelasticProperties, Box, Mesh, ProximityProperties)
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    can = S.get_surface("ycb_soup_can")
    path = tmp_path / f"can_{which}.obj"
    can.write_obj(path, resolution=(12, 40)) if which == "window" else can.write_placed_obj(path)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.002)
    plant.set_contact_model(ContactModel.kHydroelastic)
    rigid = ProximityProperties()
    AddRigidHydroelasticProperties(0.002, rigid)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), Mesh(str(path)),
                                    "can", rigid)
    pad = plant.AddRigidBody("pad", SpatialInertia.SolidBoxWithMass(0.01, 0.024, 0.024, 0.008))
    soft = ProximityProperties()
    AddCompliantHydroelasticProperties(0.004, 2e5, soft)
    plant.RegisterCollisionGeometry(pad, RigidTransform(), Box(0.024, 0.024, 0.008), "pad", soft)
    plant.Finalize()
    context = builder.Build().CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    x, y = can.centre
    plant.SetFreeBodyPose(plant_context, pad,
                          RigidTransform([x, y, float(can.height(x, y)) + 0.004 - 0.0005]))
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    found = query.ComputeContactSurfaces(plant.get_contact_surface_representation())
    assert len(found) == 1
    mesh = found[0].tri_mesh_W() if found[0].is_triangle() else found[0].poly_mesh_W()
    areas = np.array([mesh.area(i) for i in range(mesh.num_faces())])
    normals = np.array([mesh.face_normal(i) for i in range(mesh.num_faces())])
    n = (areas[:, None] * normals).sum(axis=0)
    n /= np.linalg.norm(n)
    angle = np.degrees(np.arccos(abs(float(n @ can.pad_normal(x, y, radius=0.012)))))
    assert angle < 1.0


def test_pad_normal_and_probe_grid_with_pad_normals(ycb):
    # A symmetric least-squares plane fit recovers the slope of a quadratic exactly; on a sphere
    # of radius 120 mm over +-3 mm the third-order terms leave well under 0.05 deg.
    cap = S.get_surface("sphere_cap")
    X, Y = cap.grid(21, 21)
    cos = np.sum(cap.pad_normal(X, Y) * cap.normal(X, Y), axis=-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05
    ramp = S.get_surface("curved_ramp")
    p, n = ramp.probe_grid(3, 4, pad_radius=0.002)
    np.testing.assert_allclose(n, ramp.pad_normal(p[..., 0], p[..., 1], radius=0.002))
    # On every YCB window, pad normals are defined up to its edges (margin 0).
    for name, surface in ycb.items():
        p, n = surface.probe_grid(9, 14, pad_radius=S.PAD_FIT_RADIUS)
        assert np.all(np.isfinite(n)), name
        np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
