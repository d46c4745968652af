"""``palpate simulate``: the whole thesis experiment in simulation, with its report.

    palpate simulate [--scenario FILE] [--surface NAME | --surface-mesh FILE] [--grid LxP]
                     [--place X,Y[,YAW] | --mesh-xyz X,Y,Z] [--mesh-rpy R,P,Y] [--mesh-scale S]
                     [--region X0,Y0,X1,Y1] [--safe-height M] [--out DIR] [--seed N]
                     [--meshcat] [--method M]

Runs the survey diagram (``palpate.diagrams.survey``) against the simulated station and writes,
all at once into DIR (nothing half-written on an error):

- ``contacts.csv``: ``line,index,x,y,z,nx,ny,nz`` (the format ``palpate estimate`` reads:
  the pad-face contact point and outward normal in W, metres) then ``t`` [s] and the simulation
  truth ``x_true,y_true,z_true`` (where the pad really touched: the contact patches' centroid)
  and ``nx_true,ny_true,nz_true`` (the surface's normal there) and ``normal_error_deg``;
- ``surface.obj`` (the estimate, metres, frame W), ``patches.json`` (the thesis's control nets);
- ``streams/``: the raw signals as CSV (see ``streams/README.md`` written beside them);
- ``report/``: ``metrics.json`` and the PNG figures like thesis figures 5.3-5.9;
- ``replay.html``: a self-contained Meshcat replay (arm, surface, contacts, normals, control
  points, patches), recorded on a free localhost port without serving anyone; ``--meshcat``
  also serves the live view (its URL is printed).

A mesh (OBJ, STL or PLY) with no placement is laid on the table by palpate.app.placement: on a
stable face (or as ``--mesh-rpy`` turns it, lowered onto the table), where the arm reaches most
of its top (or at ``--place X,Y[,YAW]``); the region, the safe height and the start pose follow
from it unless given, and what was chosen is printed as a scenario snippet. ``--mesh-xyz``
(its origin in W [m]) places it exactly instead (a mesh in base-frame metres stays where it is
with 0,0,0); ``--mesh-scale`` scales it (e.g. 0.001 for millimetres). Its bounding box in W is
printed, with warnings naming the probes that fall off it onto the table. Refused before
anything runs, with the fix: no probe on the object, the arm or mount meeting it on a planned
pose, a region off a named surface, a safe height under the object or out of reach. Negative
numbers may start an option's value (``--region -0.02,0.07,0.01,0.1``).

Every option and the scenario are checked before anything runs; an error names the option or
key and the fix. Exit status: 0 every probe recorded; 3 the survey is incomplete (misses or a
safety stop; every output that can be written is, metrics.json says what was not and why);
2 bad input. This module only parses; the run is palpate.app.simulate.
"""

from __future__ import annotations

import argparse

from palpate.cli_options import add_adaptive_options, add_follow_up_option

DEFAULT_OUT = "out/simulate"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="run a full simulated survey and write contacts, surface, streams, "
                         "report and a Meshcat replay",
        description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=None, help="scenario YAML (default: built-in defaults)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--surface", default=None,
                   help="named truth surface (palpate.models.surfaces), e.g. convex_peak")
    g.add_argument("--surface-mesh", default=None,
                   help="object mesh: OBJ, STL or PLY, placed by --mesh-xyz/--mesh-rpy/"
                        "--mesh-scale (default: as stored, in base-frame metres)")
    p.add_argument("--mesh-xyz", default=None,
                   help="X,Y,Z: the mesh origin in the base frame W [m] after scaling and "
                        "rotating (scenario surface.mesh_xyz; default 0,0,0)")
    p.add_argument("--mesh-rpy", default=None,
                   help="R,P,Y: the mesh orientation in W, fixed-axis roll, pitch, yaw [deg] "
                        "(scenario surface.mesh_rpy_deg)")
    p.add_argument("--mesh-scale", default=None,
                   help="S: uniform scale of the mesh to metres, e.g. 0.001 for millimetres "
                        "(scenario surface.mesh_scale)")
    p.add_argument("--place", default=None, metavar="X,Y[,YAW]",
                   help="lay the mesh on the table, its footprint centred at X,Y in W [m], "
                        "turned YAW [deg] about the vertical (default: where the arm reaches "
                        "most of its top)")
    p.add_argument("--safe-height", default=None, metavar="M",
                   help="travel height of the pad face above the table [m] (scenario "
                        "survey.safe_height_m; default: from the object's height)")
    p.add_argument("--grid", default=None, help="LINESxPOINTS, e.g. 5x5 (default: scenario's)")
    p.add_argument("--region", default=None,
                   help="X0,Y0,X1,Y1 probed region in the base frame [m] (default: scenario's)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output directory (default %(default)s)")
    p.add_argument("--seed", type=int, default=None, help="seed of every random source")
    p.add_argument("--meshcat", action="store_true",
                   help="also serve the live Meshcat view on localhost (its URL is printed)")
    p.add_argument("--method", default=None,
                   help="surface estimator (palpate estimate --method; default its default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--dry-run", action="store_true",
                   help="place the object and run every check before the survey, then stop "
                        "(exit 0 if the survey would start)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="sensor calibration YAML (palpate calibrate) applied to the IMU ports")
    add_adaptive_options(p)
    add_follow_up_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.app.simulate import run_simulate

    return run_simulate(args)
