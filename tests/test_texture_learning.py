"""Texture recordings as data, the spatial features and the classifier learnt from them, the
train/classify/evaluate commands, and the printable plates (issue 18)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from palpate.cli import main
from palpate.errors import InputError
from palpate.io.recordings import list_set, read_recording, write_recording
from palpate.systems.texture import TEXTURES
from palpate.systems.texture_learn import (FeatureDef, LogisticRegression, arc_length,
                                           channel_groups, slide_features, spatial_spectra)
from palpate.app.texture.learning import (classify_files, evaluate_set, recording_features,
                                          train_model)
from palpate.app.texture.model import load_model
from palpate.app.texture.simulated import write_synthetic_set


def _line_recording(path, *, speed, spacing, rate=100.0, n_s=6.0, ripple=0.0, seed=0,
                    amp=1.0, lead_s=0.5, positions=True):
    """A recording of a pad at rest for lead_s, then sliding along x at ``speed`` [m/s] (with a
    relative sinusoidal speed ripple) over a grating of ``spacing`` [m] that shows in the
    pressure as amp * cos(2 pi s / spacing), plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, lead_s + n_s + lead_s, 1.0 / rate)
    tau = np.clip(t - lead_s, 0.0, n_s)
    s = speed * tau + ripple * speed / (2 * np.pi * 0.7) * (1 - np.cos(2 * np.pi * 0.7 * tau))
    cols = {"pressure_kPa": 100.0 + amp * np.cos(2 * np.pi * s / spacing)
            + 0.01 * rng.standard_normal(t.size),
            "az_S_mps2": 9.8 + 0.5 * amp * np.sin(2 * np.pi * s / spacing)
            + 0.01 * rng.standard_normal(t.size),
            "x_E_m": 0.15 + s, "y_E_m": np.zeros_like(s), "z_E_m": np.full_like(s, 0.05)}
    if not positions:
        moving = (t > lead_s) & (t < lead_s + n_s)
        t, cols = t[moving], {k: v[moving] for k, v in cols.items() if not k.endswith("_E_m")}
    return write_recording(path, t, cols)


# ---- recordings ----------------------------------------------------------------------------------
def test_recording_round_trip_and_resampling(tmp_path):
    p = _line_recording(tmp_path / "r.csv", speed=0.01, spacing=2e-3)
    rec = read_recording(p)
    assert rec.channels == ["pressure_kPa", "az_S_mps2"] and rec.has_positions
    assert rec.rate_hz == pytest.approx(100.0, rel=1e-6)
    t, X, pos = rec.resampled(["az_S_mps2"], 50.0)
    assert np.median(np.diff(t)) == pytest.approx(0.02, rel=1e-9)
    # Linear interpolation of the samples: at a kept sample instant the value is the sample.
    assert X[10, 0] == pytest.approx(rec.columns["az_S_mps2"][20], abs=1e-8)
    assert pos.shape == (t.size, 3)
    with pytest.raises(InputError, match="has no column gx_S_radps"):
        rec.resampled(["gx_S_radps"], 50.0)


@pytest.mark.parametrize("text, where", [
    ("time,a\n" + "0,1\n" * 20, "line 1 column 1"),
    ("t_s,a,a\n" + "0,1,2\n", "line 1 column 3"),
    ("t_s,a\n0,1\n0.01,x\n", "line 3 column 2"),
    ("t_s,a\n0,1\n0.01,nan\n", "line 3 column 2"),
    ("t_s,a\n0,1\n0.01,2,3\n", "line 3"),
    ("t_s,a\n0,1\n0,2\n", "line 3 column 1"),
    ("t_s,a,x_E_m\n" + "".join(f"{i * 0.01},1,0\n" for i in range(20)), "line 1"),
    ("t_s,a\n" + "".join(f"{i * 0.01},1\n" for i in range(5)), "holds 5 rows"),
])
def test_bad_recordings_name_file_line_and_column(tmp_path, text, where):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        read_recording(p)
    assert str(p) in str(e.value) and where in str(e.value)
    assert ";" in str(e.value)          # the fix follows


