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

A mesh (OBJ, STL or PLY) with no placement is laid on the table by palpate.placement: on a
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
2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from palpate.adaptive_options import add_adaptive_options, apply_adaptive_options
from palpate.clock import process_wall_time_s
from palpate.errors import input_error

DEFAULT_OUT = "out/simulate"
EXIT_INCOMPLETE = 3
"""Exit status of a survey that ran but did not record every probe (outputs are written)."""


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
    p.set_defaults(func=run)


# ---- option handling ---------------------------------------------------------------------------
def scenario_from_args(args: argparse.Namespace):
    """The scenario with the command-line options applied, checked (raises InputError)."""
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.scenario_check import validate
    from palpate.models.surfaces import MESH_SUFFIXES, SURFACES
    from palpate.systems.survey_plan import parse_grid, parse_region

    scenario = load_scenario(args.scenario)
    if args.surface is not None:
        if args.surface not in SURFACES:
            raise input_error(f"no surface named {args.surface!r}", where="--surface",
                              fix="choose one of: " + ", ".join(sorted(SURFACES)))
        scenario.surface.name = args.surface
        scenario.surface.mesh = ""
    if args.surface_mesh is not None:
        mesh = Path(args.surface_mesh).expanduser()
        if not mesh.is_file():
            raise input_error(f"{str(mesh)!r} is not a file", where="--surface-mesh",
                              fix="give the path of a Wavefront OBJ surface mesh in metres")
        if mesh.suffix.lower() not in MESH_SUFFIXES:
            raise input_error(f"{mesh.name!r} is not an .obj, .stl or .ply file",
                              where="--surface-mesh", fix="convert the mesh to OBJ, STL or PLY")
        scenario.surface.mesh = str(mesh.resolve())
    if args.mesh_xyz is not None:
        scenario.surface.mesh_xyz = _numbers(args.mesh_xyz, 3, "--mesh-xyz", "X,Y,Z in metres")
    if args.mesh_rpy is not None:
        scenario.surface.mesh_rpy_deg = _numbers(args.mesh_rpy, 3, "--mesh-rpy",
                                                 "R,P,Y in degrees")
    if args.mesh_scale is not None:
        (s,) = _numbers(args.mesh_scale, 1, "--mesh-scale", "one number > 0, e.g. 0.001")
        if s <= 0:
            raise input_error(f"{args.mesh_scale!r} is not positive", where="--mesh-scale",
                              fix="give a scale > 0, e.g. 0.001 for a mesh in millimetres")
        scenario.surface.mesh_scale = s
    if (args.mesh_xyz or args.mesh_rpy or args.mesh_scale) and not scenario.surface.mesh:
        raise input_error("placement given without a mesh", where="--mesh-xyz/--mesh-rpy/"
                          "--mesh-scale", fix="give --surface-mesh FILE (or surface.mesh)")
    if getattr(args, "place", None) is not None:
        if not scenario.surface.mesh:
            raise input_error("--place given without a mesh", where="--place",
                              fix="give --surface-mesh FILE (or surface.mesh)")
        if args.mesh_xyz is not None:
            raise input_error("--place and --mesh-xyz both given", where="--place",
                              fix="give one: --place X,Y[,YAW] lays the object on the table "
                                  "there, --mesh-xyz X,Y,Z puts its origin exactly")
        values = _numbers(args.place, 3 if args.place.count(",") == 2 else 2, "--place",
                          "X,Y [m] or X,Y,YAW [m, m, deg], e.g. 0.15,0,90")
        args.place_values = tuple(values)
    if getattr(args, "safe_height", None) is not None:
        (h,) = _numbers(args.safe_height, 1, "--safe-height", "one height [m] > 0, e.g. 0.08")
        if h <= 0:
            raise input_error(f"{args.safe_height!r} is not above the table",
                              where="--safe-height", fix="give a height > 0 [m], e.g. 0.08")
        scenario.survey.safe_height_m = h
    if args.grid is not None:
        scenario.survey.lines, scenario.survey.points = parse_grid(args.grid)
    if args.region is not None:
        scenario.survey.region = list(parse_region(args.region))
    apply_adaptive_options(args, scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise input_error(f"{args.seed} is negative", where="--seed",
                              fix="give a seed >= 0")
        scenario.seed = int(args.seed)
    validate(scenario, where=args.scenario or "scenario")
    if args.method is not None:
        from palpate.systems.surface_estimator import METHODS

        if args.method not in METHODS:
            raise input_error(f"no method {args.method!r}", where="--method",
                              fix="choose one of: " + ", ".join(METHODS))
    return scenario


def _numbers(text: str, n: int, where: str, fix: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n or not all(np.isfinite(values)):
        raise input_error(f"{text!r} is not {n} number{'s' if n > 1 else ''}", where=where,
                          fix=f"give {fix}")
    return values


# ---- the run -------------------------------------------------------------------------------------
class ProgressBar:
    """A one-line text progress bar on stderr (probes done of total, simulated time)."""

    def __init__(self, enabled: bool = True, width: int = 30):
        self.enabled = bool(enabled) and sys.stderr.isatty()
        self.width = width
        self.t0 = time.perf_counter()
        self._last = ""

    def __call__(self, done: int, total: int, sim_t: float) -> None:
        if not self.enabled:
            return
        n = int(self.width * done / max(total, 1))
        wall = time.perf_counter() - self.t0
        line = (f"\r[{'#' * n}{'.' * (self.width - n)}] {done}/{total} probes  "
                f"sim {sim_t:6.1f} s  wall {wall:6.1f} s")
        if line != self._last:
            sys.stderr.write(line)
            sys.stderr.flush()
            self._last = line

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run(args: argparse.Namespace) -> int:
    from palpate.fileio import claim_output_dir
    from palpate.preflight import check_survey_size, prepare_simulation
    from palpate.replay import make_meshcat
    from palpate.survey_outputs import simulate_survey
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    scenario = scenario_from_args(args)
    # Before the survey: a run that cannot be saved is not started, and a directory another
    # command wrote (a deploy's recorded contacts above all) or one of the inputs is refused.
    claim_output_dir(args.out, command="palpate simulate",
                     inputs=[args.scenario, args.surface_mesh, getattr(args, "calibration", None)])
    calibration = None
    if getattr(args, "calibration", None):
        from palpate.calibration import load_calibration

        calibration = load_calibration(args.calibration)
    plan = prepare_simulation(
        scenario, place=getattr(args, "place_values", None), rpy_given=args.mesh_rpy is not None,
        region_given=args.region is not None,
        safe_given=getattr(args, "safe_height", None) is not None,
        where_region="--region" if args.region else "scenario survey.region",
        where_scenario=args.scenario or "scenario", log=lambda line: print(line, file=sys.stderr))
    method = args.method or DEFAULT_METHOD
    size = check_survey_size(scenario, method, where="--grid" if args.grid else
                             "scenario survey.lines/points")
    if size:
        print(f"palpate simulate: {size}", file=sys.stderr)
    if getattr(args, "dry_run", False):
        print(f"dry run: {len(plan)} probes over region "
              f"{', '.join(f'{v:.3f}' for v in scenario.survey.region)} at safe height "
              f"{scenario.survey.safe_height_m:.3f} m pass every check; not simulated",
              file=sys.stderr)
        return 0
    meshcat = make_meshcat(serve=args.meshcat)
    if args.meshcat:
        print(f"meshcat: {meshcat.web_url()}", file=sys.stderr)
    bar = ProgressBar(enabled=not args.no_progress)
    try:
        result, metrics = simulate_survey(scenario=scenario, out=args.out, method=method,
                                          meshcat=meshcat, progress=bar,
                                          calibration=calibration)
    finally:
        bar.close()
    ne = metrics["contacts"]["normal_error_deg"]
    a = scenario.survey.adaptive
    shape = (f"adaptive (budget {a.budget}, seeds {a.seed_grid[0]}x{a.seed_grid[1]})"
             if a.enabled else f"{scenario.survey.lines}x{scenario.survey.points}")
    print(f"survey {shape} of "
          f"{metrics['surface_name']}: {metrics['probes']['contacts']} contacts, "
          f"{metrics['probes']['misses']} misses; normal error median {_f(ne['median'])} deg, "
          f"max {_f(ne['max'])} deg; surface RMSE {_f(metrics['surface']['rmse_mm'])} mm; "
          f"max force {_f(metrics['max_contact_force_N'])} N; sim {result.sim_time_s:.1f} s in "
          f"{process_wall_time_s():.1f} s wall for the command ({result.wall_time_s:.1f} s "
          f"simulating: {metrics['real_time_factor']:.2f}x real time) "
          f"-> {args.out}/ (report/metrics.json, report/*.png, replay.html)")
    if args.meshcat and sys.stdin.isatty():
        input(f"meshcat: the survey stays at {meshcat.web_url()}; press Enter to quit ")
    for miss in metrics["probes"]["miss_list"]:
        pairs = f" [{'; '.join(miss['geometry_pairs'])}]" if miss["geometry_pairs"] else ""
        print(f"miss (line {miss['line']}, index {miss['index']}): {miss['reason']}{pairs}",
              file=sys.stderr)
    for name, why in metrics.get("not_written", {}).items():
        print(f"not written: {name}: {why}", file=sys.stderr)
    if result.status.phase == "STOPPED":
        pairs = metrics.get("stop_geometry_pairs") or []
        print(f"safety stop: {result.status.stop_reason}"
              + (f" [{'; '.join(pairs)}]" if pairs else ""), file=sys.stderr)
    if not metrics["complete"]:
        print(f"survey incomplete: {metrics['probes']['contacts']} of "
              f"{metrics['probes']['planned']} probes recorded (exit status "
              f"{EXIT_INCOMPLETE})", file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


def _f(v) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.2f}"


