"""Pad calibration on a reference sphere and its use by ``palpate estimate``."""

import numpy as np
import pytest

from palpate.cli import main
from palpate.errors import InputError
from palpate.models import surfaces
from palpate.app.pad_calibration import (PadCalibration, apply_pad_calibration, fit_pad_on_sphere,
                                     read_pad_calibration, sphere_of_surface,
                                     write_pad_calibration)

C, R = np.array([0.15, 0.0, -0.09]), 0.12


def sphere_contacts(arm, offset, lines=5, points=5):
    """Faces tangent to the sphere at touch points q, their centres moved a n_xy downhill along
    the face plane (the inverse of the model) and `offset` outward along the normal."""
    X, Y = np.meshgrid(np.linspace(0.125, 0.175, points), np.linspace(-0.025, 0.025, lines))
    q = np.stack([X.ravel(), Y.ravel()], -1)
    z = C[2] + np.sqrt(R ** 2 - ((q - C[:2]) ** 2).sum(1))
    n = np.column_stack([q - C[:2], z - C[2]]) / R
    g = -n[:, :2] / n[:, 2:3]
    e = arm * n[:, :2]                                       # c = q + a n_xy (downhill)
    c = np.column_stack([q + e, z + (g * e).sum(1)]) + offset * n
    L, I = np.meshgrid(np.arange(lines), np.arange(points), indexing="ij")
    return c, n, np.column_stack([q, z]), L.ravel(), I.ravel()


def test_fit_recovers_the_arm_and_offset_and_apply_inverts_it():
    c, n, q, _, _ = sphere_contacts(0.006, 2e-4)
    cal = fit_pad_on_sphere(c, n, C, R)
    # The model's c lies on the tangent plane, not the sphere: the fit of d sees the sphere's
    # sag under the 0.6 mm x tan offsets (R - sqrt(R^2 - e^2) < 1e-8 m here).
    assert cal.tilt_arm_m == pytest.approx(0.006, rel=1e-3)
    assert cal.face_offset_m == pytest.approx(2e-4, abs=1e-7)
    assert cal.offset_residual_m < 1e-5 and cal.contacts == 25
    np.testing.assert_allclose(apply_pad_calibration(c, n, cal), q, atol=2e-6)


def test_calibration_file_round_trip_and_bad_files(tmp_path):
    cal = PadCalibration(0.006, 1e-4, 2e-5, 3e-4, 25, "sphere 0.15 0 -0.09 0.12")
    path = tmp_path / "pad.yaml"
    write_pad_calibration(path, cal)
    assert read_pad_calibration(path) == cal
    (tmp_path / "bad.yaml").write_text("tilt_arm_m: -1.0\n")
    with pytest.raises(InputError, match="tilt_arm_m"):
        read_pad_calibration(tmp_path / "bad.yaml")
    (tmp_path / "junk.yaml").write_text("colour: blue\n")
    with pytest.raises(InputError, match="not a pad calibration"):
        read_pad_calibration(tmp_path / "junk.yaml")


def test_sphere_of_the_sphere_cap_surface():
    s = surfaces.get_surface("sphere_cap")
    centre, radius = sphere_of_surface(s)
    x0, y0, x1, y1 = s.region
    X, Y = np.meshgrid(np.linspace(x0, x1, 5), np.linspace(y0, y1, 5))
    Z = s.height(X, Y)
    np.testing.assert_allclose(np.sqrt((X - centre[0]) ** 2 + (Y - centre[1]) ** 2
                                       + (Z - centre[2]) ** 2), radius, atol=1e-9)
    with pytest.raises(InputError, match="not a sphere"):
        sphere_of_surface(surfaces.get_surface("convex_peak"))


def test_calibrate_pad_and_estimate_with_it(tmp_path, capsys):
    c, n, q, L, I = sphere_contacts(0.006, 2e-4)
    csv = tmp_path / "sphere.csv"
    csv.write_text("line,index,x,y,z,nx,ny,nz\n" + "".join(
        f"{a},{b},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f},{m[0]:.9f},{m[1]:.9f},{m[2]:.9f}\n"
        for a, b, p, m in zip(L, I, c, n)))
    out = tmp_path / "pad.yaml"
    sphere = ",".join(f"{v:g}" for v in (*C, R))
    assert main(["calibrate", "pad", str(csv), "--sphere", sphere, "--out", str(out)]) == 0
    assert "tilt arm 6.00 mm" in capsys.readouterr().out
    assert main(["estimate", str(csv), "--out", str(tmp_path / "est"),
                 "--pad-calibration", str(out)]) == 0
    import json
    summary = json.loads((tmp_path / "est" / "summary.json").read_text())
    assert summary["pad_calibration"]["tilt_arm_m"] == pytest.approx(0.006, rel=1e-3)
    assert main(["calibrate", "pad", str(csv), "--sphere", "1,2,3"]) != 0