def test_a_labelled_set_and_its_groups(tmp_path):
    for lab in ("B", "C"):
        for k in range(2):
            _line_recording(tmp_path / "flat" / lab / f"{k}.csv", speed=0.01, spacing=2e-3)
            _line_recording(tmp_path / "sess" / lab / f"day{k}" / "a.csv", speed=0.01,
                            spacing=2e-3)
    flat = list_set(tmp_path / "flat")
    assert [i.label for i in flat] == ["B", "B", "C", "C"]
    assert len({i.group for i in flat}) == 4                 # one recording per fold
    sess = list_set(tmp_path / "sess")
    assert sorted({i.group for i in sess}) == ["day0", "day1"]
    (tmp_path / "one" / "B").mkdir(parents=True)
    _line_recording(tmp_path / "one" / "B" / "x.csv", speed=0.01, spacing=2e-3)
    with pytest.raises(InputError, match="at least two labels"):
        list_set(tmp_path / "one")
    (tmp_path / "one" / "C").mkdir()
    with pytest.raises(InputError, match="holds no .csv"):
        list_set(tmp_path / "one")
    with pytest.raises(InputError, match="is not a directory"):
        list_set(tmp_path / "none")


# ---- features ------------------------------------------------------------------------------------
def test_channel_groups_join_the_axes_of_a_sensor():
    g = channel_groups(["ax_S_mps2", "ay_S_mps2", "az_S_mps2", "pressure_kPa", "tx_raw"])
    assert g == [("a*_S_mps2", [0, 1, 2]), ("pressure_kPa", [3]), ("tx_raw", [4])]


def test_arc_length_follows_quantised_positions():
    # Positions stepping by 0.38 mm (one servo tick at the arm's reach), moving at 10 mm/s.
    t = np.arange(0, 4, 0.01)
    x = np.round(0.01 * t / 0.38e-3) * 0.38e-3
    s = arc_length(t, np.column_stack([x, 0 * x, 0 * x]))
    assert (s[-1] - s[0]) == pytest.approx(0.04, abs=0.001)
    assert np.all(np.diff(s) >= 0)


@pytest.mark.parametrize("speed, ripple", [(0.005, 0.0), (0.012, 0.1), (0.02, 0.05)])
def test_spatial_spectrum_peaks_at_the_grating_whatever_the_speed(tmp_path, speed, ripple):
    spacing = 1.25e-3
    rec = read_recording(_line_recording(tmp_path / "r.csv", speed=speed, spacing=spacing,
                                         ripple=ripple, n_s=0.06 / speed))
    fdef = FeatureDef(channels=("pressure_kPa", "az_S_mps2"), rate_hz=100.0)
    t, X, p = rec.resampled(fdef.channels, fdef.rate_hz)
    spectra, v = spatial_spectra(t, X, arc_length(t, p), fdef)
    assert v == pytest.approx(speed, rel=0.05)
    k, P = spectra["pressure_kPa"]
    band = (k > 150) & (k < 1250)
    # The Welch resolution along the path is 1 / 25 mm = 40 /m.
    assert k[band][np.argmax(P[band])] == pytest.approx(1 / spacing, abs=40.0)


def test_features_do_not_depend_on_speed_or_gain(tmp_path):
    fdef = FeatureDef(channels=("pressure_kPa", "az_S_mps2"), rate_hz=100.0)

    def feats(speed, amp, seed):
        rec = read_recording(_line_recording(tmp_path / f"{speed}_{amp}.csv", speed=speed,
                                             spacing=2e-3, amp=amp, n_s=0.06 / speed,
                                             seed=seed))
        return recording_features(rec, fdef).x

    a, b = feats(0.008, 1.0, 1), feats(0.018, 3.0, 2)
    c = feats(0.008, 1.0, 3)
    # Across speed x 2.25 and gain x 3 the features differ no more than between two noise seeds
    # (times 3: the noise is relatively smaller at the higher gain).
    assert np.linalg.norm(a - b) < 3 * np.linalg.norm(a - c) + 0.05
    assert len(a) == len(fdef.feature_names())


