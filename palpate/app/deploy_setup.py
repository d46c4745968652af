"""``palpate deploy``'s configuration, checked before any device is touched: the scenario (the
options or, resuming, the directory's own ``scenario.yaml``), the output directory and the
plan, every probe reachable with the pad facing down (frame W, metres).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from palpate.app.arm_clearance import BoxTop, TableOnly
from palpate.app.preflight import _why, check_survey_plan, reach_advice
from palpate.cli_options import apply_adaptive_options, apply_follow_up_option
from palpate.diagrams.scenario import load_scenario
from palpate.diagrams.survey import ArmProbeKinematics, controller_config
from palpate.errors import UnreachableError, input_error
from palpate.fileio import resolved
from palpate.systems.survey_plan import parse_grid, parse_region


def load_configuration(args: argparse.Namespace):
    """(scenario, output directory, resuming) from the options."""
    if args.resume:
        out = Path(args.resume)
        given = getattr(args, "out", None)
        if given is not None and resolved(given) != resolved(out):
            raise input_error(f"--out {given} differs from --resume {out}", where="--out",
                              fix=f"drop --out: a resumed survey is written into {out}, the "
                                  "directory it resumes")
        saved = out / "scenario.yaml"
        if not saved.is_file():
            raise input_error(f"{saved} does not exist", where="--resume",
                              fix="give the directory of an earlier `palpate deploy --out DIR`")
        for option in ("scenario", "grid", "region", "adaptive", "budget", "tolerance",
                       "seed_grid", "follow_up"):
            value = getattr(args, option, None)
            if value or (option == "follow_up" and value is not None):
                flag = "--" + option.replace("_", "-")
                raise input_error(f"{flag} cannot change a survey being resumed",
                                  where=flag, fix=f"drop {flag}: --resume uses {saved}")
        scenario = load_scenario(saved)
        if scenario.survey.adaptive.enabled:
            raise input_error("resuming an adaptive survey is not supported yet (the planner "
                              "would have to be replayed over the recorded contacts)",
                              where="--resume",
                              fix=f"start a new survey; {out}/contacts.csv keeps what was "
                                  "recorded (palpate estimate reads it)")
    else:
        out = Path(args.out if getattr(args, "out", None) is not None else "out/deploy")
        scenario = load_scenario(args.scenario)
        if args.grid:
            scenario.survey.lines, scenario.survey.points = parse_grid(args.grid)
        if args.region:
            scenario.survey.region = list(parse_region(args.region))
        apply_adaptive_options(args, scenario)
        apply_follow_up_option(args, scenario)
        if getattr(args, "safe_height", None) is not None:
            try:
                h = float(args.safe_height)
            except ValueError:
                h = float("nan")
            if not (math.isfinite(h) and h > 0):
                raise input_error(f"{args.safe_height!r} is not a height above the table",
                                  where="--safe-height", fix="give a height > 0 [m], e.g. 0.08")
            scenario.survey.safe_height_m = h
    if args.resume and (getattr(args, "scout", False) or getattr(args, "safe_height", None)):
        flag = "--scout" if getattr(args, "scout", False) else "--safe-height"
        raise input_error(f"{flag} cannot change a survey being resumed", where=flag,
                          fix=f"drop {flag}: --resume uses the scouted {out}/scenario.yaml")
    scenario.hardware = dataclasses.replace(scenario.hardware, arm_port=args.arm_port,
                                            sensor_port=args.sensor_port)
    return scenario, out, bool(args.resume)


def check_plan(scenario, plan, *, top_z: float | None = None, log=print) -> tuple:
    """Every target reachable with the pad face down at the travel height and the table top,
    then the one plan check of ``palpate simulate`` (palpate.app.preflight.check_survey_plan)
    with the scout's heights and the region standing in for the mesh: the object a block over
    ``survey.region`` with its top at ``top_z`` [m, W] (the scout's highest touch; None before
    scouting: the table alone). ``log(line)`` gets each sentence of the check (a probe moved or
    dropped). Returns the probes to run."""
    kin = ArmProbeKinematics()
    cfg = controller_config(scenario)
    q = None
    for tg in plan:
        for z, what in ((cfg.safe_z_m, "travel height"), (cfg.table_z_m, "table top")):
            try:
                q = kin.solve(np.array([tg.x, tg.y, z]), q)
            except UnreachableError as error:
                raise UnreachableError(
                    f"probe line {tg.line}, index {tg.index} at ({tg.x:.4f}, {tg.y:.4f}) m, "
                    f"{what} z = {z:.4f} m: {_why(error)}; "
                    + reach_advice(scenario, tg, z)) from None
    region = scenario.survey.region
    surface = BoxTop(region, top_z) if top_z is not None else TableOnly()
    verdict = check_survey_plan(scenario, plan, surface=surface)
    for line in verdict.notes:
        log(f"deploy: {line}")
    return verdict.plan
