"""Start-up of the command line: wall time of ``palpate --help`` and ``palpate CMD --help``.

Each figure is the median of 5 runs of a fresh interpreter (``python -m palpate ...``, what the
``palpate`` script does), so it counts Python's own start-up, the imports the command line
needs and argparse. Issue 27's targets: ``palpate --help`` and ``palpate fuse --help`` <= 0.5 s.
The other commands' help is listed for information (no target): a command whose module imports
Drake or the estimators at its top level shows up here.

Timing on a shared 2-core machine is noisy: rerun on a quiet one for figures to quote.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

#: (command line after ``palpate``, target [s] or None)
CASES = [(["--help"], 0.5), (["fuse", "--help"], 0.5)]
OTHERS = ["arm", "calibrate", "deploy", "estimate", "module", "simulate", "sweep", "texture"]


def wall_s(argv: list[str], repeats: int = 5) -> float:
    """Median wall time [s] of ``python -m palpate ARGV`` over ``repeats`` fresh processes."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "palpate", *argv], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(quick: bool) -> list[dict]:
    rows = []
    cases = CASES + ([] if quick else [([name, "--help"], None) for name in OTHERS])
    for argv, target in cases:
        value = wall_s(argv)
        row = {"name": f"palpate {' '.join(argv)} (median of 5)", "value": value, "unit": "s",
               "note": "fresh interpreter each run"}
        if target is not None:
            row["target"] = f"<= {target}"
            row["passed"] = bool(value <= target)
        rows.append(row)
    return rows


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r)