def test_logistic_regression_fits_probabilities_and_round_trips():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0]], float)
    X = np.vstack([c + rng.standard_normal((40, 3)) for c in centres])
    y = [lab for lab in "abc" for _ in range(40)]
    m = LogisticRegression(1e-3).fit(X, y)
    P = m.predict_proba(X)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=1e-12)
    # Bayes error of these unit Gaussians 3 apart is about 10 %; the fit reaches near it.
    assert np.mean(np.array(m.predict(X)) == np.array(y)) > 0.85
    # At the optimum the gradient of the penalised loss vanishes: class-mean residuals match.
    Z = (X - m.mean_) / m.scale_
    Y = np.eye(3)[[ "abc".index(c) for c in y]]
    grad = (P - Y).T @ Z / len(y) + m.l2 * m.W_
    assert np.abs(grad).max() < 1e-5
    m2 = LogisticRegression.from_json(json.loads(json.dumps(m.to_json())))
    np.testing.assert_allclose(m2.predict_proba(X), P, rtol=1e-12)


# ---- the targets on simulated sets -------------------------------------------------------
@pytest.fixture(scope="module")
def sim_sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets")
    write_synthetic_set(root / "train", speeds_m_s=(0.01,), forces_N=(1.0,), seeds=(0, 1, 2, 3))
    write_synthetic_set(root / "test", speeds_m_s=(0.016, 0.006), forces_N=(1.6, 0.6),
                        seeds=(100, 101))
    # Sessions = speed and force: holding a session out tests at an unseen speed and force.
    write_synthetic_set(root / "sessions", speeds_m_s=(0.008,), forces_N=(0.8,),
                        seeds=(10, 11, 12), session="slow_light")
    write_synthetic_set(root / "sessions", speeds_m_s=(0.018,), forces_N=(1.5,),
                        seeds=(20, 21, 22), session="fast_firm")
    return root


@pytest.mark.slow
def test_trained_at_one_speed_and_force_classifies_another(sim_sets, tmp_path, capsys):
    model_path = tmp_path / "model.json"
    assert main(["texture", "train", str(sim_sets / "train"), "--out", str(model_path)]) == 0
    model, fdef, _ = load_model(model_path)
    assert model["labels"] == ["A", "B", "C", "D"] and model["counts"] == {
        "A": 4, "B": 4, "C": 4, "D": 4}
    assert model["speed_m_s"]["median"] == pytest.approx(0.010, rel=0.02)
    assert model["rate_hz"] == 100.0 and "pressure_kPa" in model["channels"]
    assert len(model["feature_names"]) == len(model["classifier"]["mean"])
    files = sorted((sim_sets / "test").rglob("*.csv"))
    res = classify_files(model_path, files)
    truth = [Path(r["file"]).parent.name for r in res]
    # The best label; `unknown` is calibrated for the training set's own speed and force.
    bd = [r["best"] == t for r, t in zip(res, truth) if t in "BCD"]
    assert len(bd) == 3 * 2 * 2 * 2 and np.mean(bd) >= 0.95
    assert all(r["label"] in (r["best"], "unknown") for r in res)
    # Through the command: one line per file with the label and confidence.
    assert main(["texture", "classify", str(model_path), *map(str, files[:2])]) == 0
    out = capsys.readouterr().out.splitlines()[-2:]
    assert all("confidence" in line for line in out)


@pytest.mark.slow
def test_unknown_below_the_threshold(sim_sets, tmp_path):
    model = train_model(sim_sets / "train")
    from palpate.app.texture.model import save_model

    save_model(model, tmp_path / "m.json")
    files = sorted((sim_sets / "test").rglob("*.csv"))[:6]
    res = classify_files(tmp_path / "m.json", files)
    thr = float(np.median([r["confidence"] for r in res]))
    for r in classify_files(tmp_path / "m.json", files, threshold=thr, novelty=math.inf):
        assert (r["label"] == "unknown") == (r["confidence"] < thr)
        assert r["label"] in ("unknown", r["best"])


