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
from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

from palpate.checks import require_in_range
from palpate.errors import input_error
from palpate.fileio import atomic_write_text, read_user_text
from palpate.io.contacts import read_contacts
from palpate.models import surfaces
from palpate.outputs import check_output_file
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


#: The pad's measured scatter on a true sphere (docs/surface.md, "Pad calibration": 5x5
#: sphere_cap surveys): the face offsets' std 0.10 mm, the touch-point residual 1.3-1.5 mm.
SPHERE_FACE_OFFSET_STD_M = 0.10e-3
SPHERE_RESIDUAL_M = 1.5e-3
#: A survey whose contacts scatter more than this many times the pad's own scatter about the
#: reference sphere is not a survey of that sphere (another object, a wrong centre or radius).
SPHERE_FIT_FACTOR = 10.0
#: The tilt arm's physical range [m]: 0 (a rigid pad) up to the pad's half-width-scale 5 cm.
MAX_TILT_ARM_M = 0.05
#: The largest face offset a pad calibration may apply [m]: the polyurethane layer is a few mm
#: thick, so a recorded face plane 1 cm off the surface is a wrong file, not a pad.
MAX_FACE_OFFSET_M = 0.01
#: A reference ball's radius [m] (a 10 mm ball to a 2 m sphere) and how far its centre may lie
#: from the arm's base (the arm reaches 0.38 m; a ball's centre below the table is fine).
SPHERE_RADIUS_RANGE_M = (0.005, 2.0)
MAX_SPHERE_CENTRE_M = 3.0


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


def check_sphere_fit(cal: PadCalibration, *, where: str = "pad calibration") -> None:
    """Refuse a fit whose contacts do not lie on the reference sphere: the face offsets or the
    touch-point residual scatter more than SPHERE_FIT_FACTOR times the pad's own scatter on a
    true sphere, or the fitted arm or offset is outside the pad's physical range."""
    std_max = SPHERE_FIT_FACTOR * SPHERE_FACE_OFFSET_STD_M
    res_max = SPHERE_FIT_FACTOR * SPHERE_RESIDUAL_M / 3.0      # 5 mm
    fix = ("survey the reference sphere itself (simulation: palpate simulate --surface "
           "sphere_cap), and give its true centre and radius")
    if not cal.face_offset_std_m <= std_max:
        raise input_error(f"the contacts do not lie on the {cal.reference}: their face offsets "
                          f"scatter by {cal.face_offset_std_m * 1e3:.2f} mm (std; on a true "
                          f"sphere the pad scatters by {SPHERE_FACE_OFFSET_STD_M * 1e3:.2f} mm, "
                          f"refused above {std_max * 1e3:.1f} mm)", where=where, fix=fix)
    if not cal.offset_residual_m <= res_max:
        raise input_error(f"the contacts do not lie on the {cal.reference}: the touch points "
                          f"miss the tilt model by {cal.offset_residual_m * 1e3:.1f} mm (RMS; on "
                          f"a true sphere {SPHERE_RESIDUAL_M * 1e3:.1f} mm, refused above "
                          f"{res_max * 1e3:.0f} mm)", where=where, fix=fix)
    if not 0.0 <= cal.tilt_arm_m < MAX_TILT_ARM_M:
        raise input_error(f"the fitted tilt arm is {cal.tilt_arm_m * 1e3:.1f} mm, outside the "
                          f"pad's [0, {MAX_TILT_ARM_M * 1e3:.0f}) mm", where=where, fix=fix)
    if not abs(cal.face_offset_m) <= MAX_FACE_OFFSET_M:
        raise input_error(f"the fitted face offset is {cal.face_offset_m * 1e3:.1f} mm, beyond "
                          f"+-{MAX_FACE_OFFSET_M * 1e3:.0f} mm (the pad is a few mm thick)",
                          where=where, fix=fix)


