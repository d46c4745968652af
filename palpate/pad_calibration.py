"""Pad calibration on a reference sphere, as a CMM qualifies its stylus on a reference ball.

Frames: W (``base_link``), metres. A survey of a sphere of known centre C and radius R (in
simulation the ``sphere_cap`` truth surface; on the arm a calibration ball placed at a measured
position) gives contacts (c_i, n_i): face centres and face normals. If the face rests on the
sphere, its plane is tangent at the touch point q_i = C + R n_i (the measured normal is the
sphere's normal there), so, per contact, with no truth beyond the sphere:

- face offset d_i = n_i . (c_i - C) - R: how far the recorded face plane lies outside the
  sphere along its normal (an indentation is negative; encoder, kinematics and pad-thickness
  errors add to it);
- touch-point offset e_i = (q'_i - c_i)_xy with q'_i = C + (R + d_i) n_i (the touch point
  carried out to the recorded face plane), fitted as e = -a n_xy: the tilt-spring arm a
  (palpate.systems.pad_model.tilt_offset_touch_points; k_t / F in the model).

:func:`fit_pad_on_sphere` returns their estimates with residuals in a :class:`PadCalibration`,
written and read as YAML (:func:`write_pad_calibration`, :func:`read_pad_calibration`);
:func:`apply_pad_calibration` moves recorded contacts to the calibrated touch points (along the
face plane by the arm, then along the normal by -d) before any estimator sees them.
"""

# No ``from __future__ import annotations``: yaml_dump_typed needs the dataclass's real types.
import dataclasses
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from palpate.errors import input_error
from palpate.fileio import read_user_text
from palpate.fileio import atomic_write_text
from palpate.systems.pad_model import tilt_offset_touch_points


@dataclasses.dataclass
class PadCalibration:
    """The pad's fitted measurement-model parameters (W, metres).

    Attributes:
        tilt_arm_m: a of the touch-point offset e = -a (n_x, n_y).
        face_offset_m: mean d of the recorded face planes outside the reference sphere.
        face_offset_std_m: the std of d over the contacts (what is left after the offset).
        offset_residual_m: RMS of e - (-a n_xy) over the contacts.
        contacts: number of contacts fitted.
        reference: "sphere x y z r" in metres, the reference the fit used.
    """

    tilt_arm_m: float = 0.0
    face_offset_m: float = 0.0
    face_offset_std_m: float = 0.0
    offset_residual_m: float = 0.0
    contacts: int = 0
    reference: str = ""


