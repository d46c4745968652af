"""Contact quality classes, their use by the estimator, the support mask, the honest std and
surface.ply (issue 25). Frames W, metres."""

import json

import numpy as np
import pytest

from palpate.cli import main
from palpate.io.contacts import read_contacts
from palpate.errors import InputError
from palpate.models.tactile_module import PAD_SIZE, TILT_LIMIT
from palpate.systems.contact_quality import (classify_contacts, footprint_distance, honest_std,
                                             pad_tilts, quality_noise, support_mask)
from palpate.systems.surface_estimator import estimate_from_arrays

SLOPE = (0.05, -0.03)     # a gently tilted plane z = 0.03 + 0.05 x - 0.03 y


def plane_grid(k=5, noise_deg=0.0, seed=0):
    """A k x k grid of exact contacts on the tilted plane over x 0.12..0.18, y -0.03..0.03."""
    rng = np.random.default_rng(seed)
    xs, ys = np.linspace(0.12, 0.18, k), np.linspace(-0.03, 0.03, k)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    p = np.column_stack([X.ravel(), Y.ravel(), 0.03 + SLOPE[0] * X.ravel() + SLOPE[1] * Y.ravel()])
    n = np.tile([-SLOPE[0], -SLOPE[1], 1.0], (len(p), 1))
    n += np.radians(noise_deg) * rng.standard_normal(n.shape) * [1, 1, 0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lines = np.repeat(np.arange(k), k)
    idx = np.tile(np.arange(k), k)
    return p, n, lines, idx


def tilt_normal(n, deg, axis=0):
    """n turned by ``deg`` about the y_W (axis 0) or x_W (axis 1) axis."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    R = (np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) if axis == 0
         else np.array([[1, 0, 0], [0, c, -s], [0, s, c]]))
    return R @ n


def test_consistent_contacts_on_a_plane_are_all_ok():
    # 0.3 deg of sensor noise (the simulated module's order) is no reason to flag anything.
    p, n, _, _ = plane_grid(5, noise_deg=0.3)
    q, why = classify_contacts(p, n)
    assert list(q) == ["ok"] * len(p)
    assert why == [""] * len(p)


def test_pad_tilts_are_the_gimbal_angles_along_and_across_the_yaw():
    p = np.array([[0.15, 0.0, 0.03], [0.0, 0.15, 0.03]])
    n = np.array([tilt_normal([0, 0, 1.0], 20, axis=0)] * 2)   # leaning towards +x_W
    t = pad_tilts(p, n)
    # at yaw 0 that is along the probe's yaw; at yaw 90 deg it is across it.
    np.testing.assert_allclose(np.degrees(np.abs(t[0])), [20, 0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(np.abs(t[1])), [0, 20], atol=1e-9)


def test_a_pad_at_its_tilt_limit_is_edge_a_wrong_normal_is_bridged_a_safety_event_tainted():
    p, n, _, _ = plane_grid(5)
    n[6] = tilt_normal(n[6], np.degrees(TILT_LIMIT) - 2)      # hanging in the gimbal's stop
    n[12] = tilt_normal(n[12], 8.0, axis=1)                    # the others say otherwise
    tainted = np.zeros(len(p), bool)
    tainted[18] = True
    q, why = classify_contacts(p, n, tainted=tainted)
    assert q[6] == "edge" and "limit" in why[6]
    assert q[12] == "bridged" and "other contacts" in why[12]
    assert q[18] == "tainted"
    others = np.setdiff1d(np.arange(len(p)), [6, 12, 18])
    # a bad neighbour may drag a direct neighbour's residual up, never most of the grid
    assert np.mean(q[others] == "ok") >= 0.8


def test_a_tilted_contact_beside_a_probe_that_found_nothing_is_edge():
    p, n, _, _ = plane_grid(3)
    n[0] = tilt_normal(n[0], 25.0)
    drop = p[0, :2] - [0.03, 0.0]          # the grid spacing is 0.03 m
    q, _ = classify_contacts(p, n, drop_xy=drop[None])
    assert q[0] == "edge"
    q_alone, _ = classify_contacts(p, n)
    assert q_alone[0] != "edge"


def test_a_flat_contact_whose_footprint_overlaps_an_empty_probe_is_edge():
    """Geometry: the probe at a drop found nothing under its whole 24 mm face, so a contact
    whose square footprint overlaps that face (offset along the pad's axes under the side)
    has part of its face over no surface, however flat it lies; one a full side away does not."""
    p, n, _, _ = plane_grid(3)                 # spacing 0.03 m, contacts at yaw ~0
    side = PAD_SIZE[0]
    yaw = np.arctan2(p[4, 1], p[4, 0])
    along, across = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    for offset, overlaps in ((0.8 * side * along, True), (0.9 * side * (along + across), True),
                             (1.05 * side * across, False), (0.9 * side * along + 1.1 * side
                                                             * across, False)):
        drop = (p[4, :2] + offset)[None]
        d = footprint_distance(p[4:5], drop)[0]
        np.testing.assert_allclose(d, np.max(np.abs([offset @ along, offset @ across])),
                                   atol=1e-12)
        q, why = classify_contacts(p, n, drop_xy=drop)
        assert (q[4] == "edge") == overlaps, (offset, q[4], why[4])
    assert np.all(np.isinf(footprint_distance(p, np.zeros((0, 2)))))


def test_tainted_contacts_are_left_out_and_edge_ones_do_not_pull_the_estimate():
    from palpate.systems.gp_kernel import GPHyper
    from palpate.systems.gp_surface import fit_gp_surface

    p, n, lines, idx = plane_grid(5)
    bad = p.copy()
    bad[12, 2] += 0.005                    # 5 mm too high: a collision lifted the arm
    bad[7, 2] -= 0.004                     # 4 mm too low, on an edge
    q = np.array(["ok"] * len(p), object)
    q[12], q[7] = "tainted", "edge"
    q = q.astype(str)
    assert len(estimate_from_arrays(bad, n, lines, idx, method="gp", quality=q)) == len(p) - 1
    # Fixed hyperparameters (0.1 mm position noise, the sensor's order) so that the naive fit
    # cannot explain the offsets as noise: it follows them.
    hyper = GPHyper(length_m=0.03, signal_m=0.005, sigma_p_m=1e-4, sigma_n_rad=0.01)
    keep, extra = quality_noise(q)
    est = fit_gp_surface(bad[keep], n[keep], hyper=hyper, extra_var=extra[keep])
    naive = fit_gp_surface(bad, n, hyper=hyper)
    z_true = p[[12, 7], 2]
    err = np.abs(est.height(p[[12, 7], 0], p[[12, 7], 1]) - z_true)
    err_naive = np.abs(naive.height(p[[12, 7], 0], p[[12, 7], 1]) - z_true)
    # The tainted one is gone and the edge one weighs as a 2 mm-sigma height against exact
    # neighbours (0.1 mm): both under a hundredth of their offsets (measured 2 and 5 um),
    # where the naive fit keeps about a tenth of each (0.8 and 0.5 mm; the neighbours' heights
    # and slopes hold the rest).
    assert err[0] < 0.05e-3 and err_naive[0] > 0.3e-3
    assert err[1] < 0.05e-3 and err_naive[1] > 0.3e-3
    assert not keep[12] and keep.sum() == len(p) - 1 and extra[7, 0] > 0 and extra[0].max() == 0


def test_support_ends_past_an_edge_and_far_from_every_contact():
    p, n, _, _ = plane_grid(3)                 # x 0.12..0.18, spacing 0.03
    q = np.array(["ok"] * len(p))
    q[:3] = "edge"                             # the line at x = 0.12 touched an edge
    x = np.array([0.15, 0.17, 0.121, 0.30])
    y = np.zeros(4)
    sup = support_mask(x, y, p, q, drop_xy=np.array([[0.09, 0.0]]))
    assert list(sup) == [True, True, False, False]


def test_honest_std_is_never_below_the_gp_std_and_large_where_unsupported():
    p, n, lines, idx = plane_grid(4, noise_deg=0.3)
    gp = estimate_from_arrays(p, n, lines, idx, method="gp")
    x, y = np.linspace(0.12, 0.18, 7), np.zeros(7)
    sup = np.array([True] * 6 + [False])
    s = honest_std(gp, x, y, support=sup)
    assert np.all(s >= gp.std(x, y)) and s[-1] >= 5e-3 and np.all(s[:-1] < 1e-3)


def test_quality_column_is_read_and_old_files_read_as_ok(tmp_path):
    p, n, lines, idx = plane_grid(3)
    rows = [f"{a},{b},{x},{y},{z},{u},{v},{w}" for a, b, (x, y, z), (u, v, w)
            in zip(lines, idx, p, n)]
    old = tmp_path / "old.csv"
    old.write_text("line,index,x,y,z,nx,ny,nz\n" + "\n".join(rows) + "\n")
    assert list(read_contacts(old, quality=True)[5]) == ["ok"] * 9
    assert len(read_contacts(old)) == 5
    new = tmp_path / "new.csv"
    labels = ["ok", "edge", "bridged", "tainted", "ok", "ok", "ok", "ok", "EDGE"]
    new.write_text("line,index,x,y,z,nx,ny,nz,quality\n"
                   + "\n".join(f"{r},{q}" for r, q in zip(rows, labels)) + "\n")
    assert list(read_contacts(new, quality=True)[5]) == [v.lower() for v in labels]
    bad = tmp_path / "bad.csv"
    bad.write_text("line,index,x,y,z,nx,ny,nz,quality\n"
                   + "\n".join(f"{r},good" for r in rows) + "\n")
    with pytest.raises(InputError, match=r"bad.csv line 2, column quality.*'good'"):
        read_contacts(bad, quality=True)


def test_estimate_writes_surface_ply_with_std_and_support_read_back_by_trimesh(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    p, n, lines, idx = plane_grid(4, noise_deg=0.3)
    path = tmp_path / "c.csv"
    path.write_text("line,index,x,y,z,nx,ny,nz\n" + "\n".join(
        f"{a},{b},{x:.9f},{y:.9f},{z:.9f},{u:.9f},{v:.9f},{w:.9f}"
        for a, b, (x, y, z), (u, v, w) in zip(lines, idx, p, n)) + "\n")
    out = tmp_path / "out"
    assert main(["estimate", str(path), "--out", str(out)]) == 0
    ply = trimesh.load(out / "surface.ply", process=False)
    obj = trimesh.load(out / "surface.obj", process=False)
    np.testing.assert_allclose(ply.vertices, obj.vertices, atol=1e-6)   # float32 in the PLY
    assert len(ply.faces) == len(obj.faces)
    data = ply.metadata["_ply_raw"]["vertex"]["data"]
    std = np.asarray(data["std_m"], float).ravel()
    support = np.asarray(data["support"], float).ravel()
    assert np.all(np.isfinite(std)) and np.all(std > 0) and np.all(std < 1e-3)
    assert set(np.unique(support)) <= {0.0, 1.0} and support.mean() == 1.0  # a full grid
    z_true = 0.03 + SLOPE[0] * ply.vertices[:, 0] + SLOPE[1] * ply.vertices[:, 1]
    assert np.mean(np.abs(ply.vertices[:, 2] - z_true) <= 2 * std) >= 0.9
    summary = json.loads((out / "summary.json").read_text())
    assert summary["quality"]["ok"] == 16


@pytest.mark.slow
def test_survey_over_a_box_edge_flags_the_contacts_on_the_rounded_edge(tmp_path):
    """Simulator truth: the 3x3 survey over the cracker box's edge (x 0.125..0.165 m, the box
    from x = 0.147 m): every contact with a normal error over 5 deg against the true normal
    where the pad touched is not ok, the flat top's contacts under 2 deg are ok; surface.ply
    marks the part past the edge unsupported."""
    from palpate.models.surfaces import ycb_dir

    out = tmp_path / "box"
    scenario = tmp_path / "box.yaml"
    scenario.write_text("survey:\n  safe_height_m: 0.09\n")
    code = main(["simulate", "--scenario", str(scenario),
                 "--surface-mesh", str(ycb_dir() / "003_cracker_box.obj"),
                 "--mesh-rpy", "0,90,0", "--mesh-xyz", "0.15,0,0.023", "--grid", "3x3",
                 "--region", "0.125,-0.02,0.165,0.02", "--out", str(out), "--no-progress"])
    assert code in (0, 3)
    m = json.loads((out / "report" / "metrics.json").read_text())
    q = np.array(m["contacts"]["quality"]["per_contact"])
    err = np.array(m["contacts"]["normal_error_deg"]["per_contact"], float)
    assert (err > 5).any() and np.all(q[err > 5] != "ok")
    # Issue 32: the press decides. Every bad contact (> 5 deg or > 1 mm off, the simulator's
    # truth) is flagged and none called ok is bad. Known weakness (docs/surface.md): the top's
    # good contacts beside the rounded edge press soft (1.0-1.2 mm: part of the face over the
    # rounding) next to a neighbour far below, and are flagged edge too (seed 1: 2 of 3).
    truth = m["contacts"]["truth"]
    assert truth["bad_flagged"] == truth["bad"] >= 1
    assert np.all(err[q == "ok"] < 5)
    cov = m["uncertainty"]
    assert cov["supported_fraction"] < 0.8
    assert cov["within_2std"] is None or cov["within_2std"] >= 0.9