@pytest.mark.slow
def test_a_texture_never_trained_is_unknown(tmp_path):
    """A linear model labels a texture it never saw with confidence; the novelty check (the
    whitened distance to the nearest known texture, its limit calibrated at training) says
    unknown instead, while a trained texture at another speed stays known."""
    from palpate.app.texture.model import save_model

    write_synthetic_set(tmp_path / "train", textures=("B", "C", "D"), seeds=range(4))
    write_synthetic_set(tmp_path / "probe", textures=("A", "C"), speeds_m_s=(0.015,),
                        seeds=(50, 51, 52))
    model = train_model(tmp_path / "train")
    save_model(model, tmp_path / "m.json")
    files = sorted((tmp_path / "probe").rglob("*.csv"))
    # Measured: the calibrated limit 13.6; A 27.7-37.9, C at the other speed 7.3-12.8.
    res = classify_files(tmp_path / "m.json", files)
    labels = {t: [r["label"] for r in res if Path(r["file"]).parent.name == t] for t in "AC"}
    assert labels == {"A": ["unknown"] * 3, "C": ["C"] * 3}
    assert all(r["novelty"] > model["unknown"]["novelty_limit"] for r in res
               if Path(r["file"]).parent.name == "A")
    # Without the novelty limit the distance is still reported, and the confident linear
    # model names A as one of the textures it knows.
    plain = classify_files(tmp_path / "m.json", files, novelty=math.inf)
    assert [r["novelty"] for r in plain] == pytest.approx([r["novelty"] for r in res])
    assert all(r["label"] in "BCD" and r["confidence"] > 0.7 for r in plain)


