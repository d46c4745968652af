"""Benchmark of the module's calibration (issue 17): recovery on the simulated station, and the
survey's normal error with the calibration applied.

The station gets a strong hard iron (15, -10, 8) uT (a magnet in the mount) on top of its seeded
gyroscope bias; ``palpate.app.calibration.calibrate_in_simulation`` measures both with the arm's
rotation sequence (pad in the air), then the same survey runs without and with
``--calibration`` (``run_survey(calibration=...)``). ``quick``: the default surface at 3x3, a
3 s rest; full: three surfaces at 5x5, a 5 s rest. Run: ``python -m bench --only calibration``.
"""

from __future__ import annotations

import time

import numpy as np

HARD_IRON = [15.0, -10.0, 8.0]


def _scenario(name: str, grid: int):
    from palpate.diagrams.scenario import Scenario

    s = Scenario()
    s.surface.name = name
    s.survey.lines = s.survey.points = grid
    s.magnetometer.hard_iron_uT = list(HARD_IRON)
    return s


def run(quick: bool) -> list[dict]:
    from palpate.app.calibration import calibrate_in_simulation
    from palpate.app.survey_metrics import survey_metrics
    from palpate.diagrams.survey import run_survey
    from palpate.systems.sensors import STREAM_GYRO, ThreeAxisModel
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    names = ("convex_peak",) if quick else ("convex_peak", "tilted_plane", "sphere_cap")
    grid = 3 if quick else 5
    base = _scenario(names[0], grid)
    t0 = time.process_time()
    run_ = calibrate_in_simulation(base, rest_s=3.0 if quick else 5.0, dwell_s=0.5)
    cpu = time.process_time() - t0
    cal = run_.calibration
    bias = ThreeAxisModel.from_config(base.gyroscope, seed=base.seed, stream=STREAM_GYRO).bias
    rows = [
        {"name": "calibration (simulated station): hard-iron error", "unit": "uT",
         "value": float(np.linalg.norm(np.subtract(cal.magnetometer.hard_iron_uT, HARD_IRON))),
         "note": f"injected {HARD_IRON} uT; {run_.poses} poses; {cpu:.1f} s CPU"},
        {"name": "calibration (simulated station): gyroscope bias error", "unit": "rad/s",
         "value": float(np.linalg.norm(np.subtract(cal.gyro.bias_rad_s, bias))),
         "note": f"seeded bias |b| = {np.linalg.norm(bias):.4f} rad/s"},
        {"name": "calibration (simulated station): alignment residual", "unit": "deg",
         "value": cal.alignment.residual_deg, "note": "the pad's sag on its compliant joint"},
    ]
    for name in names:
        for label, calibration in (("uncalibrated", None), ("calibrated", cal)):
            scenario = _scenario(name, grid)
            result = run_survey(scenario, calibration=calibration)
            m, _ = survey_metrics(result, scenario, method=DEFAULT_METHOD)
            ne = m["contacts"]["normal_error_deg"]
            tag = f"survey {grid}x{grid} {name}, hard iron {HARD_IRON} uT, {label}"
            rows += [{"name": f"{tag}: normal error median", "value": ne["median"],
                      "unit": "deg"},
                     {"name": f"{tag}: normal error max", "value": ne["max"], "unit": "deg",
                      "note": f"{m['probes']['contacts']} contacts, "
                              f"RMSE {m['surface']['rmse_mm']:.3f} mm"}]
    return rows
