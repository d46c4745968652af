"""``palpate sweep``: many simulated surveys from one spec, in parallel on Dask.

    palpate sweep SPEC.yaml [--out DIR] [--workers N | --scheduler ADDRESS]

The spec (docs/sweep.md, palpate/sweep.py) names surfaces, grids, seeds, estimators and
scenario overrides; every combination is a case. Cases run on a local Dask cluster of N
single-threaded worker processes (default: one per core) or on an existing scheduler
(``tcp://host:8786``). DIR gets ``cases/<id>.json`` per finished case (a rerun skips them),
``results.csv`` (one row per case: every metric of the survey report and the wall time) and
``summary_errors.png``.
"""

from __future__ import annotations

import argparse
import sys

from palpate.errors import input_error

DEFAULT_OUT = "out/sweep"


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
                   help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--quiet", action="store_true", help="no line per finished case")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.sweep import load_spec, run_sweep

    if args.workers is not None and args.workers < 0:
        raise input_error(f"{args.workers} is negative", where="--workers",
                          fix="give a number of worker processes >= 1 (0: in this process)")
    from palpate.fileio import claim_output_dir

    # Before any case runs: writable, not the spec, not another command's (a deploy's) directory.
    claim_output_dir(args.out, command="palpate sweep", inputs=[args.spec])
    spec, base_dir = load_spec(args.spec)
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    s = run_sweep(spec, args.out, base_dir=base_dir, workers=args.workers,
                  scheduler=args.scheduler, progress=say, where=args.spec)
    rate = (s.ran / (s.wall_time_s / 60.0)) if s.ran and s.wall_time_s > 0 else 0.0
    print(f"sweep {args.spec}: {s.cases} cases, {s.skipped} already finished, {s.ran} run "
          f"({s.simulations} surveys) on {s.workers} worker(s) in {s.wall_time_s:.0f} s "
          f"({rate:.1f} cases/min), {s.failed} failed -> {args.out}/ (results.csv, cases/, "
          f"{', '.join(s.plots) or 'no plots'})")
    return 1 if s.failed else 0
