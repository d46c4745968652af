"""``palpate deploy``: the survey of ``palpate simulate`` on the real arm and tactile module.

Usage::

    palpate deploy --arm-port /dev/ttyUSB0 --sensor-port /dev/ttyACM0 [--scenario FILE]
                   [--grid LxP] [--region X0,Y0,X1,Y1] [--scout | --safe-height M]
                   [--out DIR] [--resume DIR] [--dry-run] [--method NAME]

1. Plan and preflight, before any motion: every probe target reachable (IK with the pad facing
   down, at the travel height and at the table top), every servo answers with the right model
   and no hardware error, its present position inside the joint limits, and the sensor stream
   alive (frames, drops, corrupt frames counted over a short window). ``--dry-run`` stops here.
2. Lift-off: a survey stopped mid-probe leaves the pad on the surface; if the face is below the
   travel height with the end effector pointing down, it is first raised straight up, slowly.
   The survey: the same survey diagram as the simulation (``palpate.diagrams.survey``) around
   ``make_station(scenario, hardware=True)``, in a Simulator paced at real time. Each contact is
   appended to ``DIR/contacts.csv`` (and each miss to ``DIR/misses.csv``) and flushed to disk as
   soon as the controller records it, so a crash, a fault or a power loss loses nothing already
   collected.
   With ``--scout``, before the grid: the region's centre and corners are touched from the
   highest travel height that reaches all of them (``palpate.app.scout``), with the same detector
   and safeties; the object's top found sets the safe height (written to ``scenario.yaml``), a
   scouting point that finds nothing or touches the table refuses the grid with a smaller
   region, and the scouting contacts stay in ``DIR/scout/`` (contacts.csv, misses.csv, streams).
3. A fault (a servo's timeout, a corrupt packet, a hardware error, the sensor watchdog), a
   safety stop of the probe controller or Ctrl-C stops the arm (``hardware.on_fault``: hold or
   torque off); the message names the device and the fault and how to resume.
   ``--resume DIR`` continues an interrupted survey with its own scenario (``DIR/scenario.yaml``):
   probes already recorded (contacts or misses) are skipped.
4. At the end, from all contacts of the directory: ``surface.obj``, ``patches.json`` and
   ``summary.json`` exactly as ``palpate estimate DIR/contacts.csv`` writes them, ``streams/``
   (the recorded signals of this run as CSV, the format of ``palpate simulate``, with its
   README), ``survey.mcap`` (the same signals, the contacts and the estimate as ROS 2 messages,
   ``palpate.io.mcap``), ``report/std_map.png`` (the estimate's std with the probe points) and
   ``deploy.json`` (run status, counts, stream health, preflight). There is no ground truth on
   the real arm, so no truth columns, no error maps and no error metrics.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from palpate.cli_options import add_adaptive_options, apply_adaptive_options
from palpate.errors import PalpateError, SafetyStop, StopSignal, UnreachableError, input_error
from palpate.app.arm_session import (Pacer, device_preflight, lift_clear, lift_path,  # noqa: F401
                                 stop_arm)
from palpate.fileio import atomic_output_dir, atomic_write_text, write_manifest
from palpate.io.append_log import AppendLog
from palpate.ports import hold_port
from palpate.outputs import check_not_an_input, check_output_dir, check_written_by, output_lock

TOOL = "palpate deploy"

# Every row ends with a CRC-32 check column (palpate.io.append_log.with_crc): resume tells a
# whole row from one torn by a crash; `palpate estimate` verifies it too.
CONTACT_HEADER = "line,index,x,y,z,nx,ny,nz,t,settle_s,quality,crc"
# Before issue 25 the rows had no quality (read as "ok"); a directory begun then is resumed in
# its own layout.
LEGACY_CONTACT_HEADER = "line,index,x,y,z,nx,ny,nz,t,settle_s,crc"


def contact_header(out: Path) -> str:
    """The contacts.csv header of ``out``: the legacy one when an existing file has it."""
    path = Path(out) / "contacts.csv"
    try:
        with open(path, "rb") as f:
            first = f.readline().rstrip(b"\r\n").decode("utf-8", "replace")
    except OSError:
        return CONTACT_HEADER
    return LEGACY_CONTACT_HEADER if first == LEGACY_CONTACT_HEADER else CONTACT_HEADER
MISS_HEADER = "line,index,reason,t,crc"
CHUNK_S = 0.1  # simulated time between checks for new contacts [s]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "deploy", help="run the survey on the real arm (Dynamixel bus + tactile module stream)",
        description="Run the survey of `palpate simulate` on the real arm and tactile module: "
                    "preflight, per-contact recording, safe stops, --resume.")
    p.add_argument("--arm-port", required=True, metavar="PORT",
                   help="serial device of the Dynamixel bus (U2D2), e.g. /dev/ttyUSB0")
    p.add_argument("--sensor-port", required=True, metavar="PORT",
                   help="serial device of the tactile module's stream, e.g. /dev/ttyACM0")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario YAML (default: the built-in scenario)")
    p.add_argument("--grid", metavar="LxP", default=None, help="lines x points, e.g. 5x5")
    p.add_argument("--region", metavar="X0,Y0,X1,Y1", default=None,
                   help="probed region in the base frame W [m]")
    p.add_argument("--out", metavar="DIR", default="out/deploy",
                   help="output directory (default %(default)s)")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue the interrupted survey recorded in DIR")
    p.add_argument("--dry-run", action="store_true",
                   help="run the preflight and print the plan; do not move the arm")
    p.add_argument("--scout", action="store_true",
                   help="first touch the region's centre and corners from a high travel "
                        "height, set the safe height from the object's top found and check "
                        "the object covers the region, then run the grid (scouting contacts "
                        "in DIR/scout/)")
    p.add_argument("--safe-height", default=None, metavar="M",
                   help="travel height of the pad face above the table [m] (scenario "
                        "survey.safe_height_m)")
    p.add_argument("--real-time-rate", type=float, default=1.0, metavar="R",
                   help="pace the survey at R x the wall clock (default 1; on the real arm it "
                        "must be 1, the filter integrates the gyroscope in simulated time; "
                        "below 1 only for hardware in the loop on a slow machine)")
    p.add_argument("--method", default=None,
                   help="surface estimator (default: palpate estimate's default)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="sensor calibration YAML (palpate calibrate) applied to the IMU stream")
    add_adaptive_options(p)
    p.set_defaults(func=run)


# -- configuration ---------------------------------------------------------------------------

def load_configuration(args: argparse.Namespace):
    """(scenario, output directory, resuming) from the options."""
    from palpate.diagrams.scenario import load_scenario
    from palpate.systems.survey_plan import parse_grid, parse_region

    if args.resume:
        out = Path(args.resume)
        saved = out / "scenario.yaml"
        if not saved.is_file():
            raise input_error(f"{saved} does not exist", where="--resume",
                              fix="give the directory of an earlier `palpate deploy --out DIR`")
        for option in ("scenario", "grid", "region", "adaptive", "budget", "tolerance",
                       "seed_grid"):
            if getattr(args, option, None):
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
        out = Path(args.out)
        scenario = load_scenario(args.scenario)
        if args.grid:
            scenario.survey.lines, scenario.survey.points = parse_grid(args.grid)
        if args.region:
            scenario.survey.region = list(parse_region(args.region))
        apply_adaptive_options(args, scenario)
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


def check_plan(scenario, plan) -> None:
    """Every target reachable with the pad face down at the travel height and the table top."""
    from palpate.diagrams.survey import ArmProbeKinematics, controller_config

    kin = ArmProbeKinematics()
    cfg = controller_config(scenario)
    q = None
    for tg in plan:
        for z, what in ((cfg.safe_z_m, "travel height"), (cfg.table_z_m, "table top")):
            try:
                q = kin.solve(np.array([tg.x, tg.y, z]), q)
            except UnreachableError as error:
                from palpate.app.preflight import _why, reach_advice

                raise UnreachableError(
                    f"probe line {tg.line}, index {tg.index} at ({tg.x:.4f}, {tg.y:.4f}) m, "
                    f"{what} z = {z:.4f} m: {_why(error)}; "
                    + reach_advice(scenario, tg, z)) from None


# -- recorded data ---------------------------------------------------------------------------

def read_recorded(out: Path, plan=None, *, cut: bool = False
                  ) -> tuple[list[tuple], set[tuple[int, int]]]:
    """Rows of DIR/contacts.csv and the (line, index) of every probe done (contacts, misses).

    Every row is verified by its check column (``palpate.io.append_log.read_checked_rows``). A torn
    last row (a crash while it was written) is not counted: with ``cut`` the file is cut back to
    its last whole row (the torn bytes kept in ``NAME.torn``) so the probe is done again. With
    ``plan``, a row of a probe not in the plan (a foreign row) or a probe recorded twice is
    refused with the row named.
    """
    from palpate.io.append_log import cut_torn_tail, read_checked_rows

    rows, done = [], {}
    planned = None if plan is None else {(tg.line, tg.index): tg for tg in plan}
    for name, header in (("contacts.csv", contact_header(out)), ("misses.csv", MISS_HEADER)):
        path = out / name
        if not path.exists():
            continue
        checked = read_checked_rows(path, header=header)
        if checked.torn is not None and cut:
            cut_torn_tail(path, checked)
            print(f"deploy: {path} ended in a torn row (the run stopped while writing it); cut "
                  f"it (kept in {path.name}.torn), its probe is done again")
        for number, cells in checked.rows:
            where = f"{path} line {number}"
            try:
                key = (int(cells[0]), int(cells[1]))
            except (ValueError, IndexError):
                raise input_error(f"{','.join(cells)[:60]!r} does not start with line,index",
                                  where=where, fix="remove the damaged row, then resume"
                                  ) from None
            if planned is not None and key not in planned:
                raise input_error(f"probe line {key[0]}, index {key[1]} is not in this survey's "
                                  "plan (a row of another survey?)", where=where,
                                  fix="remove the row, or resume the directory it came from")
            if planned is not None and name == "contacts.csv":
                _check_near_target(cells, planned[key], where)
            if key in done:
                raise input_error(f"probe line {key[0]}, index {key[1]} is recorded twice (also "
                                  f"{done[key]})", where=where,
                                  fix="keep one row per probe, then resume")
            done[key] = where
            if name == "contacts.csv":
                rows.append(tuple(cells))
    return rows, set(done)


#: Farthest a recorded contact point lies from its probe's target in x, y [m]: the pad face
#: (24 mm square, half-diagonal 17 mm) lands centred on the target, so a contact farther away is
#: a row of another survey (another region or grid) written into this directory.
FOREIGN_TOLERANCE_M = 0.03


def _check_near_target(cells, target, where: str) -> None:
    try:
        x, y = float(cells[2]), float(cells[3])
    except (ValueError, IndexError):
        raise input_error(f"{','.join(cells)[:60]!r} has no x, y", where=where,
                          fix="remove the damaged row, then resume") from None
    off = math.hypot(x - target.x, y - target.y)
    if not off <= FOREIGN_TOLERANCE_M:
        raise input_error(f"the contact at ({x:.4f}, {y:.4f}) m lies {off * 1e3:.0f} mm from its "
                          f"probe's target ({target.x:.4f}, {target.y:.4f}) m (a row of another "
                          "survey?)", where=where,
                          fix="remove the row, or resume the directory it came from")


def _contact_row(c, legacy: bool = False) -> str:
    """One recorded row; its quality is the controller's (``tainted`` after a safety event of
    the probe, else ``ok``; ``palpate estimate`` classifies the rest at the end)."""
    p, n = np.asarray(c.p_W, float), np.asarray(c.n_W, float)
    row = (f"{c.line},{c.index},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},"
           f"{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},{c.t:.3f},{c.settle_s:.3f}")
    return row if legacy else f"{row},{getattr(c, 'quality', 'ok')}"


def _miss_row(m) -> str:
    reason = str(m.reason).replace(",", ";").replace("\n", " ")
    return f"{m.line},{m.index},{reason},{m.t:.3f}"


# -- the run ---------------------------------------------------------------------------------

def run(args: argparse.Namespace) -> int:
    from palpate.diagrams.survey import make_plan

    from palpate.diagrams.hil import check_real_time_rate

    check_real_time_rate(args.real_time_rate)
    if args.method is not None:
        from palpate.systems.surface_estimator import METHODS

        if args.method not in METHODS:
            raise input_error(f"--method is {args.method!r}", where="--method",
                              fix=f"use one of {', '.join(METHODS)}")
    scenario, out, resuming = load_configuration(args)
    calibration = None
    if getattr(args, "calibration", None):
        from palpate.app.calibration import load_calibration

        calibration = load_calibration(args.calibration)
    check_output_dir(out, where="--resume" if resuming else "--out")  # before any device
    check_not_an_input(out, [args.scenario, getattr(args, "calibration", None)],
                       where="--resume" if resuming else "--out")
    check_written_by(out, TOOL, where="--resume" if resuming else "--out")
    plan = make_plan(scenario)
    check_plan(scenario, plan)
    from palpate.app.preflight import check_survey_size
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    size = check_survey_size(scenario, args.method or DEFAULT_METHOD, hardware=True,
                             where="--grid" if args.grid else "scenario survey.lines/points")
    if size:
        print(f"deploy: {size}")
    scout = None
    if getattr(args, "scout", False):
        from palpate.app.scout import scout_scenario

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
            print(f"  scout {tg.index}: ({tg.x:.4f}, {tg.y:.4f}) m")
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
    from palpate.diagrams.scenario import scenario_to_yaml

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
            status["scout"] = _scout(scenario, scout, plan, out, args.real_time_rate,
                                     calibration)
            atomic_write_text(out / "scenario.yaml", scenario_to_yaml(scenario))
        if remaining:
            status["lift_off_steps"] = lift_clear(scenario, rate=args.real_time_rate)
            _survey(scenario, remaining, out, status, args.real_time_rate, calibration)
        else:
            status["result"] = "nothing left to probe"
        _write_estimate(out, args.method)
    except SystemExit:
        raise
    except BaseException as error:
        # Whatever raised (a fault, a vanished port, Ctrl-C, a bug): the arm was stopped where
        # the error arose; the status says why and the message how to continue.
        status["result"] = "stopped"
        status.setdefault("stop_reason", _describe(error))
        if "arm_action" not in status:
            # Stopped outside the survey's own session (between the lift-off and the survey,
            # or while the estimate was written): the servos may hold with their torque on.
            status["arm_action"] = stop_arm(scenario)
        n = _safe(lambda: len(read_recorded(out)[0]))()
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
        raise SafetyStop(f"{_describe(error).rstrip('.')}. {kept}; after fixing the cause, "
                         f"{resume}") from error
    finally:
        _safe(atomic_write_text)(out / "deploy.json",
                                 json.dumps(status, indent=2, default=str) + "\n")
    rows, _ = read_recorded(out)
    print(f"deploy: {len(rows)} contacts in {out}/contacts.csv; surface.obj, patches.json, "
          f"summary.json, report/std_map.png, streams/, survey.mcap, deploy.json")
    return 0


def _scout(scenario, scout, plan, out: Path, rate: float, calibration=None) -> dict:
    """Touch the scouting points (``scout`` = (scenario, targets) of palpate.app.scout), record
    them in ``out/scout/`` like a survey, then set the survey's safe height from the top found
    and check the object covers the region and the grid is reachable (raises otherwise)."""
    from palpate.io.append_log import read_checked_rows
    from palpate.app.scout import conclude

    sc, targets = scout
    result: dict = {"travel_height_m": sc.survey.safe_height_m}
    result["lift_off_steps"] = lift_clear(sc, rate=rate)
    _survey(sc, targets, out / "scout", result, rate, calibration)
    contacts = [cells for _, cells in read_checked_rows(out / "scout" / "contacts.csv",
                                                        header=CONTACT_HEADER).rows] \
        if (out / "scout" / "contacts.csv").exists() else []
    misses = [cells for _, cells in read_checked_rows(out / "scout" / "misses.csv",
                                                      header=MISS_HEADER).rows] \
        if (out / "scout" / "misses.csv").exists() else []
    found = conclude(scenario, contacts, misses)
    result.update(found)
    check_plan(scenario, plan)
    print(f"scout: the object's top is at z = {found['top_z_m']:.4f} m (heights "
          f"{found['heights_m']} m); safe height {found['safe_height_m']:.3f} m (was "
          f"{found['safe_height_before_m']:.3f}); every scouting point on the object; "
          f"contacts in {out}/scout/contacts.csv")
    return result


def _describe(error: BaseException) -> str:
    """The error as a sentence: PalpateErrors are already one; others get their type named."""
    if isinstance(error, PalpateError):
        return str(error)
    if isinstance(error, StopSignal):
        return f"stopped by {error.name}"
    if isinstance(error, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    return f"unexpected {type(error).__name__}: {error}"


def _survey(scenario, remaining, out: Path, result: dict, rate: float,
            calibration=None) -> None:
    """Run the survey of ``remaining`` targets; record into ``out``; fill ``result``."""
    from palpate.diagrams.hardware_station import close_hardware_station
    from palpate.diagrams.runner import make_simulator, run_until_done
    from palpate.diagrams.survey import build_survey, survey_time_budget

    # The probe controller visits only the probes not yet recorded (a resumed survey).
    sd = build_survey(scenario, hardware=True, calibration=calibration, plan=remaining)
    station = sd.station
    arm = station.GetSubsystemByName("dynamixel_arm").arm
    stream_system = station.GetSubsystemByName("tactile_stream")
    header = contact_header(out)
    contacts_log = AppendLog(out / "contacts.csv", header=header, checked=True)
    misses_log = AppendLog(out / "misses.csv", header=MISS_HEADER, checked=True)
    simulator = make_simulator(sd.diagram)
    context = simulator.get_mutable_context()
    ctrl_ctx = sd.controller.GetMyContextFromRoot(context)
    n_contacts = n_misses = 0
    adaptive = sd.controller.controller.adaptive
    budget = survey_time_budget(scenario, adaptive.config.budget if adaptive is not None
                                else len(remaining))
    wall0 = time.perf_counter()
    pacer = Pacer(rate)
    result["pacing"] = {"rate": pacer.rate, "slips": 0, "slipped_s": 0.0}

    def collect():
        nonlocal n_contacts, n_misses
        s = sd.controller.probe_state(ctrl_ctx)
        for c in s.contacts[n_contacts:]:
            contacts_log.write_line(_contact_row(c, legacy=header == LEGACY_CONTACT_HEADER))
            print(f"contact line {c.line} index {c.index}: p_W = "
                  f"{np.round(c.p_W, 4).tolist()} m, n_W = {np.round(c.n_W, 3).tolist()}")
        for m in s.misses[n_misses:]:
            misses_log.write_line(_miss_row(m))
            print(f"miss line {m.line} index {m.index}: {m.reason}")
        n_contacts, n_misses = len(s.contacts), len(s.misses)
        return s

    next_check = [0.0]

    def on_step(t: float) -> None:
        if t >= next_check[0] - 1e-9:       # the recorded rows, every CHUNK_S
            collect()
            next_check[0] = t + CHUNK_S

    try:
        # The one runner (diagrams/runner.py), paced one control period at a time, never
        # racing to catch up (see Pacer); the diagram ends the run itself when done or stopped.
        run_until_done(simulator, end_time_s=budget, step_s=scenario.hardware.control_period_s,
                       on_step=on_step, pacer=pacer)
        s = collect()
        if s.phase == "STOPPED":
            raise SafetyStop(f"the probe controller stopped the survey: {s.stop_reason}")
        if not sd.controller.controller.done(s):
            raise SafetyStop(f"the survey did not finish within its time budget ({budget:.0f} s)")
        result["result"] = "complete"
    except BaseException as error:
        action = arm.stop()  # hold or torque off, whatever raised; never raises
        result["result"] = "stopped"
        result["stop_reason"] = _describe(error)
        result["arm_action"] = action
        _safe(collect)()
        recorded = _safe(_finish)(out, sd, context, simulator, stream_system, result, wall0,
                                  n_contacts, n_misses, pacer)
        _safe(close_hardware_station)(station)
        _safe(contacts_log.close)()
        _safe(misses_log.close)()
        _write_mcap(out, recorded, result)
        raise
    recorded = _finish(out, sd, context, simulator, stream_system, result, wall0, n_contacts,
                       n_misses, pacer)
    close_hardware_station(station)
    contacts_log.close()
    misses_log.close()
    _write_mcap(out, recorded, result)


def _safe(fn):
    """``fn`` that returns None instead of raising (the stop path itself never raises)."""
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception:
            return None
    return call


def _finish(out, sd, context, simulator, stream_system, result, wall0, n_contacts, n_misses,
            pacer=None):
    from palpate.diagrams.survey import survey_logs
    from palpate.hardware.tactile_stream import HEALTH_FIELDS

    if pacer is not None:
        result["pacing"] = {"rate": pacer.rate, "slips": pacer.slips,
                            "slipped_s": pacer.slipped_s}
    result.update({"contacts_this_run": n_contacts, "misses_this_run": n_misses,
                   "sim_time_s": float(context.get_time()),
                   "wall_time_s": time.perf_counter() - wall0})
    try:
        health = stream_system.GetOutputPort("stream_health").Eval(
            stream_system.GetMyContextFromRoot(context))
        result["stream_health"] = dict(zip(HEALTH_FIELDS, (float(v) for v in health)))
        arm = sd.station.GetSubsystemByName("dynamixel_arm")
        arm_status = arm.last_status(arm.GetMyContextFromRoot(context))
        if arm_status is not None:
            result["present_current_A"] = [float(v) for v in arm_status.current_A]
        from palpate.io.streams import write_streams

        logs = survey_logs(sd, context)
        with atomic_output_dir(out / "streams") as tmp:
            write_streams(tmp, logs)
        state = sd.controller.probe_state(sd.controller.GetMyContextFromRoot(context))
        return logs, state.contacts, state.R_WN
    except Exception as error:  # the recorded contacts matter more than the logs
        result["streams_error"] = str(error)
        return None


def _write_mcap(out: Path, recorded, result: dict) -> None:
    """DIR/survey.mcap from this run's (logs, contacts, R_WN), after the devices are released
    (fitting the estimate for its Marker takes a moment)."""
    if recorded is None:
        return
    try:
        from palpate.io.mcap import write_deploy_mcap

        logs, contacts, R_WN = recorded
        result["mcap_messages"] = write_deploy_mcap(out, logs, contacts, R_WN=R_WN,
                                                    method=result.get("method"))
    except Exception as error:  # the recorded contacts matter more than the log
        result["mcap_error"] = str(error)


def _write_estimate(out: Path, method: str | None) -> None:
    """surface.obj, patches.json, summary.json from all contacts, as `palpate estimate` does."""
    from palpate.app.estimate import estimate_file, write_std_map
    from palpate.systems.surface_estimator import DEFAULT_METHOD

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
