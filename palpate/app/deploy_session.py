"""One recorded run of the survey diagram on the hardware station (``palpate deploy``'s survey
and its scouting): the diagram through the one runner, paced at real time; each contact and
miss appended to ``DIR/contacts.csv`` / ``DIR/misses.csv`` as soon as the controller records
it; on any stop the arm is stopped first, then the streams, the status and ``survey.mcap``
are kept as far as they can be.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from palpate.app import error_maps
from palpate.app.arm_session import Pacer
from palpate.diagrams.hardware_station import close_hardware_station
from palpate.diagrams.runner import make_simulator, run_until_done
from palpate.diagrams.survey import build_survey, survey_logs, survey_time_budget
from palpate.errors import PalpateError, SafetyStop, StopSignal
from palpate.fileio import atomic_output_dir
from palpate.hardware.tactile_stream import HEALTH_FIELDS
from palpate.io.append_log import AppendLog
from palpate.io.contacts import read_contacts
from palpate.io.mcap import write_survey_mcap
from palpate.io.recorded_rows import (LEGACY_CONTACT_HEADER, MISS_HEADER, contact_header,
                                      contact_row, miss_row)
from palpate.io.streams import write_streams
from palpate.systems.surface_estimator import DEFAULT_METHOD, estimate_from_arrays

CHUNK_S = 0.1  # simulated time between checks for new contacts [s]


def describe(error: BaseException) -> str:
    """The error as a sentence: PalpateErrors are already one; others get their type named."""
    if isinstance(error, PalpateError):
        return str(error)
    if isinstance(error, StopSignal):
        return f"stopped by {error.name}"
    if isinstance(error, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    return f"unexpected {type(error).__name__}: {error}"


def record_survey(scenario, remaining, out: Path, result: dict, rate: float,
            calibration=None, scouting: bool = False) -> None:
    """Run the survey of ``remaining`` targets; record into ``out``; fill ``result``.
    ``scouting``: the targets are palpate.app.scout's touches, printed as such (``scout touch
    K of N``) rather than as grid contacts."""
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
    budget = survey_time_budget(scenario, sd.probe_budget)
    wall0 = time.perf_counter()
    pacer = Pacer(rate)
    result["pacing"] = {"rate": pacer.rate, "slips": 0, "slipped_s": 0.0}

    def collect():
        nonlocal n_contacts, n_misses
        s = sd.controller.probe_state(ctrl_ctx)
        for c in s.contacts[n_contacts:]:
            contacts_log.write_line(contact_row(c, legacy=header == LEGACY_CONTACT_HEADER))
            where = (f"scout touch {c.index + 1} of {len(remaining)}" if scouting
                     else f"contact line {c.line} index {c.index}")
            print(f"{where}: p_W = {np.round(c.p_W, 4).tolist()} m, n_W = "
                  f"{np.round(c.n_W, 3).tolist()}")
        for m in s.misses[n_misses:]:
            misses_log.write_line(miss_row(m))
            print(f"scout touch {m.index + 1} of {len(remaining)}: no contact recorded: "
                  f"{m.reason}" if scouting else f"miss line {m.line} index {m.index}: {m.reason}")
        n_contacts, n_misses = len(s.contacts), len(s.misses)
        frozen = getattr(s.watchdog, "frozen", "")
        if frozen and frozen not in result.setdefault("diagnoses", []):
            result["diagnoses"].append(frozen)  # in deploy.json; named, not a stop
            print(f"deploy: diagnosis: {frozen}")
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
        result["stop_reason"] = describe(error)
        result["arm_action"] = action
        safe(collect)()
        recorded = safe(_finish)(out, sd, context, simulator, stream_system, result, wall0,
                                 n_contacts, n_misses, pacer)
        safe(close_hardware_station)(station)
        safe(contacts_log.close)()
        safe(misses_log.close)()
        _write_mcap(out, recorded, result)
        raise
    recorded = _finish(out, sd, context, simulator, stream_system, result, wall0, n_contacts,
                       n_misses, pacer)
    close_hardware_station(station)
    contacts_log.close()
    misses_log.close()
    _write_mcap(out, recorded, result)


def safe(fn):
    """``fn`` that returns None instead of raising (the stop path itself never raises)."""
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception:
            return None
    return call


def _finish(out, sd, context, simulator, stream_system, result, wall0, n_contacts, n_misses,
            pacer=None):
    """Fill ``result`` (pacing, counts, times, stream health, currents), write ``out/streams/``
    and return this run's (logs, contacts, R_WN) for the MCAP log, or None if they failed."""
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
        logs, contacts, R_WN = recorded
        result["mcap_messages"] = write_deploy_mcap(out, logs, contacts, R_WN=R_WN,
                                                    method=result.get("method"))
    except Exception as error:  # the recorded contacts matter more than the log
        result["mcap_error"] = str(error)


def write_deploy_mcap(out, logs: dict, contacts, *, R_WN=None, method: str | None = None
                      ) -> dict:
    """``out/survey.mcap`` of a run on the real arm: this run's logs and contacts, and the
    estimate (``method``, default that of ``palpate estimate``) fitted to every contact recorded
    in ``out/contacts.csv`` (a resumed survey's earlier runs included), coloured by the GP's
    std on the scale of ``report/std_map.png`` (no truth on the real arm). Returns the counts."""
    mesh = rgb = None
    csv = Path(out) / "contacts.csv"
    if csv.exists():
        try:
            p, n, lines, idx, _ = read_contacts(csv)
            if len(p) >= 4:
                estimate = estimate_from_arrays(p, n, lines, idx,
                                                method=method or DEFAULT_METHOD)
                side = max(2, 8 * int(max(np.ptp(idx), np.ptp(lines))) + 1)
                mesh = estimate.mesh(side) if hasattr(estimate, "std") else estimate.mesh(9)
                if hasattr(estimate, "std"):
                    region = (*p[:, :2].min(axis=0), *p[:, :2].max(axis=0))
                    fields = error_maps.error_fields(estimate, region)
                    scale = error_maps.map_scales(fields)["std_m"]
                    v = mesh[0]
                    rgb = error_maps.colors_for(estimate.std(v[:, 0], v[:, 1]), scale)
        except Exception:  # the log matters more than its estimate
            mesh = rgb = None
    return write_survey_mcap(Path(out) / "survey.mcap", logs, contacts, mesh=mesh,
                             mesh_rgb=rgb, R_WN=R_WN)
