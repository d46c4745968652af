"""``palpate simulate`` from its parsed options: the scenario (palpate.app.simulate_options),
the output directory claimed, the object placed and every check passed
(palpate.app.preflight.prepare_simulation), then the survey (palpate.app.survey) and what it
found said on stdout, the misses and stops on stderr. The command palpate.commands.simulate
only parses and calls :func:`run_simulate`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from palpate.app.calibration import load_calibration
from palpate.app.preflight import check_survey_size, prepare_simulation
from palpate.app.progress import SurveyProgressBar
from palpate.app.simulate_options import scenario_from_args
from palpate.app import survey  # survey.simulate_survey: looked up per call (a test replaces it)
from palpate.clock import process_wall_time_s
from palpate.io.replay import make_meshcat
from palpate.outputs import claim_output_dir
from palpate.systems.surface_estimator import DEFAULT_METHOD

EXIT_INCOMPLETE = 3
"""Exit status of a survey that ran but did not record every probe (outputs are written)."""


def run_simulate(args: argparse.Namespace) -> int:
    """The whole of ``palpate simulate``: the exit status (0, or EXIT_INCOMPLETE: the outputs
    written, not every probe recorded); raises InputError on bad input."""
    scenario = scenario_from_args(args)
    # Before the survey: a run that cannot be saved is not started, and a directory another
    # command wrote (a deploy's recorded contacts above all) or one of the inputs is refused.
    claim_output_dir(args.out, command="palpate simulate",
                     inputs=[args.scenario, args.surface_mesh, getattr(args, "calibration", None)])
    calibration = None
    if getattr(args, "calibration", None):
        calibration = load_calibration(args.calibration)
    plan = prepare_simulation(
        scenario, place=getattr(args, "place_values", None), rpy_given=args.mesh_rpy is not None,
        region_given=args.region is not None,
        safe_given=getattr(args, "safe_height", None) is not None,
        where_region="--region" if args.region else "scenario survey.region",
        where_scenario=args.scenario or "scenario", log=lambda line: print(line, file=sys.stderr),
        mesh_xyz_given=getattr(args, "mesh_xyz", None) is not None)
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
    bar = SurveyProgressBar(enabled=not args.no_progress)
    try:
        result, metrics = survey.simulate_survey(scenario=scenario, out=args.out, method=method,
                                          meshcat=meshcat, progress=bar,
                                          calibration=calibration, plan=plan)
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
