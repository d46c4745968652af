"""``palpate deploy`` from its parsed options: preflight, (scouting,) the recorded survey,
the estimate and ``deploy.json``; a stop of any kind stops the arm and says how to resume
(the command palpate.commands.deploy only parses and calls :func:`run_deploy`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from palpate.app.arm_session import device_preflight, lift_clear, stop_arm
from palpate.app.calibration import load_calibration
from palpate.app.deploy_session import describe, record_survey, safe
from palpate.app.deploy_setup import check_plan, load_configuration
from palpate.app.error_maps import write_std_map
from palpate.app.estimate import estimate_file
from palpate.app.preflight import check_survey_size
from palpate.app.scout import conclude, scout_scenario
from palpate.diagrams.hil import check_real_time_rate
from palpate.diagrams.scenario import scenario_to_yaml
from palpate.diagrams.survey import make_plan
from palpate.errors import PalpateError, SafetyStop, StopSignal, input_error
from palpate.fileio import atomic_write_text, write_manifest
from palpate.io.recorded_rows import CONTACT_HEADER, MISS_HEADER, read_recorded, read_rows
from palpate.outputs import check_not_an_input, check_output_dir, check_written_by, output_lock
from palpate.ports import hold_port
from palpate.systems.surface_estimator import DEFAULT_METHOD, METHODS

TOOL = "palpate deploy"


def run_deploy(args: argparse.Namespace) -> int:
    """The whole of ``palpate deploy``: exit status 0, or raises (SafetyStop, StopSignal,
    KeyboardInterrupt) after the arm was stopped, the message saying how to resume."""

    check_real_time_rate(args.real_time_rate)
    if args.method is not None:
        if args.method not in METHODS:
            raise input_error(f"--method is {args.method!r}", where="--method",
                              fix=f"use one of {', '.join(METHODS)}")
    scenario, out, resuming = load_configuration(args)
    calibration = None
    if getattr(args, "calibration", None):
        calibration = load_calibration(args.calibration)
    check_output_dir(out, where="--resume" if resuming else "--out")  # before any device
    check_not_an_input(out, [args.scenario, getattr(args, "calibration", None)],
                       where="--resume" if resuming else "--out")
    check_written_by(out, TOOL, where="--resume" if resuming else "--out")
    plan = check_plan(scenario, make_plan(scenario),
                      top_z=_scouted_top(out) if resuming else None)

    size = check_survey_size(scenario, args.method or DEFAULT_METHOD, hardware=True,
                             where="--grid" if args.grid else "scenario survey.lines/points")
    if size:
        print(f"deploy: {size}")
    scout = None
    if getattr(args, "scout", False):
        if scenario.survey.adaptive.enabled:
            raise input_error("--scout with an adaptive survey", where="--scout",
                              fix="scout with a grid survey, or give --safe-height instead")
        scout = scout_scenario(scenario)
        print(f"scout: {len(scout[1])} touches (the region's centre and corners) from a travel "
              f"height of {scout[0].survey.safe_height_m:.3f} m; the grid's safe height then "
              f"follows from the top found")
    ports = (scenario.hardware.arm_port, scenario.hardware.sensor_port)
    if args.dry_run:
        _, done = read_recorded(out, plan) if resuming else ([], set())
        remaining = [tg for tg in plan if (tg.line, tg.index) not in done]
        with hold_port(*ports, what="the device"):  # never beside a running deploy
            report = device_preflight(scenario)
        _print_preflight(scenario, plan, report, resuming, done, remaining)
        for tg in remaining:
            print(f"  line {tg.line} index {tg.index}: ({tg.x:.4f}, {tg.y:.4f}) m")
        for tg in (scout[1] if scout else []):
            print(f"  scout touch {tg.index + 1} of {len(scout[1])}: ({tg.x:.4f}, {tg.y:.4f}) m")
        return 0
    if not resuming and (out / "contacts.csv").exists():
        raise input_error(f"{out / 'contacts.csv'} already exists", where="--out",
                          fix=f"choose a new --out, or continue it with --resume {out}")
    # Both devices for the whole run (preflight, lift-off, scouting, survey: no gap for another
    # process), then the directory: one palpate process per port, one writer per directory.
    with hold_port(*ports, what="the device"), output_lock(out, tool=TOOL):
        return _run_locked(args, scenario, plan, out, resuming, calibration, scout)


def _print_preflight(scenario, plan, report, resuming, done, remaining) -> None:
    print(f"preflight: servos {scenario.hardware.joint_ids} answer (model "
          f"{scenario.hardware.model_number}), q = "
          f"{np.round(report['q_rad'], 3).tolist()} rad; stream "
          f"{report['stream']['rate_hz']:.0f} Hz; {len(plan)} probes planned, all reachable"
          + (f"; resuming: {len(done)} done, {len(remaining)} to go" if resuming else ""))


def _run_locked(args, scenario, plan, out: Path, resuming: bool, calibration=None,
                scout=None) -> int:
    """The survey, holding the directory's lock: preflight, (scouting,) record, estimate,
    deploy.json."""
    _, done = read_recorded(out, plan, cut=True) if resuming else ([], set())
    remaining = [tg for tg in plan if (tg.line, tg.index) not in done]
    report = device_preflight(scenario)
    _print_preflight(scenario, plan, report, resuming, done, remaining)
    if not resuming and scout is None:
        atomic_write_text(out / "scenario.yaml", scenario_to_yaml(scenario))
    # What wrote the directory (before the first recorded row): no other command replaces it.
    write_manifest(out, TOOL, ["scenario.yaml", "contacts.csv", "misses.csv", "deploy.json",
                              "scout"])
    status = {"started": time.strftime("%Y-%m-%dT%H:%M:%S"), "resumed": resuming,
              "preflight": report, "probes_planned": len(plan), "probes_before": len(done),
              "calibration": str(Path(args.calibration).resolve()) if calibration else None,
              "method": args.method}
    if scenario.survey.adaptive.enabled:
        # An adaptive survey cannot be resumed (its planner would have to be replayed over the
        # recorded contacts): the message does not offer what would be refused.
        resume = (f"palpate estimate {out}/contacts.csv reads what was recorded; an adaptive "
                  "survey cannot be resumed, start a new one with another --out to continue")
    else:
        resume = ("continue with: "
                  f"palpate deploy --resume {out} --arm-port {scenario.hardware.arm_port} "
                  f"--sensor-port {scenario.hardware.sensor_port}")
    try:
        if scout is not None:
            status["scout"], remaining = _scout(scenario, scout, plan, out,
                                                args.real_time_rate, calibration)
            atomic_write_text(out / "scenario.yaml", scenario_to_yaml(scenario))
        if remaining:
            status["lift_off_steps"] = lift_clear(scenario, rate=args.real_time_rate)
            record_survey(scenario, remaining, out, status, args.real_time_rate, calibration)
        else:
            status["result"] = "nothing left to probe"
        _write_estimate(out, args.method)
    except SystemExit:
        raise
    except BaseException as error:
        # Whatever raised (a fault, a vanished port, Ctrl-C, a bug): the arm was stopped where
        # the error arose; the status says why and the message how to continue.
        status["result"] = "stopped"
        status.setdefault("stop_reason", describe(error))
        if "arm_action" not in status:
            # Stopped outside the survey's own session (between the lift-off and the survey,
            # or while the estimate was written): the servos may hold with their torque on.
            status["arm_action"] = stop_arm(scenario)
        n = safe(lambda: len(read_recorded(out)[0]))()
        kept = (f"{n} contacts recorded so far are safe in {out}/contacts.csv" if n is not None
                else f"the contacts recorded so far are in {out}/contacts.csv")
        action = status.get("arm_action", "stopped")
        if isinstance(error, StopSignal):
            # The cli prints it: "palpate deploy: stopped by SIGTERM; ..." and exits 128+N.
            error.done = f"the arm was stopped ({action}); {kept}; {resume}"
            raise
        if isinstance(error, KeyboardInterrupt):
            print(f"palpate deploy: interrupted; the arm was stopped ({action}); {kept}; "
                  f"{resume}")
            raise
        raise SafetyStop(f"{describe(error).rstrip('.')}. {kept}; after fixing the cause, "
                         f"{resume}") from error
    finally:
        safe(atomic_write_text)(out / "deploy.json",
                                 json.dumps(status, indent=2, default=str) + "\n")
    rows, _ = read_recorded(out)
    print(f"deploy: {len(rows)} contacts in {out}/contacts.csv" + _written(out))
    return 0


#: The outputs a deploy may write besides contacts.csv, in the order they are listed.
DEPLOY_OUTPUTS = ("misses.csv", "surface.obj", "patches.json", "summary.json",
                  "report/std_map.png", "streams/", "survey.mcap", "deploy.json")


def _written(out: Path) -> str:
    """"; A, B, ..." naming only the outputs that exist in ``out`` (a deploy with no contacts
    writes no surface: it is not listed)."""
    names = [n for n in DEPLOY_OUTPUTS if (out / n.rstrip("/")).exists()]
    return ("; " + ", ".join(names)) if names else ""


def _scout(scenario, scout, plan, out: Path, rate: float, calibration=None
           ) -> tuple[dict, list]:
    """Touch the scouting points (``scout`` = (scenario, targets) of palpate.app.scout), record
    them in ``out/scout/`` like a survey, then set the survey's safe height from the top found
    and check the object covers the region and the grid is reachable (raises otherwise).
    Returns (what was found, the probes to run: the plan check with the top found)."""
    sc, targets = scout
    result: dict = {"travel_height_m": sc.survey.safe_height_m}
    result["lift_off_steps"] = lift_clear(sc, rate=rate)
    record_survey(sc, targets, out / "scout", result, rate, calibration, scouting=True)
    contacts = read_rows(out / "scout" / "contacts.csv", CONTACT_HEADER)
    misses = read_rows(out / "scout" / "misses.csv", MISS_HEADER)
    found = conclude(scenario, contacts, misses)
    result.update(found)
    kept = check_plan(scenario, plan, top_z=found["top_z_m"])
    result["plan_check"] = {"planned": len(plan), "run": len(kept)}
    print(f"scout: the object's top is at z = {found['top_z_m']:.4f} m (heights "
          f"{found['heights_m']} m); safe height {found['safe_height_m']:.3f} m (was "
          f"{found['safe_height_before_m']:.3f}); every scouting point on the object; "
          f"contacts in {out}/scout/contacts.csv")
    return result, list(kept)


def _scouted_top(out: Path) -> float | None:
    """The object's top [m, W] a scouted survey found (its deploy.json), for a resumed
    survey's plan check to stand in for the object as the first run's did; None if none."""
    try:
        top = json.loads((out / "deploy.json").read_text())["scout"]["top_z_m"]
        return float(top)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_estimate(out: Path, method: str | None) -> None:
    """surface.obj, patches.json, summary.json from all contacts, as `palpate estimate` does."""
    rows, _ = read_recorded(out)
    if len(rows) < 4:
        print(f"deploy: {len(rows)} contacts; a surface needs at least 2 lines of 2 contacts")
        return
    try:
        summary = estimate_file(contacts=out / "contacts.csv", out=out,
                                method=method or DEFAULT_METHOD, tool="palpate deploy")
        print(f"{summary['method']}: {summary['contacts']} contacts, {summary['patches']} patches "
              f"-> {out}/surface.obj, patches.json, summary.json")
        std_map = write_std_map(contacts=out / "contacts.csv", out=out,
                                method=method or DEFAULT_METHOD)
        print(f"std map -> {std_map}")
    except PalpateError as error:
        print(f"deploy: no surface estimate: {error}")
