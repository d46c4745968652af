"""Texture exploration benchmark (thesis 5.3, issue 7).

Rows:
- classifier accuracy over B-D (target >= 0.95) and on A, per sliding speed (10 and 20 mm/s),
  on held-out noise seeds of synthetic slides: the pure excitation core (palpate.systems.texture)
  on pad trajectories along the truth curved ramp, with the station's own sensor models
  (noise, bias, LSB, range, rates), trained on seeds 1000-1002 at both speeds; the confusion
  matrix in the note;
- cross-speed: trained at one speed only, tested at the other (spatial frequency makes the
  features speed-free);
- dominant spatial frequency error against 1 / spacing (median over the test runs, barometer);
- a stress case (full runs only): micro-roughness of 0.1 mm RMS, a third of the print depth;
- the full diagram (station + texture model + slide controller) for a few runs: its accuracy
  with the same classifier, the slide's force, and its real-time factor.

- the learnt classifier of issue 18 (spatial features from the measured slide speed, fused
  channels, L2 logistic regression; palpate.app.texture.learning) against the issue's baseline
  (Welch band powers in Hz + nearest centroid) on the same recordings: trained at one speed and
  force, tested at others; one session (speed and force) held out; one recording held out;
  and the rough-print stress case.

The estimate the full-diagram slides are planned on is the GP fitted to true contacts of a 3x3
grid (the survey itself is benchmarked in bench_surface / bench_survey).
"""

from __future__ import annotations

import time

import numpy as np

SPEEDS = (0.010, 0.020)
TRAIN_SEEDS = (1000, 1001, 1002)
X_HIGH, X_LOW, Y0 = 0.17, 0.13, 0.0


def _truth_estimate(surface):
    from palpate.systems.surface_estimator import estimate_from_arrays

    xs, ys = np.meshgrid(np.linspace(0.125, 0.175, 3), np.linspace(-0.025, 0.025, 3),
                         indexing="ij")
    x, y = xs.ravel(), ys.ravel()
    p = np.column_stack([x, y, surface.height(x, y)])
    n = np.atleast_2d(surface.normal(x, y))
    n = n if n.shape == p.shape else n.T
    lines, idx = np.repeat(np.arange(3), 3), np.tile(np.arange(3), 3)
    return estimate_from_arrays(p, n, lines, idx, method="gp")


