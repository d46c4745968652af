"""One group of cases, in a Dask worker (or in this process): preflight, one survey, the
report's metrics per method; an exception becomes an error record and the sweep goes on."""

from __future__ import annotations

import dataclasses
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path

from threadpoolctl import threadpool_limits

from palpate.app.preflight import check_clearance, check_reach, check_survey_plan
from palpate.app.survey_metrics import survey_metrics
from palpate.app.sweep.cases import Case, Group, group_scenario
from palpate.diagrams import survey  # survey.run_survey: looked up per call (a test replaces it)
from palpate.systems.bezier import BezierSurface
from palpate.systems.surface_estimator import DEFAULT_METHOD, estimate_surface, minimum_contacts


# ---- one group, in a worker ----------------------------------------------------------------------
def _estimate(result, method: str):
    """The estimate of ``method`` from a survey's contacts, as the survey's SurfaceEstimator
    would give it (None below the method's minimum or when no patch forms)."""
    if len(result.contacts) < minimum_contacts(method):
        return None
    est = estimate_surface(result.contacts, method=method)
    return None if isinstance(est, BezierSurface) and len(est) == 0 else est


def run_group(group: Group) -> list[dict]:
    """Run one simulated survey and score it with every method of the group; one record per
    case. Any exception becomes an error record (message and traceback) for the cases it hit."""

    # One BLAS thread, as in a Dask worker (which sets OMP/OPENBLAS/MKL_NUM_THREADS=1): a
    # multithreaded BLAS sums in another order and the GP fit differs in the last bits.
    with threadpool_limits(limits=1):
        return _run_group(group)


def _run_group(group: Group) -> list[dict]:
    # The worker's copy of a user mesh lives as long as the group: the survey and the truth of
    # the metrics both read it.
    with tempfile.TemporaryDirectory(prefix="palpate-sweep-") as tmp:
        return _run_group_in(group, Path(tmp))


def _run_group_in(group: Group, tmp: Path) -> list[dict]:
    worker = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        scenario = group_scenario(group, tmp)
        where = f"case {group.sim_id}"
        plan = survey.make_plan(scenario)
        check_clearance(scenario, where=where)
        check_reach(scenario, plan, where=where)
        # The one plan check of palpate simulate (issue 34): its plan is the one that runs.
        verdict = check_survey_plan(scenario, plan)
        # The survey never reads its estimate (controller -> estimator only), so one run
        # serves every method; the default method's estimate is the survey's own.
        result = survey.run_survey(scenario, method=DEFAULT_METHOD, plan=verdict.plan)
    except Exception as exc:
        wall = time.perf_counter() - t0
        return [error_record(c, exc, wall, worker) for c in group.cases]
    sim_wall = time.perf_counter() - t0
    sim_cpu = time.process_time() - c0
    records = []
    for c in group.cases:
        t1 = time.perf_counter()
        c1 = time.process_time()
        method = c.row["method"]
        try:
            res = result if method == DEFAULT_METHOD else dataclasses.replace(
                result, estimate=_estimate(result, method))
            metrics, _ = survey_metrics(res, scenario, method=method)
        except Exception as exc:
            records.append(error_record(c, exc, sim_wall + time.perf_counter() - t1, worker))
            continue
        records.append({"id": c.id, "sim_id": c.sim_id, "row": c.row, "status": "ok",
                        "metrics": metrics,
                        "plan_check": {"planned": len(plan), "run": len(verdict.plan),
                                       "dropped": [why for _, why in verdict.dropped],
                                       "notes": list(verdict.notes)},
                        "simulation_wall_time_s": sim_wall,
                        "case_wall_time_s": sim_wall + time.perf_counter() - t1,
                        "case_cpu_time_s": sim_cpu + time.process_time() - c1,
                        "worker": worker, "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                        "error": "", "traceback": ""})
    return records


def error_record(case: Case, exc: BaseException, wall: float, worker: str) -> dict:
    return {"id": case.id, "sim_id": case.sim_id, "row": case.row, "status": "error",
            "metrics": {}, "simulation_wall_time_s": wall, "case_wall_time_s": wall,
            "worker": worker, "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}
