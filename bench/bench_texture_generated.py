"""Texture learning on recordings with real-sensor statistics (issue 28).

Every set is written by palpate.app.texture.generator (ten textures: gratings, roughness of several
characteristic lengths, mixtures; vibration at 200 Hz to 3 kHz, pressure at 100 Hz, positions at
150 Hz; 23-27 mm/s with ripple and wander; per-trial force and gain) and read back through the
CSV path, as ``palpate texture evaluate`` reads a converted public set.

Rows:
- held-out accuracy (leave one recording out) of the learnt, cross-validation-selected model
  and of the Welch + nearest-centroid baseline on the same folds, per vibration rate; a set of
  two vibration sensors; a set slid at 20-50 mm/s (the baseline's bands are in Hz);
- ``unknown``: trained on nine textures (two thirds of their trials), classify the other third
  (known: unknown rate, target <= 0.05) and every trial of the tenth (rejected, target >= 0.8),
  each texture left out in turn (full run: three of them, 21 trials each);
- ``palpate texture evaluate`` of 500 recordings (50 per texture, 2.2 kHz) as a subprocess:
  wall time (target <= 30 s) and peak memory (target <= 300 MB). Full run only.
"""

from __future__ import annotations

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


def _unknown_rows(root: Path, quick: bool) -> list[dict]:
    from palpate.app.texture.generator import SensorSpec, ten_textures, write_generated_set
    from palpate.app.texture.learning import UNKNOWN, classify_files, train_model
    from palpate.app.texture.model import save_model

    textures = ten_textures()
    trials = 9 if quick else 21
    d = root / "unknown"
    write_generated_set(d, trials=trials, sensor=SensorSpec(rate_hz=2200.0), seed=7)
    known_unknown, rejected, notes = [], [], []
    for left in ((4,) if quick else (0, 5, 9)):
        tr = root / f"train_without_{left}"
        test_known = []
        for i, tex in enumerate(textures):
            files = sorted((d / tex.name).glob("*.csv"))
            if i == left:
                continue
            (tr / tex.name).mkdir(parents=True, exist_ok=True)
            cut = 2 * len(files) // 3
            for f in files[:cut]:
                shutil.copy(f, tr / tex.name / f.name)
            test_known += files[cut:]
        model = train_model(tr)
        save_model(model, root / "m.json")
        res_k = classify_files(root / "m.json", test_known)
        res_u = classify_files(root / "m.json", sorted((d / textures[left].name).glob("*.csv")))
        known_unknown.append(np.mean([r["label"] == UNKNOWN for r in res_k]))
        rejected.append(np.mean([r["label"] == UNKNOWN for r in res_u]))
        right = np.mean([r["label"] == Path(r["file"]).parent.name for r in res_k])
        notes.append(f"{textures[left].name}: known unknown {known_unknown[-1]:.3f}, "
                     f"known right {right:.3f}, unseen rejected {rejected[-1]:.3f} "
                     f"(thr {model['unknown']['threshold']:.3f}, novelty "
                     f"{model['unknown']['novelty_radii']:.2f})")
        shutil.rmtree(tr, ignore_errors=True)
    ku, rj = float(np.mean(known_unknown)), float(np.mean(rejected))
    return [{"name": "texture_generated_unknown_on_known", "value": ku, "unit": "fraction",
             "target": "<= 0.05", "passed": ku <= 0.05, "note": "; ".join(notes)},
            {"name": "texture_generated_unseen_rejected", "value": rj, "unit": "fraction",
             "target": ">= 0.8", "passed": rj >= 0.8,
             "note": f"worst {min(rejected):.3f}; trained on 9 textures x {2 * trials // 3}"}]


def _evaluate_500_rows(root: Path) -> list[dict]:
    d = _set(root, "five_hundred", rate=2200.0, trials=50, seed=11)
    out = root / "eval500"
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "palpate", "texture", "evaluate", str(d),
                           "--out", str(out)], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    mb = max(peak, before) / 1024.0
    lines = [x for x in proc.stdout.splitlines() if "accuracy" in x]
    return [{"name": "texture_evaluate_500_time", "value": dt, "unit": "s",
             "target": "<= 30", "passed": proc.returncode == 0 and dt <= 30.0,
             "note": f"10 textures x 50 at 2.2 kHz; {'; '.join(lines)}; {LOAD}"},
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