def run(quick: bool) -> list[dict]:
    from palpate.diagrams.scenario import Scenario
    from palpate.models.surfaces import get_surface
    from palpate.systems.texture import TEXTURES
    from palpate.systems.texture_features import (NearestCentroid, accuracy, confusion_matrix,
                                                  stream_spectra, synthetic_dataset,
                                                  texture_features)

    load = "machine shared and loaded while measured: timings provisional"
    surface = get_surface("curved_ramp")
    scenario = Scenario()
    scenario.surface.name = "curved_ramp"
    labels = list(TEXTURES)
    test_seeds = tuple(range(4 if quick else 12))
    kw = dict(x_start=X_HIGH, x_end=X_LOW, y0=Y0)
    t0 = time.perf_counter()
    Xtr, ytr, rtr = synthetic_dataset(surface, scenario, textures=labels, speeds_m_s=SPEEDS,
                                      seeds=TRAIN_SEEDS, **kw)
    Xte, yte, rte = synthetic_dataset(surface, scenario, textures=labels, speeds_m_s=SPEEDS,
                                      seeds=test_seeds, **kw)
    per_run = (time.perf_counter() - t0) / (len(ytr) + len(yte))
    clf = NearestCentroid().fit(Xtr, ytr)
    pred = clf.predict(Xte)
    rows = []
    for v in SPEEDS:
        sel = [i for i, r in enumerate(rte) if r[1] == v]
        yt, yp = [yte[i] for i in sel], [pred[i] for i in sel]
        C = confusion_matrix(yt, yp, labels)
        acc_bd = accuracy(yt, yp, among=("B", "C", "D"))
        rows.append({"name": f"texture_accuracy_BCD_{v * 1e3:.0f}mm_s", "value": acc_bd,
                     "unit": "fraction", "target": ">= 0.95", "passed": acc_bd >= 0.95,
                     "note": f"synthetic held-out seeds {test_seeds[0]}-{test_seeds[-1]}, "
                             f"{len(sel)} runs; confusion (rows true A-D, cols predicted) "
                             f"{C.tolist()}"})
        rows.append({"name": f"texture_accuracy_A_{v * 1e3:.0f}mm_s",
                     "value": accuracy(yt, yp, among=("A",)), "unit": "fraction",
                     "note": "3D bump texture, reported (no target)"})
    # Cross-speed generalisation.
    for v_tr, v_te in (SPEEDS, SPEEDS[::-1]):
        tr = [i for i, r in enumerate(rtr) if r[1] == v_tr]
        te = [i for i, r in enumerate(rte) if r[1] == v_te]
        c = NearestCentroid().fit(Xtr[tr], [ytr[i] for i in tr])
        p = c.predict(Xte[te])
        yt = [yte[i] for i in te]
        rows.append({"name": f"texture_accuracy_train{v_tr * 1e3:.0f}_test{v_te * 1e3:.0f}mm_s",
                     "value": accuracy(yt, p), "unit": "fraction",
                     "note": f"A-D, trained at {v_tr * 1e3:.0f} mm/s only; B-D "
                             f"{accuracy(yt, p, among=('B', 'C', 'D')):.3f}"})
    # Dominant spatial frequency vs the grating (feature index: pressure's log10 k_dominant).
    from palpate.systems.texture_features import N_BANDS

    k_dom = 10 ** Xte[:, N_BANDS]
    err = [abs(k * TEXTURES[y].spacing_m - 1.0) for k, y in zip(k_dom, yte) if y != "A"]
    rows.append({"name": "texture_k_dominant_rel_error_median", "value": float(np.median(err)),
                 "unit": "fraction", "target": "<= 0.05", "passed": float(np.median(err)) <= 0.05,
                 "note": "barometer dominant spatial frequency vs 1 / spacing, B-D test runs; "
                         f"max {max(err):.3f}"})
    if not quick:
        # Where it breaks: micro-roughness a third of the print depth (0.1 mm RMS).
        from palpate.systems.texture import ExcitationParams

        rough = ExcitationParams(roughness_m=0.1e-3)
        Xr, yr, _ = synthetic_dataset(surface, scenario, textures=labels, speeds_m_s=SPEEDS,
                                      seeds=TRAIN_SEEDS, params=rough, **kw)
        Xs, ys, _ = synthetic_dataset(surface, scenario, textures=labels, speeds_m_s=SPEEDS,
                                      seeds=test_seeds[:6], params=rough, **kw)
        pr = NearestCentroid().fit(Xr, yr).predict(Xs)
        rows.append({"name": "texture_accuracy_rough_0.1mm", "value": accuracy(ys, pr),
                     "unit": "fraction",
                     "note": f"A-D, both speeds, roughness RMS 0.1 mm (default 0.01 mm); B-D "
                             f"{accuracy(ys, pr, among=('B', 'C', 'D')):.3f}; confusion "
                             f"{confusion_matrix(ys, pr, labels).tolist()}"})
    rows.append({"name": "texture_synthetic_run_time", "value": per_run, "unit": "s/run",
                 "note": f"one synthetic 40 mm slide (model + sensor models + features); {load}"})

    rows += learnt_rows(quick)

    # The full diagram, a few runs.
    from palpate.diagrams.texture import run_texture_slide
    from palpate.systems.slide_plan import SlideConfig, plan_slide

    estimate = _truth_estimate(surface)
    cases = [("C", 0.02)] if quick else [(n, v) for v in SPEEDS for n in ("B", "C", "D")]
    yt, yp, rtf, forces = [], [], [], []
    for name, v in cases:
        plan = plan_slide(estimate, x_start=X_HIGH, x_end=X_LOW, y0=Y0,
                          config=SlideConfig(speed_m_s=v), q_start=scenario.servo.q0)
        res = run_texture_slide(scenario, plan, texture=TEXTURES[name])
        if res.phase != "DONE":
            yt.append(name)
            yp.append("stopped")
            continue
        yp.append(clf.predict(texture_features(res.streams)[None])[0])
        yt.append(name)
        rtf.append(res.sim_time_s / res.wall_time_s)
        tc, c = res.logs["sim_pad_compression_N"]
        w = (tc >= res.streams.window[0]) & (tc <= res.streams.window[1])
        forces.append((float(c[w].mean()), float(c[w].max())))
        stream_spectra(res.streams)
    acc = accuracy(yt, yp)
    rows.append({"name": "texture_full_diagram_accuracy_BCD", "value": acc, "unit": "fraction",
                 "target": ">= 0.95", "passed": acc >= 0.95,
                 "note": f"{len(cases)} simulated slides {cases}; predicted {yp}"})
    if forces:
        rows.append({"name": "texture_full_diagram_slide_force_max", "unit": "N",
                     "value": max(f[1] for f in forces), "target": "<= 3", "passed":
                     max(f[1] for f in forces) <= 3.0,
                     "note": "mean per run " + ", ".join(f"{f[0]:.2f}" for f in forces)})
        rows.append({"name": "texture_full_diagram_real_time_factor", "unit": "x",
                     "value": float(np.median(rtf)), "note": f"median over runs; {load}"})
    return rows