def fit_pad_on_sphere(p_W, n_W, centre_W, radius_m: float) -> PadCalibration:
    """Fit :class:`PadCalibration` to contacts p_W (N, 3), n_W (N, 3) on the sphere of centre
    ``centre_W`` (3,) and radius ``radius_m`` (W, metres). Raises InputError with fewer than 3
    contacts or contacts that are all untilted (the arm is then unobservable)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    C = np.asarray(centre_W, float).reshape(3)
    if len(p_W) < 3:
        raise input_error(f"{len(p_W)} contacts on the reference sphere", where="pad calibration",
                          fix="probe the sphere at 3 or more points (a 5x5 grid is typical)")
    d = np.einsum("nk,nk->n", n_W, p_W - C) - radius_m
    q = C + (radius_m + d[:, None]) * n_W          # the face plane's point on the ray C + t n
    e = q[:, :2] - p_W[:, :2]
    nxy = n_W[:, :2]
    den = float(np.sum(nxy * nxy))
    if den < len(p_W) * 1e-6:
        raise input_error("every contact's normal is vertical", where="pad calibration",
                          fix="probe the sphere away from its top so the pad tilts")
    a = -float(np.sum(e * nxy)) / den
    r = e + a * nxy
    return PadCalibration(tilt_arm_m=a, face_offset_m=float(np.mean(d)),
                          face_offset_std_m=float(np.std(d)),
                          offset_residual_m=float(np.sqrt(np.mean(np.sum(r * r, axis=1)))),
                          contacts=int(len(p_W)),
                          reference=f"sphere {C[0]:.6f} {C[1]:.6f} {C[2]:.6f} {radius_m:.6f}")


def apply_pad_calibration(p_W, n_W, cal: PadCalibration) -> np.ndarray:
    """Contact points moved to the calibrated touch points (W, metres), (N, 3): along the face
    plane by the tilt arm, then by -face_offset along the normal."""
    q = tilt_offset_touch_points(p_W, n_W, cal.tilt_arm_m)
    return q - cal.face_offset_m * np.asarray(n_W, float).reshape(-1, 3)


def write_pad_calibration(path, cal: PadCalibration) -> None:
    """Write ``cal`` as YAML (atomically)."""
    atomic_write_text(path, "# palpate pad calibration (frame W, metres)\n"
                      + yaml_dump_typed(cal))


def read_pad_calibration(path) -> PadCalibration:
    """Read a pad calibration YAML; InputError naming the file on a bad file."""
    path = Path(path)
    text = read_user_text(path, fix="pass a file written by palpate calibrate pad")
    try:
        cal = yaml_load_typed(schema=PadCalibration, data=text)
    except Exception as error:                        # yaml_load_typed's errors are RuntimeError
        raise input_error(f"not a pad calibration ({str(error).splitlines()[0]})",
                          where=str(path), fix="pass a file written by palpate calibrate pad"
                          ) from None
    if not all(np.isfinite([cal.tilt_arm_m, cal.face_offset_m])) or not (
            0.0 <= cal.tilt_arm_m < 0.05):
        raise input_error(f"tilt_arm_m is {cal.tilt_arm_m}, face_offset_m {cal.face_offset_m}",
                          where=str(path), fix="give a finite arm in [0, 0.05) m and offset")
    return cal


def sphere_of_surface(surface) -> tuple[np.ndarray, float]:
    """(centre_W, radius) of a ``sphere_cap`` truth surface (palpate.models.surfaces)."""
    if getattr(surface, "name", "") != "sphere_cap" or getattr(surface, "scale", 1.0) != 1.0:
        raise input_error(f"surface {getattr(surface, 'name', surface)!r} is not a sphere",
                          where="pad calibration",
                          fix="calibrate on the sphere_cap surface, scale 1")
    x0, y0, x1, y1 = surface.region
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    top = float(np.asarray(surface.height(cx, cy)))
    return np.array([cx, cy, top - surface.radius]), float(surface.radius)


def calibrate_pad_file(contacts, out, *, sphere: str | None = None,
                       surface: str | None = None) -> PadCalibration:
    """The library under ``palpate calibrate pad``: read the contacts CSV of a sphere survey,
    fit on the sphere ``sphere`` ("X,Y,Z,R", metres in W) or of the named truth ``surface``,
    write the YAML calibration to ``out`` atomically and return it."""
    from palpate.contacts_io import read_contacts

    if (sphere is None) == (surface is None):
        raise input_error("give exactly one reference", where="--sphere / --surface",
                          fix="pass --sphere X,Y,Z,R (a ball on the arm) or --surface sphere_cap")
    p, n, _, _, _ = read_contacts(contacts)
    if surface is not None:
        from palpate.models import surfaces

        centre, radius = sphere_of_surface(surfaces.get_surface(surface))
    else:
        try:
            x, y, z, radius = (float(v) for v in sphere.split(","))
        except ValueError:
            raise input_error(f"--sphere is {sphere!r}", where="--sphere",
                              fix="give X,Y,Z,R in metres, e.g. 0.15,0,-0.09,0.12") from None
        if not radius > 0:
            raise input_error(f"the radius is {radius}", where="--sphere",
                              fix="give a positive radius")
        centre = (x, y, z)
    cal = fit_pad_on_sphere(p, n, centre, radius)
    write_pad_calibration(out, cal)
    return cal
