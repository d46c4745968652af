"""``palpate calibrate pad CONTACTS.csv (--sphere X,Y,Z,R | --surface sphere_cap) [--out FILE]``.

Fits the pad's measurement model (docs/surface.md, "The pad measurement model") on a survey of
a reference sphere: in simulation ``palpate simulate --surface sphere_cap`` and ``--surface
sphere_cap`` here; on the arm a calibration ball whose centre and radius in the base frame W
(metres) are given with ``--sphere``. Writes the YAML calibration (tilt arm, face offset and
their residuals) that ``palpate estimate --pad-calibration FILE`` applies. Other calibrations
can be added as further subcommands of ``calibrate``.
"""

from __future__ import annotations

import argparse

from palpate.pad_calibration import calibrate_pad_file


def register(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="calibrate a part of the station",
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", metavar="WHAT")
    sub.required = True
    pad = sub.add_parser("pad", help="fit the pad model on a survey of a reference sphere")
    pad.add_argument("contacts", help="contacts CSV of the sphere survey (line,index,x,y,z,"
                     "nx,ny,nz; metres, frame W)")
    ref = pad.add_mutually_exclusive_group(required=True)
    ref.add_argument("--sphere", help="X,Y,Z,R: the ball's centre and radius in W [m]")
    ref.add_argument("--surface", help="a named sphere truth surface (sphere_cap)")
    pad.add_argument("--out", default="out/pad_calibration.yaml",
                     help="calibration file (default %(default)s)")
    pad.set_defaults(func=run_pad)


def run_pad(args: argparse.Namespace) -> int:
    cal = calibrate_pad_file(args.contacts, args.out, sphere=args.sphere, surface=args.surface)
    print(f"pad calibration from {cal.contacts} contacts on {cal.reference}: tilt arm "
          f"{1e3 * cal.tilt_arm_m:.2f} mm (residual {1e3 * cal.offset_residual_m:.2f} mm), face "
          f"offset {1e3 * cal.face_offset_m:+.3f} mm (std {1e3 * cal.face_offset_std_m:.3f} mm) "
          f"-> {args.out}")
    return 0