@pytest.mark.slow
def test_evaluate_by_session_beats_the_welch_nearest_centroid_baseline(sim_sets, tmp_path,
                                                                       capsys):
    out = tmp_path / "eval"
    assert main(["texture", "evaluate", str(sim_sets / "sessions"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "held out by session: 2 folds, 24 recordings" in printed
    res = json.loads((out / "evaluate.json").read_text())
    assert res["grouping"] == "session"
    ours, base = res["ours"], res["baseline"]
    assert ours["accuracy"] >= base["accuracy"]
    assert np.mean([ours["recall"][c] for c in "BCD"]) >= 0.95
    assert np.sum(ours["confusion"]) == 24
    assert (out / "confusion.png").stat().st_size > 10000
    # Recording-out on a set of one speed: both do well; ours at least the baseline.
    res2 = evaluate_set(sim_sets / "train")
    assert res2["grouping"] == "recording" and res2["folds"] == 16
    assert res2["ours"]["accuracy"] >= res2["baseline"]["accuracy"]


def test_train_errors_name_the_file_and_the_option(tmp_path, capsys):
    for lab in ("B", "C"):
        _line_recording(tmp_path / "set" / lab / "a.csv", speed=0.01, spacing=2e-3)
    bad = tmp_path / "set" / "C" / "b.csv"
    bad.write_text("t_s,pressure_kPa\n0,1\n0.01,oops\n")
    assert main(["texture", "train", str(tmp_path / "set"), "--out",
                 str(tmp_path / "m.json")]) == 2
    assert f"{bad} line 3 column 2: pressure_kPa is 'oops'" in capsys.readouterr().err
    bad.unlink()
    assert main(["texture", "train", str(tmp_path / "set"), "--out", str(tmp_path / "m.json"),
                 "--channels", "gx_S_radps"]) == 2
    assert "--channels: gx_S_radps is not in every recording" in capsys.readouterr().err
    assert main(["texture", "train", str(tmp_path / "set"), "--out", str(tmp_path / "m.json"),
                 "--threshold", "2"]) == 2
    assert not (tmp_path / "m.json").exists()
    (tmp_path / "junk.json").write_text("{}")
    assert main(["texture", "classify", str(tmp_path / "junk.json"),
                 str(tmp_path / "set" / "B" / "a.csv")]) == 2
    assert "is not a texture model" in capsys.readouterr().err
    no_pos = tmp_path / "np.csv"
    write_recording(no_pos, np.arange(40) * 0.01, {"pressure_kPa": np.ones(40)})
    fdef = FeatureDef(channels=("pressure_kPa",), rate_hz=100.0)
    with pytest.raises(InputError, match="has no x_E_m, y_E_m, z_E_m"):
        recording_features(read_recording(no_pos), fdef)


def test_slide_features_need_a_slide():
    t = np.arange(0, 3, 0.01)
    fdef = FeatureDef(channels=("p",), rate_hz=100.0)
    with pytest.raises(ValueError, match="does not move"):
        slide_features(t, np.ones((t.size, 1)), np.zeros(t.size), fdef)


# ---- plates --------------------------------------------------------------------------------------
def _closed_and_volume(tri):
    """(every edge used exactly once each way, enclosed volume) of a triangle soup (T, 3, 3)."""
    key = lambda p: tuple(np.round(p, 5))  # noqa: E731
    directed = {}
    for a, b, c in tri:
        for u, v in ((a, b), (b, c), (c, a)):
            e = (key(u), key(v))
            directed[e] = directed.get(e, 0) + 1
    closed = all(n == 1 and directed.get((e[1], e[0]), 0) == 1 for e, n in directed.items())
    vol = np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6
    return closed, vol


def test_plates_are_closed_solids_with_the_texture_parameters(tmp_path, capsys):
    from palpate.app.plates import PlateSpec, height_field, read_stl

    assert main(["texture", "plates", "--out", str(tmp_path), "--texture", "B,D"]) == 0
    meta = json.loads((tmp_path / "plates.json").read_text())
    spec = PlateSpec()
    for name in ("B", "D"):
        tex = TEXTURES[name]
        assert meta["textures"][name]["spacing_m"] == tex.spacing_m     # one source of truth
        tri, normals = read_stl((tmp_path / f"plate_{name}.stl").read_bytes())
        closed, vol = _closed_and_volume(tri)
        assert closed
        # Base plus ridges (duty x depth over the area) [mm^3]; rounding keeps the ridge area.
        area = spec.length_m * spec.width_m * 1e6
        expect = area * (spec.base_m + tex.duty * tex.depth_m) * 1e3
        assert vol == pytest.approx(expect, rel=2e-3)
        # The ridges repeat at the texture's spacing.
        x, _, z = height_field(tex, spec)
        top = z[:, 0] > spec.base_m + 0.5 * tex.depth_m
        rises = x[1:][top[1:] & ~top[:-1]]
        assert np.median(np.diff(rises)) == pytest.approx(tex.spacing_m, abs=spec.resolution_m)
    assert not (tmp_path / "plate_A.stl").exists()


@pytest.mark.slow
def test_plate_A_holds_its_bumps(tmp_path):
    from palpate.app.plates import PlateSpec, height_field, plate_mesh

    spec = PlateSpec(length_m=0.012, width_m=0.010)
    tex = TEXTURES["A"]
    x, y, z = height_field(tex, spec)
    verts, tris = plate_mesh(x, y, z)
    closed, vol = _closed_and_volume(verts[tris])
    assert closed
    # Each bump adds 2 pi sigma^2 depth; the lattice holds about area / pitch^2 of them.
    per_bump = 2 * math.pi * tex.bump_sigma_m ** 2 * tex.depth_m
    n_bumps = (vol - spec.length_m * spec.width_m * spec.base_m) / per_bump
    assert n_bumps == pytest.approx(spec.length_m * spec.width_m / tex.spacing_m ** 2, rel=0.25)
    assert z.max() == pytest.approx(spec.base_m + tex.depth_m, abs=0.2 * tex.depth_m)


def test_recordings_without_positions_train_at_a_given_speed(tmp_path, capsys):
    """Recordings of a sensor that was not on our arm (no x_E, y_E, z_E): the slide speed they
    were made at is given; the gratings are told apart by their spatial frequency."""
    for lab, spacing in (("coarse", 2e-3), ("fine", 1.25e-3)):
        for seed in range(3):
            _line_recording(tmp_path / "set" / lab / f"{seed}.csv", speed=0.02, spacing=spacing,
                            n_s=3.0, seed=seed, positions=False)
    model = tmp_path / "m.json"
    assert main(["texture", "train", str(tmp_path / "set"), "--out", str(model)]) == 2
    assert "or give --speed MM_S" in capsys.readouterr().err
    assert main(["texture", "train", str(tmp_path / "set"), "--out", str(model),
                 "--speed", "20"]) == 0
    assert json.loads(model.read_text())["features"]["assumed_speed_m_s"] == pytest.approx(0.02)
    probe = _line_recording(tmp_path / "probe.csv", speed=0.02, spacing=1.25e-3, n_s=3.0,
                            seed=9, positions=False)
    (res,) = classify_files(model, [probe])
    assert res["label"] == "fine"


def test_textures_printed_on_the_thesis_ramp(tmp_path, capsys):
    from palpate.models.surfaces import get_surface
    from palpate.app.plates import read_stl

    assert main(["texture", "plates", "--out", str(tmp_path), "--texture", "C",
                 "--surface", "curved_ramp"]) == 0
    ramp = get_surface("curved_ramp")
    tri, _ = read_stl((tmp_path / "curved_ramp_C.stl").read_bytes())
    closed, vol = _closed_and_volume(tri)
    assert closed
    x0, y0, x1, y1 = ramp.region
    xs, ys = np.meshgrid(np.linspace(x0, x1, 401), np.linspace(y0, y1, 101), indexing="ij")
    area = (x1 - x0) * (y1 - y0)
    tex = TEXTURES["C"]
    expect = (float(np.mean(ramp.height(xs.ravel(), ys.ravel()))) + tex.duty * tex.depth_m) \
        * area * 1e9
    assert vol == pytest.approx(expect, rel=5e-3)
    meta = json.loads((tmp_path / "plates.json").read_text())
    assert meta["surface"]["name"] == "curved_ramp"
    assert main(["texture", "plates", "--out", str(tmp_path / "x"), "--surface", "nope"]) == 2
    assert "unknown surface 'nope'" in capsys.readouterr().err


def test_a_bad_plate_texture_writes_nothing(tmp_path, capsys):
    assert main(["texture", "plates", "--out", str(tmp_path / "p"), "--texture", "B,E"]) == 2
    assert "no texture named 'E'" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ---- issue 28: recordings with real-sensor statistics ------------------------------------------
def _generated(rate, texture=0, trial=0, seed=0, **kw):
    from palpate.app.texture.generator import (SensorSpec, TrialSpec, generate_trial, ten_textures,
                                           trial_rng)

    tex = ten_textures()[texture]
    return tex, generate_trial(tex, SensorSpec(rate_hz=rate), TrialSpec(**kw),
                               trial_rng(seed, texture, trial))


def test_generated_recordings_have_the_statistics_of_the_sensor():
    """Rows at the vibration rate, pressure and positions held from their own rates, the slide
    speed in its range, a grating's line at 1 / spacing in space, and reproducible by seed."""
    from palpate.systems.texture_learn import arc_length, effective_rate, slide_spectra

    tex, (t, cols, info) = _generated(2200.0)
    assert 1.0 / np.median(np.diff(t)) == pytest.approx(2200.0, rel=1e-9)
    assert effective_rate(cols["pressure_kPa"][:, None], 2200.0) == pytest.approx(100, rel=0.05)
    assert effective_rate(cols["x_E_m"][:, None], 2200.0) == pytest.approx(150, rel=0.05)
    assert 0.023 <= info["speed_m_s"] <= 0.027 and 0.8 <= info["force_N"] <= 1.25
    p = np.column_stack([cols[c] for c in ("x_E_m", "y_E_m", "z_E_m")])
    sp = slide_spectra(t, cols["vibration_V"][:, None], arc_length(t, p), ["vibration_V"])
    # Within 5 % of the nominal speed (ripple and wander average out over the slide).
    assert sp.speed_m_s == pytest.approx(info["speed_m_s"], rel=0.05)
    k, P = sp.spatial["vibration_V"]
    spacing = tex.gratings[0].spacing_m
    band = (k > 0.5 / spacing) & (k < 1.6 / spacing)      # around the fundamental
    assert k[band][np.argmax(P[band])] == pytest.approx(1 / spacing, rel=0.05)
    _, (t2, cols2, _) = _generated(2200.0)
    _, (_, cols3, _) = _generated(2200.0, trial=1)
    assert np.array_equal(cols["vibration_V"], cols2["vibration_V"])
    assert not np.array_equal(cols["vibration_V"][:1000], cols3["vibration_V"][:1000])


@pytest.mark.parametrize("rate", [200.0, 2200.0])
def test_the_band_follows_the_rate_and_the_speed(tmp_path, rate):
    """Each channel's upper band limit is 0.45 x its own rate over the fastest slide speed: the
    vibration's grows with the row rate, the 100 Hz pressure's does not."""
    from palpate.app.texture.generator import SensorSpec, ten_textures, write_generated_set
    from palpate.app.texture.learning import adaptive_feature_def, set_spectra

    files = write_generated_set(tmp_path, textures=ten_textures()[:2], trials=1,
                                sensor=SensorSpec(rate_hz=rate))
    spectra = set_spectra(files, ["vibration_V", "pressure_kPa"])
    fdef = adaptive_feature_def(spectra, ["vibration_V", "pressure_kPa"])
    kmax = dict(fdef.group_k_max_per_m)
    v95 = max(sp.speed_p95_m_s for sp in spectra)
    assert 0.024 < v95 < 0.032
    assert kmax["vibration_V"] == pytest.approx(0.45 * rate / v95, rel=0.01)
    assert kmax["pressure_kPa"] == pytest.approx(0.45 * 100.0 / v95, rel=0.06)
    assert fdef.edges("vibration_V")[-1] == pytest.approx(kmax["vibration_V"])


@pytest.mark.slow
def test_selection_is_never_worse_than_the_baseline_and_unknown_is_calibrated(tmp_path,
                                                                                capsys):
    """Trained on four generated textures: the chosen model's cross-validated accuracy is at
    least the baseline's on the same folds, the model file says what was chosen; held-out
    recordings of the known textures are rarely unknown, an unseen texture mostly is. (The
    unseen one is a grating under roughness; at this size, 8 recordings per texture, a
    roughness of 1 mm beside the known 0.2 and 0.4 mm ones is not: 2 of 12 rejected, measured;
    bench/bench_texture_generated.py holds the issue's targets on sets of 14 per texture.)"""
    from palpate.app.texture.generator import SensorSpec, ten_textures, write_generated_set

    # Two close gratings and two roughnesses known; a grating under roughness unseen.
    tex = [ten_textures()[i] for i in (0, 1, 4, 5, 8)]
    write_generated_set(tmp_path / "all", textures=tex, trials=12,
                        sensor=SensorSpec(rate_hz=1000.0), seed=3)
    for t in tex[:4]:
        files = sorted((tmp_path / "all" / t.name).glob("*.csv"))
        (tmp_path / "train" / t.name).mkdir(parents=True)
        for f in files[:8]:
            f.rename(tmp_path / "train" / t.name / f.name)
    model_path = tmp_path / "m.json"
    assert main(["texture", "train", str(tmp_path / "train"), "--out", str(model_path)]) == 0
    printed = capsys.readouterr()
    assert "chosen by 5-fold cross-validation" in printed.out
    assert "spectra: 32/32 (100 %)" in printed.err            # the progress lines, not a tty
    model = json.loads(model_path.read_text())
    sel = model["selection"]
    assert sel["chosen"]["cv_accuracy"] >= sel["baseline_cv_accuracy"]
    assert sel["chosen"]["cv_accuracy"] == max(c["cv_accuracy"] for c in sel["candidates"])
    assert model["unknown"]["cv_known_unknown"] <= 0.05
    known = [f for f in (tmp_path / "all").rglob("*.csv") if f.parent.name != tex[4].name]
    unseen = sorted((tmp_path / "all" / tex[4].name).glob("*.csv"))
    res_k = classify_files(model_path, known)
    res_u = classify_files(model_path, unseen)
    assert len(res_k) == 16 and len(res_u) == 12
    assert sum(r["label"] == "unknown" for r in res_k) <= 1          # <= 6 %
    assert sum(r["label"] == Path(r["file"]).parent.name for r in res_k) >= 15
    assert sum(r["label"] == "unknown" for r in res_u) >= 10         # >= 80 %


def test_band_options_are_checked(tmp_path, capsys):
    for lab in ("B", "C"):
        _line_recording(tmp_path / "set" / lab / "a.csv", speed=0.01, spacing=2e-3)
    for bad, msg in (("400", "--band: '400'"), ("9:3", "--band: '9:3'"),
                     ("0:100", "--band: '0:100'")):
        assert main(["texture", "evaluate", str(tmp_path / "set"), "--band", bad,
                     "--out", str(tmp_path / "e")]) == 2
        assert msg in capsys.readouterr().err
    assert main(["texture", "train", str(tmp_path / "set"), "--bands", "1",
                 "--out", str(tmp_path / "m.json")]) == 2
    assert "--bands: 1" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_generate_command_writes_a_set_evaluate_reads(tmp_path, capsys):
    """`texture generate` writes recordings that `classify` reads unchanged; a recording slid
    faster than the model's band allows is flagged (its channel named)."""
    from palpate.app.texture.generator import SensorSpec, TrialSpec, ten_textures, \
        write_generated_set
    from palpate.app.texture.model import save_model

    assert main(["texture", "generate", "--out", str(tmp_path / "g"), "--trials", "1",
                 "--rate", "400", "--speed", "20:20.5"]) == 0
    assert "-> 10 recordings" in capsys.readouterr().out
    rec = read_recording(sorted((tmp_path / "g" / "grating_2.0").glob("*.csv"))[0])
    assert rec.has_positions and rec.rate_hz == pytest.approx(400.0)
    assert main(["texture", "generate", "--out", str(tmp_path / "h"), "--rate", "50"]) == 2
    assert "--rate: 50.0" in capsys.readouterr().err
    tex = ten_textures()[:2]
    for i in range(2):
        write_generated_set(tmp_path / "set", textures=tex, trials=3, first_trial=3 * i,
                            sensor=SensorSpec(rate_hz=400.0), seed=5)
    # An expert's band to 6000 /m: below the 400 Hz vibration's Nyquist at 25 mm/s (6700 /m),
    # above it at 60 mm/s (2900 /m).
    model = train_model(tmp_path / "set", band=(80.0, 6000.0))
    assert dict(model["features"]["group_k_max_per_m"])["vibration_V"] == 6000.0
    save_model(model, tmp_path / "m.json")
    fast = write_generated_set(tmp_path / "fast", textures=tex[:1], trials=1,
                               sensor=SensorSpec(rate_hz=400.0),
                               trial=TrialSpec(speed_m_s=(0.06, 0.061)), seed=9)
    slow = sorted((tmp_path / "set" / tex[0].name).glob("*.csv"))[:1]
    r_fast, r_slow = classify_files(tmp_path / "m.json", fast + slow)
    assert r_slow["beyond_nyquist"] == [] and "vibration_V" in r_fast["beyond_nyquist"]
