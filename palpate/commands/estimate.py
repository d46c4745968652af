"""``palpate estimate CONTACTS.csv [--method NAME] [--out DIR]``: a surface from recorded contacts.

Reads a CSV with a header holding at least ``line,index,x,y,z,nx,ny,nz`` (other columns are
ignored): survey line and probe index, the contact position in W (the arm's base frame) in metres
and the outward unit surface normal in W. Writes, all at once (nothing half-written on error):

- ``DIR/surface.obj``: the estimated surface as a triangle mesh, metres, frame W;
- ``DIR/patches.json``: the thesis's 3x3 Bezier control nets of the survey (thesis 4.3), with the
  mid control point rule of ``--method`` (``highest`` when the method is the GP);
- ``DIR/summary.json``: method, counts, skipped patches, control point rules, region, heights,
  the conservative margin, and the GP's hyperparameters when it is used.
"""

from __future__ import annotations

import argparse

from palpate.systems.estimation_methods import DEFAULT_METHOD, METHODS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "estimate", help="estimate a surface from a contacts CSV (line,index,x,y,z,nx,ny,nz)",
        description=__doc__.splitlines()[0])
    p.add_argument("contacts", help="CSV file: line,index,x,y,z,nx,ny,nz (metres, frame W)")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=METHODS,
                   help=f"estimator (default {DEFAULT_METHOD}, the benchmark's best)")
    p.add_argument("--out", default="out/estimate", help="output directory (default %(default)s)")
    p.add_argument("--mesh-samples", type=int, default=9,
                   help="samples per patch side of the thesis mesh (default %(default)s)")
    p.add_argument("--pad-calibration", default=None, metavar="FILE",
                   help="pad model of `palpate calibrate pad`: move each contact to its touch "
                   "point before estimating")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.app.estimate import estimate_file
    from palpate.outputs import claim_output_dir

    claim_output_dir(args.out, command="palpate estimate",
                     inputs=[args.contacts, args.pad_calibration])
    summary = estimate_file(contacts=args.contacts, out=args.out, method=args.method,
                            mesh_samples=args.mesh_samples,
                            pad_calibration=args.pad_calibration)
    print(f"{args.method}: {summary['contacts']} contacts, {summary['patches']} patches, "
          f"{summary['mesh']['triangles']} triangles -> {args.out}/surface.obj, patches.json, "
          "summary.json")
    return 0
