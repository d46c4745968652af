"""``palpate sweep``: many simulated surveys from one spec, in parallel on Dask.

    palpate sweep SPEC.yaml [--out DIR] [--workers N | --scheduler ADDRESS] [--dashboard]

The spec (docs/sweep.md, palpate/app/sweep/) names surfaces, grids, seeds, estimators and
scenario overrides; every combination is a case. Every case's survey is checked as ``palpate
simulate`` checks its own, DIR is locked (one sweep per directory) and every worker is asked for
palpate and its version before any case is submitted. Cases run on a local Dask cluster of N
single-threaded worker processes (default: one per core) or on an existing scheduler
(``tcp://host:8786``). DIR gets ``cases/<id>.json`` per finished case (a rerun skips them),
``results.csv`` (one row per case: every metric of the survey report and the wall time) and
``summary_errors.png``. Progress (cases done and failed, surveys running and queued, elapsed,
ETA) is one live line on a terminal, plain lines otherwise.
"""

from __future__ import annotations

import argparse
import sys

from palpate.errors import input_error

DEFAULT_OUT = "out/sweep"
DEFAULT_DASHBOARD = "127.0.0.1:8787"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run many simulated surveys (surfaces x grids x seeds x methods) on Dask",
        description=__doc__.splitlines()[0])
    p.add_argument("spec", help="sweep spec YAML (docs/sweep.md)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output directory (default %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local cluster (default: one per core; "
                        "0: run in this process, no Dask)")
    g.add_argument("--scheduler", default=None,
                   help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (its "
                        "dashboard's link is printed when it serves one)")
    p.add_argument("--dashboard", action="store_true",
                   help=f"serve the local cluster's Dask dashboard at {DEFAULT_DASHBOARD} and "
                        "print its link (needs bokeh >= 3.1: python -m pip install 'bokeh>=3.1' in "
                        "palpate's environment)")
    p.add_argument("--dashboard-address", default=None, metavar="HOST:PORT",
                   help="the dashboard's address instead (implies --dashboard)")
    p.add_argument("--quiet", action="store_true",
                   help="no line per finished case and no progress lines (a terminal keeps "
                        "its live progress line)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.app.sweep.cluster import check_dashboard_available
    from palpate.app.sweep.progress import ProgressPrinter
    from palpate.app.sweep.run import run_sweep
    from palpate.app.sweep.spec import load_spec

    if args.workers is not None and args.workers < 0:
        raise input_error(f"{args.workers} is negative", where="--workers",
                          fix="give a number of worker processes >= 1 (0: in this process)")
    from palpate.outputs import claim_output_dir

    # Before any case runs: writable, not the spec, not another command's (a deploy's) directory.
    claim_output_dir(args.out, command="palpate sweep", inputs=[args.spec])
    dashboard = args.dashboard_address or (DEFAULT_DASHBOARD if args.dashboard else None)
    if dashboard is not None:
        if args.scheduler is not None or args.workers == 0:
            raise input_error("a dashboard is served by the sweep's own local cluster only",
                              where="--dashboard",
                              fix="drop --dashboard (an existing scheduler's own dashboard is "
                                  "printed when it has one) or give --workers N >= 1")
        check_dashboard_available()
    spec, base_dir = load_spec(args.spec)
    printer = ProgressPrinter(sys.stderr, cases=not args.quiet)
    show_status = printer.tty or not args.quiet
    import shlex

    resume = " ".join(["palpate sweep", shlex.quote(args.spec), "--out", shlex.quote(args.out)]
                      + (["--workers", str(args.workers)] if args.workers is not None else [])
                      + (["--scheduler", args.scheduler] if args.scheduler else []))
    try:
        s = run_sweep(spec, args.out, base_dir=base_dir, workers=args.workers,
                      scheduler=args.scheduler, progress=printer.message,
                      status=printer.status if show_status else None,
                      dashboard=dashboard, where=args.spec, resume=resume)
    except KeyboardInterrupt as stop:
        from palpate.errors import StopSignal

        if isinstance(stop, StopSignal):
            raise                 # the CLI prints "stopped by SIGTERM; <what run_sweep said>"
        return 130                # Ctrl-C: run_sweep said what finished and how to resume
    finally:
        printer.close()
    rate = (s.ran / (s.wall_time_s / 60.0)) if s.ran and s.wall_time_s > 0 else 0.0
    lost = (f", {len(s.workers_lost)} lost ({', '.join(s.workers_lost)})"
            if s.workers_lost else ", none lost")
    refused = (f", {len(s.workers_refused)} refused ({', '.join(s.workers_refused)})"
               if s.workers_refused else "")
    where = "in this process" if args.workers == 0 and args.scheduler is None else \
        f"on {s.workers} worker(s){lost}{refused}"
    print(f"sweep {args.spec}: {s.cases} cases, {s.skipped} already finished, {s.ran} run "
          f"({s.simulations} surveys) {where} in {s.wall_time_s:.0f} s "
          f"({rate:.1f} cases/min), {s.failed} failed -> {args.out}/ (results.csv, cases/, "
          f"{', '.join(s.plots) or 'no plots'})")
    return 1 if s.failed else 0
