"""Sweeps: many simulated surveys (surfaces x grids x seeds x methods x scenario overrides),
run in parallel on Dask, one result row per case.

The library under ``palpate sweep`` and the sweep-shaped benchmarks:

- :class:`SweepSpec` (YAML via ``yaml_load_typed``, :func:`load_spec`): which surfaces (named truth
  surfaces, the YCB presets, user meshes), grids, seeds, estimators and scenario overrides;
- :func:`expand` turns a spec into :class:`Case` rows with stable ids (a hash of the row). Cases
  that differ only in the method share one simulation (a :class:`Group`): the survey is
  simulated once and its contacts re-estimated with each method, the cheap axis;
- :func:`run_group` runs one group in a worker (preflight, one survey, the report's metrics per
  method; an exception becomes an error record, the sweep goes on);
- :func:`check_plans` checks every group's survey as ``palpate simulate`` checks its own (size,
  travel height, reach), :func:`check_workers` that every worker imports palpate of this
  version; both refuse before anything is submitted;
- :func:`run_sweep` submits the groups to a ``dask.distributed`` cluster (a ``LocalCluster`` of
  N single-threaded worker processes, or an existing scheduler's address) while holding
  ``--out``'s lock, keeps every finished case as ``cases/<id>.json`` as it finishes (a rerun
  skips them), appends its row to ``results.csv``, reports progress (:class:`SweepProgress`,
  printed by :class:`ProgressPrinter`) and the workers lost, and draws the summary plots.

A case's metrics depend only on its row (the scenario is rebuilt from it in the worker and every
random source takes the case's seed), not on the worker or the order; the wall times differ.
Frames and units of the metrics: those of ``report/metrics.json`` (palpate.app.survey).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from palpate.app.sweep.cases import Group, expand
from palpate.app.sweep.cluster import (check_workers, close_quietly, connect, dashboard_link,
                                       run_on_cluster)
from palpate.app.sweep.plots import plot_summary
from palpate.app.sweep.progress import SweepProgress
from palpate.app.sweep.spec import SweepSpec
from palpate.app.sweep.table import ResultsTable
from palpate.app.sweep.worker import run_group
from palpate.errors import StopSignal
from palpate.fileio import atomic_write_text
from palpate.outputs import check_output_dir, output_lock

RESULTS_CSV = "results.csv"
CASES_DIR = "cases"


# ---- the sweep -----------------------------------------------------------------------------------
@dataclasses.dataclass
class SweepSummary:
    """What a run of a sweep did."""

    out: Path
    cases: int               # cases in the spec
    skipped: int             # already finished before this run
    ran: int                 # cases run now
    failed: int              # of those, recorded as errors
    simulations: int         # surveys simulated now
    wall_time_s: float
    workers: int             # distinct workers that were part of the cluster during the run
    plots: list
    records: list            # every kept record of the spec's cases, in spec order
    workers_lost: list = dataclasses.field(default_factory=list)     # addresses that left
    workers_refused: list = dataclasses.field(default_factory=list)  # joined late, unfit
    dashboard: str = ""      # the Dask dashboard's address while the sweep ran ("": none)


def _load_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None          # a torn or foreign file: the case runs again


def _keep(out: Path, record: dict) -> None:
    atomic_write_text(out / CASES_DIR / f"{record['id']}.json",
                      json.dumps(record, indent=1, sort_keys=True, default=_json_default) + "\n")


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def _clean(record: dict) -> dict:
    """The record as it reads back from its JSON file (so fresh and kept rows print alike)."""
    return json.loads(json.dumps(record, sort_keys=True, default=_json_default))


def run_sweep(spec: SweepSpec, out: str | os.PathLike, *, base_dir: str | os.PathLike = ".",
              workers: int | None = None, scheduler: str | None = None,
              runner: Callable[[Group], list[dict]] = run_group,
              progress: Callable[[str], None] | None = None,
              status: Callable[[SweepProgress], None] | None = None,
              dashboard: str | None = None, poll_s: float = 1.0,
              where: str = "sweep spec", resume: str | None = None) -> SweepSummary:
    """Run every unfinished case of ``spec`` and write ``out``: ``cases/<id>.json`` per case as
    it finishes, ``results.csv`` (one row per case), ``summary_*.png``.

    ``workers``: processes of a local Dask cluster (default: the machine's cores; 0 runs the
    groups one by one in this process, no Dask). ``scheduler``: the address of an existing
    Dask scheduler (``tcp://host:8786``) instead. Finished cases (status ok) are skipped; failed
    ones run again. ``progress`` gets a line per finished case and notes; ``status`` a
    :class:`SweepProgress` about every ``poll_s`` seconds. ``dashboard``: the address of the
    local cluster's Dask dashboard (e.g. ``127.0.0.1:8787``; needs bokeh, ``palpate[dashboard]``);
    None: no dashboard.

    A stop signal (Ctrl-C, SIGTERM, SIGHUP) ends it after ``results.csv`` and the summary
    figures are written for the cases that finished; the signal is raised again with one
    sentence saying what finished, what is kept and the command that resumes (``resume``,
    default ``palpate sweep WHERE --out OUT``): on a :class:`palpate.errors.StopSignal` as its
    ``done`` (the CLI prints it), after Ctrl-C printed on stderr here.

    Before anything is written or submitted: every case's survey is checked as ``palpate
    simulate`` checks its own (:func:`check_plans`), ``out`` is checked and locked (one sweep
    per directory: a second is refused naming the first's process), and every worker is asked
    to import palpate and give its version (:func:`check_workers`).
    """
    out = Path(out)
    groups = expand(spec, base_dir, where=where)
    check_output_dir(out)
    with output_lock(out, tool="palpate sweep"):
        return _run_locked(spec, out, groups, workers=workers, scheduler=scheduler,
                           runner=runner, progress=progress, status=status,
                           dashboard=dashboard, poll_s=poll_s,
                           resume=resume or f"palpate sweep {where} --out {out}")


def _run_locked(spec, out: Path, groups, *, workers, scheduler, runner, progress, status,
                dashboard, poll_s, resume: str = "") -> SweepSummary:
    order = [c.id for g in groups for c in g.cases]
    kept = {}
    for p in sorted((out / CASES_DIR).glob("*.json")):
        r = _load_record(p)
        if r is not None and r.get("id") == p.stem:
            kept[r["id"]] = r
    done = {cid for cid, r in kept.items() if r.get("status") == "ok"}
    todo = [g for g in groups if any(c.id not in done for c in g.cases)]
    skipped = sum(1 for cid in order if cid in done)
    # The table starts from every kept record except the cases about to run again.
    rerun = {c.id for g in todo for c in g.cases}
    t0 = time.perf_counter()
    client = cluster = None
    in_process = workers == 0 and scheduler is None
    if todo and not in_process:
        client, cluster = connect(workers, scheduler, dashboard)  # before anything is written
    say = progress or (lambda s: None)
    tell = status or (lambda p: None)
    board = ""
    state = {"ran": 0, "failed": 0, "groups_done": 0}
    table = None
    try:
        if client is not None:
            board = dashboard_link(client, cluster, asked=dashboard is not None)
            if board:
                say(f"Dask dashboard: {board}")
            for note in check_workers(client, where="--scheduler" if cluster is None
                                      else "the local Dask cluster"):
                say(note)
        (out / CASES_DIR).mkdir(parents=True, exist_ok=True)
        table = ResultsTable(out / RESULTS_CSV, [kept[cid] for cid in sorted(
            kept, key=lambda i: order.index(i) if i in order else len(order))
            if cid not in rerun])
        say(f"{len(order)} cases ({len(groups)} surveys x {len(spec.methods)} methods): "
            f"{skipped} already finished, {len(rerun)} to run")

        def finish(records: list[dict]) -> None:
            state["groups_done"] += 1
            for r in records:
                r = _clean(r)
                _keep(out, r)
                table.add(r)
                state["ran"] += 1
                state["failed"] += r["status"] != "ok"
                tail = (f"error: {r['error'].splitlines()[0] if r['error'] else ''}"
                        if r["status"] != "ok" else
                        f"RMSE {_fmt(r['metrics']['surface']['rmse_mm'])} mm, normal error "
                        f"median {_fmt(r['metrics']['contacts']['normal_error_deg']['median'])}"
                        " deg")
                say(f"[{state['ran']}/{len(rerun)}] {r['id']} {r['row']['surface']} "
                    f"{r['row']['grid']} seed {r['row']['seed']} {r['row']['method']}: "
                    f"{r['status']}, {r['case_wall_time_s']:.1f} s; {tail}")

        def report(running: int, n_workers: int) -> None:
            elapsed = time.perf_counter() - t0
            gd = state["groups_done"]
            left = len(todo) - gd
            eta = None
            if gd:
                # Surveys run side by side: the rate so far, over the workers busy now.
                eta = elapsed / gd * left
            tell(SweepProgress(to_run=len(rerun), done=state["ran"], failed=state["failed"],
                               running=running, queued=max(left - running, 0),
                               elapsed_s=elapsed, eta_s=eta, workers=n_workers))

        seen: dict[str, float] = {}
        lost: list[str] = []
        refused: list[str] = []
        if todo and in_process:
            seen["this process"] = 0.0
            for g in todo:
                report(1, 1)
                finish(runner(g))
            report(0, 1)
        elif todo:
            run_on_cluster(client, spec, todo, runner, finish, report, say, seen, lost,
                            refused, poll_s=poll_s, t0=t0)
    except KeyboardInterrupt as stop:
        _close(client, cluster)
        client = cluster = None
        _stopped(stop, out, order, skipped, rerun, state, table, resume)
        raise
    finally:
        _close(client, cluster)
    wall = time.perf_counter() - t0
    table.finish(order)
    records = [r for r in (_load_record(out / CASES_DIR / f"{cid}.json") for cid in order)
               if r is not None]
    plots = plot_summary(out, records)
    return SweepSummary(out=out, cases=len(order), skipped=skipped, ran=state["ran"],
                        failed=state["failed"], simulations=len(todo), wall_time_s=wall,
                        workers=len(seen), plots=plots, records=records, workers_lost=lost,
                        workers_refused=refused, dashboard=board)


def _close(client, cluster) -> None:
    if client is not None:
        client.close()
    if cluster is not None:
        close_quietly(cluster)


def _stopped(stop: KeyboardInterrupt, out: Path, order: list, skipped: int, rerun: set,
             state: dict, table, resume: str) -> None:
    """A stop signal mid-sweep: ``results.csv`` and the summary figures for what finished,
    then the sentence (what finished, what is kept, the command that resumes) as the
    StopSignal's ``done``, or on stderr after Ctrl-C."""

    plots: list[str] = []
    try:
        if table is not None:
            table.finish(order)
        records = [r for r in (_load_record(out / CASES_DIR / f"{cid}.json") for cid in order)
                   if r is not None]
        plots = plot_summary(out, records)
        kept = sum(r.get("status") == "ok" for r in records)
    except Exception as error:        # the sentence still comes; say what was not written
        kept = None
        plots = [f"not the summary ({type(error).__name__}: {error})"]
    finished = (f"{state['ran']} of {len(rerun)} cases to run finished"
                + (f" ({state['failed']} failed)" if state["failed"] else "")
                + (f", {skipped} were finished before" if skipped else ""))
    what = (f"{kept} of {len(order)} cases are kept in {out}/{CASES_DIR}/" if kept is not None
            else f"the finished cases are kept in {out}/{CASES_DIR}/")
    files = ", ".join(["results.csv", *plots]) if kept else ""
    sentence = (f"{finished}; {what}" + (f" ({files} written for them)" if files else "")
                + f"; the same command resumes (finished cases are skipped): {resume}")
    if isinstance(stop, StopSignal):
        stop.done = sentence
    else:
        print(f"palpate sweep: interrupted (SIGINT); {sentence}", file=sys.stderr, flush=True)


def _fmt(v) -> str:
    try:
        return f"{float(v):.2f}"
    except (TypeError, ValueError):
        return "n/a"


