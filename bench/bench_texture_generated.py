"""Texture learning on recordings with real-sensor statistics (issue 28).

Every set is written by palpate.app.texture.generator (ten textures: gratings, roughness of several
characteristic lengths, mixtures; vibration at 200 Hz to 3 kHz, pressure at 100 Hz, positions at
150 Hz; 23-27 mm/s with ripple and wander; per-trial force and gain) and read back through the
CSV path, as ``palpate texture evaluate`` reads a converted public set.

Rows:
- held-out accuracy (leave one recording out) of the learnt, cross-validation-selected model
  and of the Welch + nearest-centroid baseline on the same folds, per vibration rate; a set of
  two vibration sensors; a set slid at 20-50 mm/s (the baseline's bands are in Hz);
- ``unknown``: trained on all textures but one (two thirds of their trials), classify the
  other third (known: unknown rate, target <= 0.05) and every trial of the left-out one
  (rejected, target >= 0.8), each texture left out in turn, 21 trials each: on the design set
  (three textures left out) and on three held-out sets nothing was chosen on (other seeds,
  rates 250 Hz to 2.8 kHz, an accelerometer's three axes or two sensors, 20-50 mm/s, and a
  family of fabrics and sandpapers; every texture left out);
- ``palpate texture evaluate`` of 500 recordings (50 per texture, 2.2 kHz) as a subprocess:
  wall time (target <= 30 s), CPU time, peak memory (target <= 300 MB) and the load average.
  Full run only.
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

LOAD = "machine shared by eight engineers and loaded while measured: timings provisional"


def _set(root: Path, name: str, *, rate: float, trials: int, seed: int, **kw) -> Path:
    from palpate.app.texture.generator import SensorSpec, TrialSpec, write_generated_set

    out = root / name
    sensor = SensorSpec(rate_hz=rate, **({"vibration": kw["vibration"]}
                                         if "vibration" in kw else {}))
    trial = TrialSpec(**({"speed_m_s": kw["speed"]} if "speed" in kw else {}))
    write_generated_set(out, trials=trials, sensor=sensor, trial=trial, seed=seed)
    return out


def _accuracy_rows(root: Path, quick: bool) -> list[dict]:
    from palpate.app.texture.generator import VibrationChannel
    from palpate.app.texture.learning import evaluate_set

    trials = 10 if quick else 20
    cases = [("2200Hz", dict(rate=2200.0))] if quick else [
        ("200Hz", dict(rate=200.0)), ("1000Hz", dict(rate=1000.0)),
        ("2200Hz", dict(rate=2200.0)), ("3000Hz", dict(rate=3000.0)),
        ("2200Hz_two_vibration_sensors", dict(rate=2200.0, vibration=(
            VibrationChannel("vibration_1_V"),
            VibrationChannel("vibration_2_V", f_n_hz=900.0, zeta=0.5, gain=0.01)))),
        ("2200Hz_20_to_50mm_s", dict(rate=2200.0, speed=(0.020, 0.050)))]
    rows = []
    for seed, (name, kw) in enumerate(cases):
        d = _set(root, name, trials=trials, seed=100 + seed, **kw)
        t0 = time.perf_counter()
        res = evaluate_set(d)
        dt = time.perf_counter() - t0
        ours, base = res["ours"]["accuracy"], res["baseline"]["accuracy"]
        ch = res["selection"]["chosen"]
        rows.append({"name": f"texture_generated_{name}_learnt", "value": ours,
                     "unit": "fraction", "target": ">= baseline, >= 0.95",
                     "passed": ours >= base and ours >= 0.95,
                     "note": f"10 textures x {trials}, leave one recording out; chosen {ch}; "
                             f"evaluate {dt:.1f} s; {LOAD}"})
        rows.append({"name": f"texture_generated_{name}_baseline", "value": base,
                     "unit": "fraction", "target": "reported (about 0.9 by design)",
                     "passed": True, "note": "Welch Hz band powers + nearest centroid, same "
                                             "folds"})
        shutil.rmtree(d, ignore_errors=True)
    return rows


#: An accelerometer's three axes (one group: their PSDs are summed), for a held-out sensor.
def _accelerometer():
    from palpate.app.texture.generator import VibrationChannel

    kw = dict(noise=0.02, lsb=0.005, hum=0.0, drift=0.05)
    return (VibrationChannel("ax_S_mps2", f_n_hz=420.0, zeta=0.3, gain=1.0, **kw),
            VibrationChannel("ay_S_mps2", f_n_hz=480.0, zeta=0.3, gain=0.8, **kw),
            VibrationChannel("az_S_mps2", f_n_hz=300.0, zeta=0.4, gain=1.5, **kw))


def _unknown_sets(quick: bool) -> list[tuple]:
    """(name, textures, sensor, trial, seed, left-out indices, design?). The design set is the
    one the method was chosen on (with two more: 500 Hz with two sensors, seed 101, and 3 kHz
    at 20-50 mm/s, seed 202); the held-out sets (other seeds, rates, sensors, speeds and a
    material family nothing was tuned on) were run once, after the method was fixed."""
    from palpate.app.texture.generator import (SensorSpec, TrialSpec, VibrationChannel,
                                               fabric_textures, ten_textures)

    if quick:
        return [("design_2200Hz", ten_textures(), SensorSpec(rate_hz=2200.0), TrialSpec(), 7,
                 (4,), True)]
    two = (VibrationChannel("vibration_1_V", f_n_hz=500.0),
           VibrationChannel("vibration_2_V", f_n_hz=1100.0, zeta=0.5, gain=0.01))
    return [
        ("design_2200Hz", ten_textures(), SensorSpec(rate_hz=2200.0), TrialSpec(), 7,
         (0, 5, 9), True),
        ("heldout_1500Hz_accelerometer_30_45mm_s", ten_textures(),
         SensorSpec(rate_hz=1500.0, vibration=_accelerometer()),
         TrialSpec(speed_m_s=(0.030, 0.045)), 404, tuple(range(10)), False),
        ("heldout_250Hz_20_30mm_s", ten_textures(),
         SensorSpec(rate_hz=250.0, vibration=(VibrationChannel(f_n_hz=110.0, zeta=0.3),)),
         TrialSpec(speed_m_s=(0.020, 0.030)), 505, tuple(range(10)), False),
        ("heldout_fabrics_2800Hz_two_sensors_20_50mm_s", fabric_textures(),
         SensorSpec(rate_hz=2800.0, vibration=two), TrialSpec(speed_m_s=(0.020, 0.050)), 606,
         tuple(range(6)), False)]


def _unknown_rows(root: Path, quick: bool) -> list[dict]:
    """Per set: trained on all textures but one (two thirds of their trials), classify the
    other third (known: the unknown rate) and every trial of the left-out one (unseen: the
    rejected rate), each listed texture left out in turn."""
    from palpate.app.texture.generator import write_generated_set
    from palpate.app.texture.learning import UNKNOWN, classify_files, train_model
    from palpate.app.texture.model import save_model

    trials = 9 if quick else 21
    rows, held_k, held_u = [], [], []
    for name, textures, sensor, trial, seed, lefts, design in _unknown_sets(quick):
        d = root / f"unknown_{name}"
        write_generated_set(d, textures=textures, trials=trials, sensor=sensor, trial=trial,
                            seed=seed)
        known_unknown, rejected, notes = [], [], []
        for left in lefts:
            tr = root / f"train_without_{left}"
            test_known = []
            for i, tex in enumerate(textures):
                if i == left:
                    continue
                files = sorted((d / tex.name).glob("*.csv"))
                (tr / tex.name).mkdir(parents=True, exist_ok=True)
                cut = 2 * len(files) // 3
                for f in files[:cut]:
                    shutil.copy(f, tr / tex.name / f.name)
                test_known += files[cut:]
            model = train_model(tr)
            save_model(model, root / "m.json")
            res_k = classify_files(root / "m.json", test_known)
            res_u = classify_files(root / "m.json", sorted((d / textures[left].name)
                                                            .glob("*.csv")))
            known_unknown.append(np.mean([r["label"] == UNKNOWN for r in res_k]))
            rejected.append(np.mean([r["label"] == UNKNOWN for r in res_u]))
            right = np.mean([r["label"] == Path(r["file"]).parent.name for r in res_k])
            notes.append(f"{textures[left].name}: known unknown {known_unknown[-1]:.3f}, "
                         f"right {right:.3f}, unseen rejected {rejected[-1]:.3f} (novelty "
                         f"limit {model['unknown']['novelty_limit'] or math.inf:.2f}, "
                         f"confidence floor {model['unknown']['threshold']:.3f})")
            shutil.rmtree(tr, ignore_errors=True)
        shutil.rmtree(d, ignore_errors=True)
        ku, rj = float(np.mean(known_unknown)), float(np.mean(rejected))
        kind = "design set (the method was chosen on it)" if design else "held-out set"
        rows += [{"name": f"texture_generated_unknown_on_known_{name}", "value": ku,
                  "unit": "fraction", "target": "<= 0.05", "passed": ku <= 0.05,
                  "note": f"{kind}; worst {max(known_unknown):.3f}; " + "; ".join(notes)},
                 {"name": f"texture_generated_unseen_rejected_{name}", "value": rj,
                  "unit": "fraction", "target": ">= 0.8", "passed": rj >= 0.8,
                  "note": f"{kind}; worst {min(rejected):.3f}; trained on "
                          f"{len(textures) - 1} textures x {2 * trials // 3}"}]
        if not design:
            held_k += known_unknown
            held_u += rejected
    if held_k:
        ku, rj = float(np.mean(held_k)), float(np.mean(held_u))
        rows += [{"name": "texture_generated_unknown_on_known_heldout", "value": ku,
                  "unit": "fraction", "target": "<= 0.05", "passed": ku <= 0.05,
                  "note": f"mean over the {len(held_k)} left-out cases of the held-out sets"},
                 {"name": "texture_generated_unseen_rejected_heldout", "value": rj,
                  "unit": "fraction", "target": ">= 0.8", "passed": rj >= 0.8,
                  "note": f"mean over the {len(held_u)} left-out cases of the held-out sets; "
                          f"worst {min(held_u):.3f}"}]
    return rows


def _evaluate_500_rows(root: Path) -> list[dict]:
    d = _set(root, "five_hundred", rate=2200.0, trials=50, seed=11)
    out = root / "eval500"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "palpate", "texture", "evaluate", str(d),
                           "--out", str(out)], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    load = max(load, os.getloadavg()[0])
    mb = max(after.ru_maxrss, before.ru_maxrss) / 1024.0
    lines = [x for x in proc.stdout.splitlines() if "accuracy" in x]
    return [{"name": "texture_evaluate_500_time", "value": dt, "unit": "s",
             "target": "<= 30", "passed": proc.returncode == 0 and dt <= 30.0,
             "note": f"10 textures x 50 at 2.2 kHz; {'; '.join(lines)}; CPU time "
                     f"{cpu:.1f} s; 1-min load average up to {load:.1f} on "
                     f"{os.cpu_count()} cores; {LOAD}"},
            {"name": "texture_evaluate_500_cpu_time", "value": cpu, "unit": "s",
             "target": "reported (the wall time on an unloaded core)", "passed": True,
             "note": "user + system time of the evaluate subprocess"},
            {"name": "texture_evaluate_500_memory", "value": mb, "unit": "MB",
             "target": "<= 300", "passed": proc.returncode == 0 and mb <= 300.0,
             "note": "peak RSS of the evaluate subprocess"}]


def run(quick: bool) -> list[dict]:
    root = Path(tempfile.mkdtemp(prefix="bench_texture_generated_"))
    try:
        rows = _accuracy_rows(root, quick) + _unknown_rows(root, quick)
        if not quick:
            rows += _evaluate_500_rows(root)
        return rows
    finally:
        shutil.rmtree(root, ignore_errors=True)
