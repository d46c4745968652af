"""Sweep throughput (issue 19): cases per minute of ``palpate sweep`` with 1 and 2 workers.

The same small sweep runs twice from scratch, on a local Dask cluster of 1 and then 2 worker
processes (``palpate.app.sweep.run.run_sweep``; the wall time includes starting and stopping the
cluster). Cases: 2x2 surveys with a lower travel height and shorter dwell and moves (as
tests/test_sweep.py), 2 methods per survey (the second re-estimates the same contacts);
``quick``: 2 surfaces, else 4. The two runs' metrics must agree (a case's result depends only on
its row), which the benchmark checks. Throughput on this shared 2-core machine depends on the
load (the load average is in the notes): compare the two rows, not the absolute figures.

Run: ``python -m bench --only sweep [--quick]`` or ``python bench/bench_sweep.py [--quick]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

SURFACES = ("convex_peak", "tilted_plane", "sphere_cap", "cylinder")
OVERRIDES = {"survey.safe_height_m": 0.05, "survey.dwell_s": 0.3, "survey.move_s": 0.5}


def _spec(names):
    import json

    from palpate.app.sweep.spec import SurfaceSpec, SweepSpec, validate_spec

    return validate_spec(SweepSpec(
        surfaces=[SurfaceSpec(name=n) for n in names], grids=["2x2"], seeds=[0],
        methods=["gp", "thesis-m2"], overrides={k: json.dumps(v) for k, v in OVERRIDES.items()}))


def run(quick: bool) -> list[dict]:
    from palpate.app.sweep.run import run_sweep
    from palpate.app.sweep.table import comparable

    names = SURFACES[:2] if quick else SURFACES
    spec = _spec(names)
    rows, results, rates, cpu_rates = [], {}, {}, {}
    for workers in (1, 2):
        load0 = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="bench-sweep-") as out:
            t0 = time.perf_counter()
            s = run_sweep(spec, out, workers=workers)
            wall = time.perf_counter() - t0
        if s.failed:
            bad = next(r for r in s.records if r["status"] != "ok")
            raise RuntimeError(f"sweep case {bad['id']}: {bad['error']}")
        results[workers] = {r["id"]: comparable(r)["metrics"] for r in s.records}
        rates[workers] = s.ran / (wall / 60.0)
        sim = sum(r["simulation_wall_time_s"] for r in s.records) / len(spec.methods)
        # CPU of the worker processes per survey (the methods of a survey share its simulation:
        # the largest of its cases' CPU times, which each include the simulation).
        per_sim = {}
        for r in s.records:
            per_sim[r["sim_id"]] = max(per_sim.get(r["sim_id"], 0.0), r["case_cpu_time_s"])
        cpu = sum(per_sim.values())
        cpu_rates[workers] = s.ran / (cpu / 60.0)
        rows.append({
            "name": f"sweep {workers} worker{'s' if workers > 1 else ''}: throughput",
            "value": rates[workers], "unit": "cases/min",
            "note": f"{s.ran} cases ({s.simulations} 2x2 surveys x {len(spec.methods)} methods) "
                    f"in {wall:.0f} s wall incl. cluster start/stop; surveys took {sim:.0f} s "
                    f"wall, {cpu:.0f} s CPU ({cpu / (wall * workers):.0%} of the "
                    f"workers' wall time on CPU); load average {load0:.1f} -> "
                    f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)"})
    rows.append({"name": "sweep: cases per CPU-minute of the workers", "value": cpu_rates[1],
                 "unit": "cases/min",
                 "note": f"{cpu_rates[2]:.1f} with 2 workers (CPU time of the surveys and "
                 "their scoring in the workers): what one idle core would do, less load-bound "
                 "than the wall-clock rows"})
    same = results[1] == results[2]
    rows.append({"name": "sweep: 2 workers / 1 worker throughput", "value": rates[2] / rates[1],
                 "unit": "x", "note": "ideal 2 on 2 idle cores"})
    rows.append({"name": "sweep: identical metrics with 1 and 2 workers", "value": float(same),
                 "unit": "bool", "target": "1", "passed": bool(same)})
    return rows


def main(argv=None) -> int:
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    for r in run(quick):
        print(f"{r['name']:<50} {r['value']:>8.3g} {r['unit']:<10} {r.get('note', '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
