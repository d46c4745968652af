"""The pinned outputs of the default survey (``palpate simulate`` with no options), and how to
regenerate them when the survey's behaviour changes on purpose.

    python -m tests.pin_default_survey            # compare the current code with the pin
    python -m tests.pin_default_survey --update   # rewrite tests/data/default_survey_pin.json

(run from the repository root). ``tests/test_default_survey_pin.py`` runs the comparison in the
suite. What is pinned: every contact's line, index, ``p_W`` [m] and ``n_W`` (pad-face point and
outward unit normal in frame W), ``t`` [s], ``settle_s`` [s] and quality class, and the
estimate's summary metrics of ``report/metrics.json`` (surface RMSE/max/bias [mm], normal and
position errors [deg, mm], probe counts, simulated time).

Tolerances (:data:`TOLERANCES`): the simulation is deterministic (every random source is
seeded), but bit-identical floats may not hold across CPUs and BLAS builds (fused multiply-add,
another summation order in the GP fit). A refactor that changes nothing physical moves the
numbers by last bits only (~1e-16 relative); the smallest physical effect the survey resolves
is ~1e-5 m (a tick of the servos is 1.5e-3 rad, 0.3 mm at the tip; the barometer's noise is
0.1 kPa). The tolerances, 1e-9 m, 1e-9 (unit-vector components, ~1e-9 rad), 1e-9 s and 1e-6 mm
/ 1e-7 deg for the metrics, sit four orders of magnitude above rounding noise and four below
anything a change of behaviour could produce, so the test fails on any real change and on none
that is only arithmetic order. A contact time is a multiple of the controller's period, so a
changed ``t`` means a changed run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

PIN = Path(__file__).resolve().parent / "data" / "default_survey_pin.json"

TOLERANCES = {"p_W": 1e-9, "n_W": 1e-9, "t": 1e-9, "settle_s": 1e-9, "mm": 1e-6, "deg": 1e-7,
              "s": 1e-9}
"""Absolute tolerances: [m] for p_W, [-] for the unit normal n_W, [s] for times, [mm] and
[deg] for the metrics named ``*_mm`` / ``*_deg`` (see the module docstring for why)."""

# (path into metrics.json, unit key of TOLERANCES or None for an exact value)
METRICS = (
    (("surface_name",), None), (("seed",), None), (("method",), None),
    (("complete",), None), (("final_phase",), None),
    (("probes", "planned"), None), (("probes", "contacts"), None), (("probes", "misses"), None),
    (("sim_time_s",), "s"),
    (("surface", "rmse_mm"), "mm"), (("surface", "max_mm"), "mm"),
    (("surface", "bias_mm"), "mm"), (("surface", "coverage"), "mm"),
    (("contacts", "normal_error_deg", "median"), "deg"),
    (("contacts", "normal_error_deg", "mean"), "deg"),
    (("contacts", "normal_error_deg", "max"), "deg"),
    (("contacts", "position_error_mm", "median"), "mm"),
    (("contacts", "position_error_mm", "max"), "mm"),
    (("contacts", "tangent_plane_distance_mm", "median"), "mm"),
    (("contacts", "tangent_plane_distance_mm", "max"), "mm"),
    (("contacts", "quality", "counts"), None),
    (("max_contact_force_N",), "mm"),
)
"""The summary metrics pinned. ``max_contact_force_N`` and ``coverage`` use the 1e-6 bound of
the millimetre metrics (a force in N and a fraction: far below any physical change too)."""


def run_default_survey() -> dict:
    """Run the default scenario as ``palpate simulate`` does (default grid, seed, method; its
    placement and checks), writing into a temporary directory; returns the pinned values."""
    from palpate.app.preflight import check_survey_size, prepare_simulation
    from palpate.app.survey import simulate_survey
    from palpate.diagrams.scenario import load_scenario, validate
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    scenario = load_scenario(None)
    validate(scenario, where="scenario")
    prepare_simulation(scenario, place=None, rpy_given=False, region_given=False,
                       safe_given=False, where_region="scenario survey.region",
                       where_scenario="scenario", log=lambda line: None)
    check_survey_size(scenario, DEFAULT_METHOD, where="scenario survey.lines/points")
    with tempfile.TemporaryDirectory() as tmp:
        result, metrics = simulate_survey(scenario=scenario, out=Path(tmp) / "out",
                                          method=DEFAULT_METHOD)
    quality = metrics["contacts"]["quality"]["per_contact"]
    contacts = [{"line": int(c.line), "index": int(c.index),
                 "p_W": [float(v) for v in c.p_W], "n_W": [float(v) for v in c.n_W],
                 "t": float(c.t), "settle_s": float(c.settle_s), "quality": str(q)}
                for c, q in zip(result.contacts, quality, strict=True)]
    pinned = {}
    for path, _ in METRICS:
        value = metrics
        for key in path:
            value = value[key]
        pinned[".".join(path)] = value
    return {"contacts": contacts, "metrics": pinned}


def _close(a, b, tol: float) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return abs(float(a) - float(b)) <= tol


def differences(pin: dict, now: dict) -> list[str]:
    """What differs between the pinned and the current outputs beyond :data:`TOLERANCES`
    (empty when they agree)."""
    out = []
    if len(pin["contacts"]) != len(now["contacts"]):
        return [f"{len(now['contacts'])} contacts, pinned {len(pin['contacts'])}"]
    for k, (a, b) in enumerate(zip(pin["contacts"], now["contacts"])):
        where = f"contact {k} (line {a['line']}, index {a['index']})"
        for key in ("line", "index", "quality"):
            if a[key] != b[key]:
                out.append(f"{where}: {key} {b[key]!r}, pinned {a[key]!r}")
        for key in ("p_W", "n_W"):
            for i, (x, y) in enumerate(zip(a[key], b[key])):
                if not _close(x, y, TOLERANCES[key]):
                    out.append(f"{where}: {key}[{i}] {y!r}, pinned {x!r} "
                               f"(tolerance {TOLERANCES[key]:g})")
        for key in ("t", "settle_s"):
            if not _close(a[key], b[key], TOLERANCES[key]):
                out.append(f"{where}: {key} {b[key]!r}, pinned {a[key]!r}")
    for path, unit in METRICS:
        key = ".".join(path)
        a, b = pin["metrics"].get(key), now["metrics"].get(key)
        same = (a == b) if unit is None else _close(a, b, TOLERANCES[unit])
        if not same:
            out.append(f"metrics {key}: {b!r}, pinned {a!r}"
                       + (f" (tolerance {TOLERANCES[unit]:g})" if unit else ""))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", action="store_true",
                        help=f"rewrite the pin ({PIN.name}) from the current code")
    args = parser.parse_args(argv)
    now = run_default_survey()
    if args.update:
        PIN.parent.mkdir(parents=True, exist_ok=True)
        PIN.write_text(json.dumps(now, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {PIN}: {len(now['contacts'])} contacts")
        return 0
    diff = differences(json.loads(PIN.read_text(encoding="utf-8")), now)
    for line in diff:
        print(line)
    print("default survey matches the pin" if not diff else f"{len(diff)} differences")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
