"""``palpate simulate``'s options applied to the scenario and checked before anything runs
(an InputError names the option and the fix); negative numbers may start a value
(``--region -0.02,0.07,0.01,0.1``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from palpate.cli_options import apply_adaptive_options, apply_follow_up_option
from palpate.diagrams.scenario import load_scenario
from palpate.diagrams.scenario_check import validate
from palpate.errors import input_error
from palpate.models.surfaces import MESH_SUFFIXES, SURFACES
from palpate.systems.surface_estimator import METHODS
from palpate.systems.survey_plan import parse_grid, parse_region


def scenario_from_args(args: argparse.Namespace):
    """The scenario with the command-line options applied, checked (raises InputError)."""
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
    apply_follow_up_option(args, scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise input_error(f"{args.seed} is negative", where="--seed",
                              fix="give a seed >= 0")
        scenario.seed = int(args.seed)
    validate(scenario, where=args.scenario or "scenario")
    if args.method is not None:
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
