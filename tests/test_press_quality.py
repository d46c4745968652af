"""Contact quality from the press (issue 32 item 2) and ``palpate estimate``'s use of a file's
quality (item 4). Frames W, metres."""

import json

import numpy as np

from palpate.cli import main
from palpate.systems.contact_quality import (PressEvidence, QualityConfig, classify_contacts,
                                             neighbour_drop, pad_tilts, press_evidence)

from tests.test_contact_quality import plane_grid


def _press(depth_mm):
    d = np.asarray(depth_mm, float) * 1e-3
    return PressEvidence(d, np.full(len(d), 5e3), np.zeros(len(d)))


def test_stiff_presses_are_ok_a_soft_one_bridged_and_one_beside_a_drop_edge():
    p, n, _, _ = plane_grid(3)
    depth = np.full(9, 0.55)
    depth[4] = 1.5                                   # the centre travelled 1.5 mm: soft
    q, why = classify_contacts(p, n, press=_press(depth))
    assert list(q) == ["ok"] * 4 + ["bridged"] + ["ok"] * 4 and "soft press" in why[4]
    p2 = p.copy()
    p2[5, 2] -= 0.01                                 # a neighbour 10 mm below the centre's face
    q, why = classify_contacts(p2, n, press=_press(depth))
    assert q[4] == "edge" and "drops away" in why[4]
    # The threshold is press_soft_ratio x the expected depth at the contact's tilt: just under
    # it ok, just over bridged.
    c = QualityConfig()
    tilt = np.degrees(np.abs(pad_tilts(p[4:5], n[4:5])).max())
    limit = 1e3 * c.press_soft_ratio * (c.press_depth_m + c.press_tilt_gain_m_per_deg2
                                        * tilt ** 2)
    depth[4] = 0.99 * limit
    assert classify_contacts(p, n, press=_press(depth))[0][4] == "ok"
    depth[4] = 1.01 * limit
    assert classify_contacts(p, n, press=_press(depth))[0][4] == "bridged"


def test_a_tilted_face_may_travel_farther_before_its_press_is_soft():
    p, n, _, _ = plane_grid(3)
    a = np.radians(17.0)                             # the default peak's flanks
    yaw = np.arctan2(p[4, 1], p[4, 0])
    n[4] = [np.sin(a) * np.cos(yaw), np.sin(a) * np.sin(yaw), np.cos(a)]
    depth = np.full(9, 0.55)
    depth[4] = 2.8          # soft for a flat face, expected at 17 deg (good contacts 2.6-4.4)
    q, _ = classify_contacts(p, n, press=_press(depth))
    assert q[4] == "ok"
    depth[4] = 6.0          # beyond 1.45 x 2.28 mm; its neighbours lie far under its face plane
    assert classify_contacts(p, n, press=_press(depth))[0][4] == "edge"


def test_press_evidence_reads_depth_stiffness_and_rocking_from_the_streams():
    t = np.arange(0.0, 3.0, 0.01)
    phase = np.where((t >= 1.0) & (t < 1.5), 7, 8).astype(float)   # 7: press, 8: dwell
    z = np.where(t < 1.0, 0.05, np.where(t < 1.5, 0.05 - 2e-3 * (t - 1.0), 0.049))
    pk = 101.0 + np.where(t < 1.0, 0.0, np.where(t < 1.5, 8.0 * (t - 1.0), 4.0))
    w = np.column_stack([0.02 * np.sin(40 * t), np.zeros_like(t), np.zeros_like(t)])
    e = press_evidence([(1.0, 2.5)], t_z=t, z_E=z, t_p=t, p_kPa=pk, t_phase=t, phase=phase,
                       press_code=7, t_w=t, w_S=w)
    # The press ends at the last press sample (t = 1.49): 0.98 mm travelled, 3.92 kPa risen.
    assert np.isclose(e.depth_m[0], 0.98e-3, atol=1e-6)
    assert np.isclose(e.stiffness_kPa_per_m[0], 4e3, rtol=1e-3)
    # A sine of amplitude 0.02 rad/s has RMS 0.02 / sqrt(2) about its mean.
    assert np.isclose(e.rocking_rad_s[0], 0.02 / np.sqrt(2), rtol=0.05)


def test_neighbour_drop_is_the_height_below_the_face_plane():
    p, n, _, _ = plane_grid(3)
    assert np.allclose(neighbour_drop(p, n, 0.04), 0.0, atol=1e-12)
    p[0, 2] -= 0.004
    assert np.isclose(neighbour_drop(p, n, 0.04).max(), 0.004)


def _write(path, p, n, quality=None):
    head = "line,index,x,y,z,nx,ny,nz" + (",quality" if quality is not None else "")
    rows = [f"{k // 5},{k % 5}," + ",".join(f"{v:.9g}" for v in (*p[k], *n[k]))
            + (f",{quality[k]}" if quality is not None else "") for k in range(len(p))]
    path.write_text(head + "\n" + "\n".join(rows) + "\n")


def test_estimate_uses_the_files_quality_and_assumes_only_what_it_shows(tmp_path, capsys):
    # Exact contacts of a steep cap: tilts beyond this pad's stop, yet points and normals true.
    R = 0.05
    xs = np.linspace(-0.03, 0.03, 5)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    Z = np.sqrt(R * R - X ** 2 - Y ** 2)
    p = np.column_stack([0.15 + X.ravel(), Y.ravel(), Z.ravel() - 0.02])
    n = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]) / R
    _write(tmp_path / "plain.csv", p, n)
    assert main(["estimate", str(tmp_path / "plain.csv"), "--method", "gp",
                 "--out", str(tmp_path / "plain")]) == 0
    s = json.loads((tmp_path / "plain" / "summary.json").read_text())
    assert s["quality"]["ok"] == 25 and "no quality column" in s["quality_assumed"]
    assert "no quality column" in capsys.readouterr().err
    q = ["ok"] * 25
    q[0], q[24] = "edge", "tainted"
    _write(tmp_path / "q.csv", p, n, q)
    assert main(["estimate", str(tmp_path / "q.csv"), "--method", "gp",
                 "--out", str(tmp_path / "q")]) == 0
    s = json.loads((tmp_path / "q" / "summary.json").read_text())
    assert s["quality"] == {"ok": 23, "edge": 1, "bridged": 0, "tainted": 1}
    assert s["quality_assumed"] is None