def learnt_rows(quick: bool) -> list[dict]:
    """Ours (palpate.app.texture.learning) vs the Welch Hz + nearest-centroid baseline."""
    import tempfile
    from pathlib import Path

    from palpate.io.recordings import list_set, read_recording
    from palpate.systems.texture import ExcitationParams
    from palpate.systems.texture_features import NearestCentroid, accuracy
    from palpate.systems.texture_learn import LogisticRegression
    from palpate.app.texture.learning import (default_feature_def, evaluate_set,
                                              recording_features)
    from palpate.app.texture.simulated import write_synthetic_set

    rows = []
    n_train, n_test = (3, 2) if quick else (6, 6)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)

        def feats(folder, fdef=None):
            items = list_set(folder)
            recs = [read_recording(i.path) for i in items]
            fdef = fdef or default_feature_def(recs)
            f = [recording_features(r, fdef) for r in recs]
            return (np.stack([x.x for x in f]), np.stack([x.x_base for x in f]),
                    [i.label for i in items], fdef)

        def cross(name, train, test, note, target=True):
            X, Xb, y, fdef = feats(train)
            T, Tb, yt, _ = feats(test, fdef)
            ours = LogisticRegression().fit(X, y).predict(T)
            base = NearestCentroid().fit(Xb, y).predict(Tb)
            bd = ("B", "C", "D")
            a_o, a_b = accuracy(yt, ours, among=bd), accuracy(yt, base, among=bd)
            row = {"name": f"texture_learnt_{name}_BCD", "value": a_o, "unit": "fraction"}
            if target:
                row.update(target=">= 0.95 and >= baseline", passed=a_o >= 0.95 and a_o >= a_b)
            rows.append({**row, "note": f"{note}; baseline (Welch Hz + nearest centroid) "
                                        f"{a_b:.3f}; A-D ours {accuracy(yt, ours):.3f} / "
                                        f"baseline {accuracy(yt, base):.3f}; {len(yt)} test "
                                        "recordings"})

        write_synthetic_set(root / "train", speeds_m_s=(0.010,), forces_N=(1.0,),
                            seeds=range(n_train))
        write_synthetic_set(root / "test", speeds_m_s=(0.016, 0.006), forces_N=(1.6, 0.6),
                            seeds=range(100, 100 + n_test // 2 + 1))
        cross("train10mm_1N_test6_16mm_0.6_1.6N", root / "train", root / "test",
              "trained at 10 mm/s, 1.0 N; tested at 6 and 16 mm/s, 0.6 and 1.6 N")
        rough = ExcitationParams(roughness_m=0.1e-3)
        write_synthetic_set(root / "rtrain", speeds_m_s=(0.010,), seeds=range(n_train),
                            params=rough)
        write_synthetic_set(root / "rtest", speeds_m_s=(0.016,), forces_N=(1.6,),
                            seeds=range(100, 100 + n_test), params=rough)
        cross("rough0.1mm_train10_test16mm", root / "rtrain", root / "rtest",
              "stress: roughness 0.1 mm RMS; trained at 10 mm/s 1 N, tested at 16 mm/s 1.6 N",
              target=False)
        for sess, v, f in (("slow_light", 0.008, 0.8), ("fast_firm", 0.018, 1.5)):
            write_synthetic_set(root / "sessions", speeds_m_s=(v,), forces_N=(f,),
                                seeds=range(10, 10 + n_train), session=sess)
        for name, folder in (("leave_session_out", root / "sessions"),
                             ("leave_recording_out", root / "train")):
            t0 = time.process_time()
            res = evaluate_set(folder)
            o, b = res["ours"]["accuracy"], res["baseline"]["accuracy"]
            rows.append({"name": f"texture_evaluate_{name}", "value": o, "unit": "fraction",
                         "target": ">= baseline", "passed": o >= b,
                         "note": f"palpate texture evaluate: {res['folds']} folds, "
                                 f"{res['recordings']} recordings; baseline {b:.3f}; recall "
                                 f"ours {res['ours']['recall']}; "
                                 f"{time.process_time() - t0:.1f} s CPU"})
    return rows
