"""Madgwick fusion: update rate of our core against ``ahrs`` and x-io's ``imufusion`` on the same
real data (BROAD trial 02, bundled excerpt), and the orientation error against BROAD's optical
ground truth, next to BROAD's published Madgwick figures.

Rates are MARG (9-axis) updates per second, best of a few runs, measured in one process:
- ours: :func:`palpate.systems.madgwick.fuse` over the recording (numba-compiled scalar loop;
  the one-time compilation is excluded, it is cached on disk);
- ours, streaming: one :meth:`Madgwick.update` call per sample from Python (what a caller without
  a recording pays; no target);
- ``ahrs.filters.Madgwick.updateMARG`` called per sample (pure numpy, no batch API with an initial
  state for MARG);
- ``imufusion.Ahrs.update`` called per sample (C; x-io's Fusion, a different algorithm; no batch
  API, so a Python call per sample is part of its cost as it is for any Python user).
Targets (issue 2): ours >= 20x ahrs and >= 1/4 of imufusion.

End to end (issue 37): ``palpate fuse`` on the whole bundled trial written as an IMU CSV (44,015
samples, 9 significant digits, 5 MB) against ``bench/ahrs_fuse_loop.py`` (the 20-line loop a
user writes with ahrs: numpy's loadtxt, updateMARG per sample, savetxt), each a fresh process;
CPU time (user + sys of the child, so the machine's load distorts it less than wall time),
best of a few runs. One warm-up ``palpate fuse`` first (it builds the compiled kernels into the
user's cache on a new machine: 10-30 s once, not counted). Target >= 20x.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from palpate.systems import broad, madgwick

BETA = 0.1
# BROAD's published per-trial Madgwick figures for trial 02 at beta = 0.1 (x-io C code with the
# factor-2 magnetic-reference error, dlaidig/broad example_code/out/results_madgwick.mat):
BROAD_TRIAL02 = {"total_rmse_deg": 1.543, "heading_rmse_deg": 1.332, "inclination_rmse_deg": 0.779}


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _rates(trial: broad.BroadTrial, quick: bool) -> dict:
    repeats = 2 if quick else 5
    k0 = int(40 * trial.rate_hz)  # the movement phase (no exactly-zero gyroscope samples)
    w, a, m = trial.w_S[k0:], trial.a_S[k0:], trial.m_S[k0:]
    q0 = madgwick.initial_orientation(trial.a_S[k0 - 1], trial.m_S[k0 - 1])
    rate = trial.rate_hz

    madgwick.fuse(w[:10], a[:10], m[:10], rate_hz=rate, beta=BETA)  # load the compiled kernel
    n_ours = len(w)
    t_ours = _best(lambda: madgwick.fuse(w, a, m, rate_hz=rate, beta=BETA, q0_NS=q0), repeats)
    t_ours6 = _best(lambda: madgwick.fuse(w, a, None, rate_hz=rate, beta=BETA, q0_NS=q0), repeats)

    n_stream = 5000 if quick else 20000
    def stream():
        f = madgwick.Madgwick(rate_hz=rate, beta=BETA, q_NS=q0)
        for k in range(n_stream):
            f.update(w[k], a[k], m[k])
    t_stream = _best(stream, repeats)

    from ahrs.filters import Madgwick as AhrsMadgwick
    n_ahrs = 2000 if quick else 8000
    ref = AhrsMadgwick(frequency=rate, gain=BETA)
    def run_ahrs():
        q = q0.copy()
        for k in range(n_ahrs):
            q = ref.updateMARG(q, w[k], a[k], m[k])
    t_ahrs = _best(run_ahrs, 1 if quick else 2)

    import imufusion
    gyro_dps = [np.ascontiguousarray(r) for r in np.degrees(w)]
    accel_g = [np.ascontiguousarray(r) for r in a / 9.80665]
    mag = [np.ascontiguousarray(r) for r in m]
    def run_imufusion():
        f = imufusion.Ahrs()
        f.set_sample_period(1.0 / rate)
        update = f.update
        for g_k, a_k, m_k in zip(gyro_dps, accel_g, mag):
            update(g_k, a_k, m_k)
    t_imufusion = _best(run_imufusion, repeats)

    return {"ours": n_ours / t_ours, "ours6": n_ours / t_ours6, "stream": n_stream / t_stream,
            "ahrs": n_ahrs / t_ahrs, "imufusion": len(w) / t_imufusion}


def _errors(trial: broad.BroadTrial) -> dict:
    def rmse(result, six):
        return broad.rmse_deg(broad.nwu_to_optical(result.q_NS), trial.q_OS, trial.movement,
                              align_heading=six)

    kw = dict(rate_hz=trial.rate_hz, beta=BETA)
    bias = madgwick.gyro_bias_from_still(trial.w_S[:int(10 * trial.rate_hz)])
    return {
        "9axis": rmse(madgwick.fuse(trial.w_S, trial.a_S, trial.m_S, **kw), False),
        "6axis": rmse(madgwick.fuse(trial.w_S, trial.a_S, None, **kw), True),
        "9axis_still": rmse(madgwick.fuse(trial.w_S, trial.a_S, trial.m_S, w_bias0_S=bias, **kw),
                            False),
        "6axis_still": rmse(madgwick.fuse(trial.w_S, trial.a_S, None, w_bias0_S=bias, **kw),
                            True),
    }


def _child_cpu_s(argv: list[str]) -> float:
    """CPU time [s] (user + sys) of one child process running ``argv``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def end_to_end(trial: broad.BroadTrial, quick: bool) -> dict:
    """CPU seconds of ``palpate fuse`` and of the ahrs loop on the trial as a CSV file."""
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "broad02.csv"
        t = np.arange(len(trial.w_S)) / trial.rate_hz
        np.savetxt(csv, np.column_stack([t, trial.a_S, trial.w_S, trial.m_S]), fmt="%.9g",
                   delimiter=",", header="t,ax,ay,az,gx,gy,gz,mx,my,mz", comments="")
        rate = f"{trial.rate_hz:.6f}"
        fuse = [sys.executable, "-m", "palpate", "fuse", str(csv), "--rate", rate, "--out",
                str(Path(tmp) / "q.csv")]
        loop = [sys.executable, str(Path(__file__).with_name("ahrs_fuse_loop.py")), str(csv),
                rate, str(Path(tmp) / "q_ahrs.csv")]
        _child_cpu_s(fuse)  # warm-up: builds the compiled kernels on a new machine
        ours = min(_child_cpu_s(fuse) for _ in range(2 if quick else 5))
        ahrs = min(_child_cpu_s(loop) for _ in range(1 if quick else 2))
    return {"ours": ours, "ahrs": ahrs, "n": len(trial.w_S), "load": os.getloadavg()[0]}