def parse_sphere(text: str, *, where: str = "--sphere") -> tuple[np.ndarray, float]:
    """``"X,Y,Z,R"`` (metres, frame W) as (centre_W, radius); InputError naming the number."""
    fix = "give X,Y,Z,R in metres, e.g. 0.15,0,-0.09,0.12"
    parts = str(text).split(",")
    if len(parts) != 4:
        raise input_error(f"--sphere is {text!r}, not 4 numbers", where=where, fix=fix)
    centre = [require_in_range(v.strip(), -MAX_SPHERE_CENTRE_M, MAX_SPHERE_CENTRE_M,
                               field=f"the centre's {axis}", where=where, unit="m",
                               why="a reference ball sits within the arm's 0.38 m reach")
              for v, axis in zip(parts[:3], "xyz")]
    lo, hi = SPHERE_RADIUS_RANGE_M
    radius = require_in_range(parts[3].strip(), lo, hi, field="the radius", where=where,
                              unit="m", why="a reference ball or sphere")
    return np.array(centre), radius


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

    fix = "pass a file written by palpate calibrate pad"
    try:
        raw = yaml_load(data=text) if text.strip() else None
        if not isinstance(raw, dict):
            raise ValueError("it is not a mapping of keys")
        cal = yaml_load_typed(schema=PadCalibration, data=text)
    except Exception as error:                        # yaml_load_typed's errors are RuntimeError
        raise input_error(f"not a pad calibration ({str(error).splitlines()[0]})",
                          where=str(path), fix=fix) from None
    for key in ("tilt_arm_m", "face_offset_m"):       # what apply_pad_calibration uses
        if key not in raw:
            raise input_error(f"the key {key} is missing", where=str(path),
                              fix=f"{fix} (it writes tilt_arm_m and face_offset_m)")
    require_in_range(cal.tilt_arm_m, 0.0, MAX_TILT_ARM_M, field="tilt_arm_m", where=str(path),
                     unit="m", why="the pad's tilt-spring arm", fix=fix)
    require_in_range(cal.face_offset_m, -MAX_FACE_OFFSET_M, MAX_FACE_OFFSET_M,
                     field="face_offset_m", where=str(path), unit="m",
                     why="the pad is a few mm thick: a larger offset moves the surface by it",
                     fix=fix)
    for key in ("face_offset_std_m", "offset_residual_m"):
        require_in_range(getattr(cal, key), 0.0, None, field=key, where=str(path), unit="m",
                         fix=fix)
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
    if (sphere is None) == (surface is None):
        raise input_error("give exactly one reference", where="--sphere / --surface",
                          fix="pass --sphere X,Y,Z,R (a ball on the arm) or --surface sphere_cap")
    p, n, _, _, _ = read_contacts(contacts)
    if surface is not None:
        centre, radius = sphere_of_surface(surfaces.get_surface(surface))
    else:
        centre, radius = parse_sphere(sphere)
    cal = fit_pad_on_sphere(p, n, centre, radius)
    check_sphere_fit(cal, where=f"{contacts} on --{'surface' if surface else 'sphere'}")
    write_pad_calibration(out, cal)
    return cal


def calibrate_pad_from_options(contacts, out=None, *, sphere: str | None = None,
                               surface: str | None = None) -> tuple[PadCalibration, str]:
    """The library under ``palpate calibrate pad``: the options checked (a contacts file, a
    reference, an output that is not the input), then :func:`calibrate_pad_file`; returns (the
    calibration, the file written: ``out`` or out/pad_calibration.yaml)."""
    if contacts is None:
        raise input_error("no contacts file", where="palpate calibrate pad",
                          fix="give the contacts CSV of a sphere survey: palpate calibrate pad "
                              "out/simulate/contacts.csv --surface sphere_cap")
    if sphere is None and surface is None:
        raise input_error("no reference sphere", where="palpate calibrate pad",
                          fix="give --sphere X,Y,Z,R (metres, frame W) or --surface sphere_cap")
    out = out or "out/pad_calibration.yaml"
    check_output_file(out, inputs=[contacts], suffix=".yaml")  # never over its input
    return calibrate_pad_file(contacts, out, sphere=sphere, surface=surface), out
