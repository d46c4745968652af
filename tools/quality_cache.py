"""bench_quality's surveys simulated once, their quality and uncertainty evaluated many times.

The classes, the estimator's use of them and the honest std are post-processing of a survey
(:func:`palpate.app.survey_metrics.survey_metrics`); the simulation is deterministic per seed. So
while working on :mod:`palpate.systems.contact_quality` the surveys of
``bench/bench_quality.py`` (and the seed-0 5x5 surveys of ``bench/bench_survey.py``) can be
simulated once into a directory of pickled ``SurveyResult`` and evaluated against the
simulator's truth in minutes. This is a development aid, not the benchmark: the rows of
``bench/results.json`` come from ``python -m bench --only quality``. Usage::

    python tools/quality_cache.py simulate DIR [--grids 3 5] [--sets family ...]
    python tools/quality_cache.py evaluate DIR [--grids 3 5]
    python tools/quality_cache.py families DIR [--grids 3]   # the leave-one-family-out table

The generated relief meshes go to ``PALPATE_FAMILY_DIR`` (bench_quality.family_mesh_dir).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench import bench_quality as bq  # noqa: E402

SETS = {"family": bq.family_cases(), "tuning": bq.TUNING, "held-out": bq.HELD_OUT,
        "bench_survey seed 0": [(s, 0) for s in bq.SURFACES]}


def _cases(grids, sets=None):
    for set_name, cases in SETS.items():
        if sets and set_name not in sets:
            continue
        for g in grids:
            if set_name.startswith("bench_survey") and g != 5:
                continue
            for name, seed in cases:
                yield set_name, g, name, seed


def _file(out: Path, name: str, seed: int, g: int) -> Path:
    return out / f"{name.replace(' ', '_').replace(':', '-')}_{seed}_{g}.pkl"


def simulate(out: Path, grids, sets=None) -> None:
    from palpate.diagrams.survey import run_survey

    out.mkdir(parents=True, exist_ok=True)
    for set_name, g, name, seed in _cases(grids, sets):
        f = _file(out, name, seed, g)
        if f.exists():
            continue
        t0 = time.time()
        res = run_survey(bq.scenario(name, g, seed))
        f.write_bytes(pickle.dumps(res))
        print(f"{set_name} {g}x{g} {name} seed {seed}: {time.time() - t0:.0f} s", flush=True)


def evaluate(out: Path, grids, sets=None) -> None:
    from palpate.app.survey_metrics import survey_metrics

    tot: dict = {}
    for set_name, g, name, seed in _cases(grids, sets):
        f = _file(out, name, seed, g)
        if not f.exists():
            print(f"{set_name} {g}x{g} {name} seed {seed}: not simulated", flush=True)
            continue
        m, _ = survey_metrics(pickle.loads(f.read_bytes()), bq.scenario(name, g, seed),
                              method="gp")
        err = np.asarray(m["contacts"]["normal_error_deg"].get("per_contact", []), float)
        cls = np.asarray(m["contacts"]["quality"]["per_contact"])
        t = tot.setdefault((set_name, g), np.zeros(4, int))
        t += [np.sum(err > 5), np.sum((err > 5) & (cls != "ok")), np.sum(err < 2),
              np.sum((err < 2) & (cls == "ok"))]
        u = m["uncertainty"] or {}
        print(f"{set_name} {g}x{g} {name} seed {seed}: RMSE {m['surface']['rmse_mm']:.3f} mm, "
              f"ratio {m['surface_rmse_ratio_to_true_contacts']:.2f}, within 2/3 std "
              f"{u.get('within_2std')}/{u.get('within_3std')} over "
              f"{u.get('supported_fraction', 0):.2f} supported; > 5 deg left ok "
              f"{[round(e, 1) for e, c in zip(err, cls) if e > 5 and c == 'ok']}; < 2 deg "
              f"not ok {[f'{e:.1f} {c}' for e, c in zip(err, cls) if e < 2 and c != 'ok']}",
              flush=True)
    for (set_name, g), (n5, f5, n2, o2) in tot.items():
        print(f"== {set_name} {g}x{g}: > 5 deg flagged not ok {f5}/{n5}, < 2 deg ok {o2}/{n2}")


def families(out: Path, grids, sets=None) -> None:
    """Score every cached survey of the generated families (and, as unseen checks, of the
    other sets) with the shipped classifier; print the leave-one-family-out table
    (bench_quality.leave_family_out) and the unseen sets' bad / good figures."""
    import json

    scored: dict = {}
    unseen: dict = {}
    for set_name, g, name, seed in _cases(grids, sets):
        f = _file(out, name, seed, g)
        if not f.exists():
            continue
        memo = f.with_suffix(".scored.json")
        if memo.exists() and memo.stat().st_mtime > f.stat().st_mtime:
            r = json.loads(memo.read_text())
        else:
            res = pickle.loads(f.read_bytes())
            if not res.contacts:
                continue
            r = bq.score(res, bq.scenario(name, g, seed))
            memo.write_text(json.dumps(r))
        if "bad" not in r:
            continue
        if set_name == "family":
            scored.setdefault(f"{name.split(':')[0]} {g}x{g}", []).append(r)
        else:
            unseen.setdefault(f"{set_name} {g}x{g}", []).append(r)
    print("| family | surveys | bad flagged (LOFO) | good ok (LOFO) | gain mm/deg^2, ratio "
          "| shipped: bad flagged | shipped: good ok |")
    print("|---|---|---|---|---|---|---|")
    for r in bq.leave_family_out(scored):
        print(f"| {r['family']} | {r['surveys']} | {r['bad_flagged']}/{r['bad']} | "
              f"{r['good_ok']}/{r['good']} | {r['gain_mm_per_deg2']:.3f}, {r['ratio']:.2f} | "
              f"{r['shipped_bad_flagged']}/{r['bad']} | {r['shipped_good_ok']}/{r['good']} |")
    for k, runs in unseen.items():
        from palpate.systems.contact_quality import QualityConfig

        flag, bad, good = bq._flags(runs, QualityConfig().press_tilt_gain_m_per_deg2,
                                    QualityConfig().press_soft_ratio)
        q = np.where(flag, "not ok", "ok")         # the shipped press rule
        cov = [r["uncertainty"] or {} for r in runs]
        w2 = [c.get("within_2std") for c in cov if c.get("within_2std") is not None]
        w3 = [c.get("within_3std") for c in cov if c.get("within_3std") is not None]
        print(f"unseen {k}: {len(runs)} surveys; bad flagged {np.sum((q != 'ok') & bad)}/"
              f"{bad.sum()}, good ok {np.sum((q == 'ok') & good)}/{good.sum()}; within 2 std "
              f"worst {min(w2) if w2 else None}, within 3 std mean "
              f"{np.mean(w3) if w3 else None}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("simulate", "evaluate", "families"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--grids", type=int, nargs="+", default=list(bq.GRIDS))
    ap.add_argument("--sets", nargs="+", choices=list(SETS), default=None)
    a = ap.parse_args(argv)
    {"simulate": simulate, "evaluate": evaluate, "families": families}[a.what](
        a.dir, a.grids, a.sets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