def run(quick: bool) -> list[dict]:
    trial = broad.load_trial_02()
    e2e = end_to_end(trial, quick)
    r = _rates(trial, quick)
    load = "provisional: machine shared and loaded while measured"
    rows = [
        {"name": "fusion_ours_marg_rate", "value": r["ours"], "unit": "updates/s",
         "note": f"madgwick.fuse, numba-compiled, 9-axis; {load}"},
        {"name": "fusion_ours_imu_rate", "value": r["ours6"], "unit": "updates/s",
         "note": "madgwick.fuse, 6-axis"},
        {"name": "fusion_ours_streaming_rate", "value": r["stream"], "unit": "updates/s",
         "note": "one Madgwick.update call per sample from Python, 9-axis"},
        {"name": "fusion_ahrs_marg_rate", "value": r["ahrs"], "unit": "updates/s",
         "note": "ahrs.filters.Madgwick.updateMARG per sample"},
        {"name": "fusion_imufusion_rate", "value": r["imufusion"], "unit": "updates/s",
         "note": "imufusion.Ahrs.update per sample (x-io Fusion, C)"},
    ]
    vs_ahrs = r["ours"] / r["ahrs"]
    vs_imufusion = r["ours"] / r["imufusion"]
    rows += [
        {"name": "fusion_speedup_vs_ahrs", "value": vs_ahrs, "unit": "x", "target": ">= 20",
         "passed": bool(vs_ahrs >= 20.0), "note": "ours / ahrs, same data, same run"},
        {"name": "fusion_ratio_vs_imufusion", "value": vs_imufusion, "unit": "x",
         "target": ">= 0.25", "passed": bool(vs_imufusion >= 0.25),
         "note": "ours / imufusion, same data, same run"},
    ]
    ratio = e2e["ahrs"] / e2e["ours"]
    where = (f"{e2e['n']} samples of BROAD trial 02 as a 5 MB CSV; CPU (user+sys) of a fresh "
             f"process, best of runs; load average {e2e['load']:.1f}")
    rows += [
        {"name": "fuse_end_to_end_cpu", "value": e2e["ours"], "unit": "s",
         "note": f"palpate fuse IMU.csv --rate R --out Q.csv; {where}"},
        {"name": "fuse_ahrs_loop_end_to_end_cpu", "value": e2e["ahrs"], "unit": "s",
         "note": f"bench/ahrs_fuse_loop.py (loadtxt, updateMARG per sample, savetxt); {where}"},
        {"name": "fuse_end_to_end_speedup_vs_ahrs", "value": ratio, "unit": "x",
         "target": ">= 20", "passed": bool(ratio >= 20.0),
         "note": "ahrs loop / palpate fuse, CPU, same file, same run (issue 37)"},
    ]
    errors = _errors(trial)
    for key, label in (("9axis", "9-axis"), ("6axis", "6-axis, constant heading offset removed"),
                       ("9axis_still", "9-axis, 10 s still-period bias calibration"),
                       ("6axis_still", "6-axis, 10 s still calibration, heading offset removed")):
        for metric in ("total", "heading", "inclination"):
            value = errors[key][f"{metric}_rmse_deg"]
            note = f"BROAD trial 02, beta {BETA}, zeta 0, {label}"
            if key == "9axis":
                published = BROAD_TRIAL02[f"{metric}_rmse_deg"]
                note += (f"; BROAD published {published} (x-io code, factor-2 magnetic reference "
                         f"bug): we differ by {value - published:+.3f}")
            rows.append({"name": f"fusion_{key}_{metric}_rmse", "value": value, "unit": "deg",
                         "note": note})
    return rows
