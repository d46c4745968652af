"""Numbers that make no physical sense are refused with a sentence naming the field, the value
and the fix (issue 24, items 9 and 11): fusion gains and accelerometers, reference spheres, pad
calibration files, texture recordings and models, pacing rates, scenario forces, speeds and
placements, corrupt meshes. One test per case of the issue, then property tests (hypothesis)
of the bounds over any number, beside tests/test_robustness.py."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.checks import require_finite, require_in_range
from palpate.errors import InputError
from test_robustness import call

SETTINGS = settings(max_examples=80, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([0.0, -0.0, 1e-300, 1e308, -1e308, 5e-324]))


def _refused(rc: int, err: str, *words: str) -> None:
    assert rc == 2 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


# ---- fuse ----------------------------------------------------------------------------------------
def _imu(tmp_path, a, g=(1.0, 0.0, 0.0), n=50, rate=100.0):
    rows = ["t,ax,ay,az,gx,gy,gz"] + [f"{k / rate:.6f},{a[0]},{a[1]},{a[2]},{g[0]},{g[1]},{g[2]}"
                                      for k in range(n)]
    path = tmp_path / "imu.csv"
    path.write_text("\n".join(rows) + "\n")
    return str(path)


@pytest.mark.parametrize("a", [(0, 0, 0), ("nan", "nan", "nan")])
def test_fuse_refuses_an_accelerometer_without_gravity(tmp_path, a):
    """All zero or NaN with the gyroscope turning at 1 rad/s printed the identity throughout."""
    rc, out, err = call(["fuse", _imu(tmp_path, a), "--rate", "100", "--out",
                         str(tmp_path / "q.csv")])
    _refused(rc, err, "columns ax,ay,az", "in every one of the 50 rows", "m/s^2")
    assert not (tmp_path / "q.csv").exists()


def test_fuse_refuses_a_gain_that_flips_the_estimate_and_warns_on_jitter(tmp_path):
    from palpate.commands.fuse import MAX_STEP_DEG, WARN_STEP_DEG

    imu = _imu(tmp_path, (0.0, 0.0, 9.81), g=(0.0, 0.0, 0.0), n=100, rate=285.714)
    rc, _, err = call(["fuse", imu, "--rate", "285.714", "--beta", "1000"])
    _refused(rc, err, "--beta 1000", "beta*dt = 3.5", "180 deg", "flips every sample")
    # beta 50: a 20.2 deg step per sample, between the two bounds: fused, with a warning.
    assert WARN_STEP_DEG < math.degrees(2 * math.asin(50 / 285.714)) < MAX_STEP_DEG
    rc, out, err = call(["fuse", imu, "--rate", "285.714", "--beta", "50"])
    assert rc == 0 and "warning: --beta 50" in err and "20.2 deg" in err, err


def test_fuse_on_the_bundled_broad_excerpt_warns_of_nothing(tmp_path):
    from importlib.resources import files

    sample = files("palpate.data") / "broad" / "imu_sample.csv"
    rc, _, err = call(["fuse", str(sample), "--rate", "285.714", "--out",
                       str(tmp_path / "q.csv")])
    assert rc == 0 and "warning" not in err, err


@pytest.mark.parametrize("beta_dt", [0.01, 0.1, 0.5, 2.0])
def test_the_correction_step_bound_is_what_the_filter_does(beta_dt):
    """madgwick.correction_step_rad: at rest, started 60 deg off, the estimate turns by at most
    2 asin(beta dt) per sample (reaching it), and ends oscillating within that step of the
    truth."""
    from palpate.systems import madgwick
    from palpate.systems.quaternion import multiply

    rate = 100.0
    beta = beta_dt * rate
    n = 400
    a = np.tile([0.0, 0.0, 9.81], (n, 1))
    w = np.zeros((n, 3))
    tilt = math.radians(60.0)
    q0 = [math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0]
    q = madgwick.fuse(w, a, rate_hz=rate, beta=beta, q0_NS=q0).q_NS
    q = np.vstack([q0, q])
    # The turn between consecutive estimates, and each estimate's angle from the truth (identity).
    conj = q[:-1] * np.array([1, -1, -1, -1])
    dq = np.array([multiply(c, b) for c, b in zip(conj, q[1:])])
    turn = 2 * np.arccos(np.clip(np.abs(dq[:, 0]), 0, 1))
    err = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))
    step = madgwick.correction_step_rad(beta, rate)
    assert turn.max() <= step * (1 + 1e-9)
    if beta_dt < 1:
        assert turn.max() == pytest.approx(step, rel=0.01)  # the bound is reached (to 1 %)
    assert err[-50:].max() <= step * (1 + 1e-9)


# ---- calibrate pad -------------------------------------------------------------------------------
def _contacts_of(surface_name, tmp_path, *, noise_m=0.0, seed=0):
    """Contacts on a truth surface: face centres on the surface, its normals, 5x5 over the
    surface's region (frame W, metres), with optional Gaussian scatter along the normal."""
    from palpate.models import surfaces

    s = surfaces.get_surface(surface_name)
    x0, y0, x1, y1 = s.region
    rng = np.random.default_rng(seed)
    rows = ["line,index,x,y,z,nx,ny,nz"]
    for i, y in enumerate(np.linspace(y0, y1, 5)):
        for j, x in enumerate(np.linspace(x0, x1, 5)):
            n = np.asarray(s.normal(x, y), float).ravel()
            p = np.array([x, y, float(np.asarray(s.height(x, y)))]) + rng.normal(0, noise_m) * n
            rows.append(f"{i},{j},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f},{n[0]:.9f},{n[1]:.9f},"
                        f"{n[2]:.9f}")
    path = tmp_path / f"{surface_name}.csv"
    path.write_text("\n".join(rows) + "\n")
    return str(path)


@pytest.mark.parametrize("sphere, words", [
    ("nan,0,0,0.1", ["the centre's x is nan, not a finite number"]),
    ("0,0,0,inf", ["the radius is inf, not a finite number"]),
    ("0,0,0,1e308", ["the radius is 1e308 m, above 2 m"]),
    ("1e308,0,0,0.1", ["the centre's x is 1e308 m, above 3 m"]),
    ("0,0,0,-0.1", ["the radius is -0.1 m, below 0.005 m"]),
    ("0,0,0", ["not 4 numbers"]),
])
def test_calibrate_pad_refuses_a_sphere_of_no_physical_size(tmp_path, sphere, words):
    contacts = _contacts_of("sphere_cap", tmp_path)
    out = tmp_path / "pad.yaml"
    rc, _, err = call(["calibrate", "pad", contacts, "--sphere", sphere, "--out", str(out)])
    _refused(rc, err, "--sphere", *words)
    assert not out.exists()


def test_a_survey_of_another_surface_is_refused_as_a_sphere_calibration(tmp_path):
    from palpate.pad_calibration import SPHERE_FACE_OFFSET_STD_M

    out = tmp_path / "pad.yaml"
    rc, _, err = call(["calibrate", "pad", _contacts_of("convex_peak", tmp_path), "--surface",
                       "sphere_cap", "--out", str(out)])
    _refused(rc, err, "do not lie on the sphere", "convex_peak.csv")
    assert not out.exists()
    # The sphere's own survey with twice the pad's measured scatter passes.
    rc, _, err = call(["calibrate", "pad", _contacts_of("sphere_cap", tmp_path,
                                                        noise_m=2 * SPHERE_FACE_OFFSET_STD_M),
                       "--surface", "sphere_cap", "--out", str(out)])
    assert rc == 0 and out.exists(), err


@pytest.mark.parametrize("text, words", [
    ("tilt_arm_m: 0.006\nface_offset_m: 0.5\n", ["face_offset_m is 0.5 m, above 0.01 m"]),
    ("face_offset_m: 0.0002\n", ["the key tilt_arm_m is missing"]),
    ("tilt_arm_m: 0.006\n", ["the key face_offset_m is missing"]),
    ("tilt_arm_m: .nan\nface_offset_m: 0\n", ["tilt_arm_m is nan, not a finite number"]),
    ("tilt_arm_m: 0.006\nface_offset_m: 0\nface_offset_std_m: -1\n",
     ["face_offset_std_m is -1.0 m, below 0 m"]),
    ("[]\n", ["not a pad calibration"]),
])
def test_estimate_refuses_a_pad_calibration_of_no_physical_sense(tmp_path, text, words):
    cal = tmp_path / "pad.yaml"
    cal.write_text(text)
    out = tmp_path / "est"
    rc, _, err = call(["estimate", _contacts_of("sphere_cap", tmp_path), "--pad-calibration",
                       str(cal), "--out", str(out)])
    _refused(rc, err, "pad.yaml", *words)
    assert not (out / "surface.obj").exists()


# ---- texture train / classify --------------------------------------------------------------------
def _texture_set(tmp_path, bad_value=None):
    from palpate.recordings import write_recording

    root = tmp_path / "set"
    rng = np.random.default_rng(0)
    t = np.arange(200) / 100.0
    for label, f in (("A", 7.0), ("B", 13.0)):
        for k in range(2):
            a = np.sin(2 * np.pi * f * t) + 0.1 * rng.normal(size=t.size)
            cols = {"accel_z": a, "gyro_x": 0.1 * a, "pressure_kPa": 101.3 + 0.01 * a}
            write_recording(root / label / f"r{k}.csv", t, cols)
    if bad_value is not None:
        path = root / "B" / "r1.csv"
        lines = path.read_text().splitlines()
        cells = lines[5].split(",")
        cells[1] = bad_value
        lines[5] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
    return root


def test_texture_train_refuses_a_recording_of_huge_numbers(tmp_path):
    root = _texture_set(tmp_path, bad_value="1e308")
    header = (root / "B" / "r1.csv").read_text().splitlines()[0].split(",")
    out = tmp_path / "model.json"
    rc, _, err = call(["texture", "train", str(root), "--out", str(out), "--speed", "10"])
    _refused(rc, err, "r1.csv line 6 column 2", f"({header[1]})", "1e308")
    assert not out.exists()


def test_texture_classify_refuses_a_model_with_non_finite_weights(tmp_path):
    from palpate.texture_learning import check_model_numbers, save_model

    model = {"format": "palpate-texture-model", "classifier": {"W": [[0.5, float("nan")]]}}
    path = tmp_path / "model.json"
    path.write_text(json.dumps(model))          # Python's json writes NaN, and reads it back
    rec = _texture_set(tmp_path) / "A" / "r0.csv"
    rc, _, err = call(["texture", "classify", str(path), str(rec)])
    _refused(rc, err, "model.json", "classifier.W[0][1] is nan, not a finite number",
             "palpate texture train")
    with pytest.raises(InputError, match="classifier.W"):
        save_model(model, tmp_path / "again.json")
    assert not (tmp_path / "again.json").exists()
    check_model_numbers({"a": [1.0, 2, {"b": -3.5}], "c": "nan"}, where="x")   # finite: fine


# ---- pacing, scenario keys, meshes ---------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["calibrate", "--simulated", "--real-time-rate", "1e-9"],
    ["calibrate", "--simulated", "--real-time-rate", "nan"],
    ["deploy", "--arm-port", "/dev/null", "--sensor-port", "/dev/null", "--real-time-rate",
     "1e-9"],
])
def test_a_real_time_rate_that_would_never_end_is_refused(tmp_path, argv):
    rc, _, err = call(argv + ["--out", str(tmp_path / "out")])
    _refused(rc, err, "--real-time-rate", "from 0.01 to 1")


@pytest.mark.parametrize("text, words", [
    ("survey:\n  force_limit_N: 1e308\n", ["'survey.force_limit_N' is 1e+308",
                                           "the barometer saturates"]),
    ("survey:\n  descent_speed_mps: 1e308\n", ["'survey.descent_speed_mps' is 1e+308",
                                               "at most 0.0187 m/s", "at any plant.time_step"]),
    ("hardware: null\n", ["'hardware' is empty (null)"]),
    ("surface:\n  mesh_scale: 1e308\n", ["'surface.mesh_scale' is 1e+308",
                                          "0.001 for millimetres"]),
    ("surface:\n  mesh_xyz: [1e308, 0, 0]\n", ["'surface.mesh_xyz'", "the arm reaches 0.38 m"]),
])
def test_scenario_numbers_of_no_physical_sense_are_named(tmp_path, text, words):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    rc, _, err = call(["simulate", "--scenario", str(path), "--out", str(tmp_path / "out")])
    _refused(rc, err, *words)
    assert "at most 0 s" not in err and "plant.time_step' is" not in err
    assert not (tmp_path / "out").exists()


def test_mesh_options_of_no_physical_sense_are_named(tmp_path):
    obj = tmp_path / "m.obj"
    obj.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0.01\nf 1 2 3\n")
    for option, value, words in (("--mesh-scale", "1e308", "'surface.mesh_scale' is 1e+308"),
                                 ("--mesh-xyz", "1e308,0,0", "'surface.mesh_xyz'")):
        rc, _, err = call(["simulate", "--surface-mesh", str(obj), option, value, "--out",
                           str(tmp_path / "out")])
        _refused(rc, err, words)


def _binary_stl(triangles: np.ndarray) -> bytes:
    n = len(triangles)
    rec = np.zeros(n, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = triangles
    return b"\0" * 80 + np.uint32(n).tobytes() + rec.tobytes()


def test_a_corrupt_binary_stl_is_named_by_its_layout(tmp_path):
    from palpate.models.surfaces.mesh_files import read_mesh

    tri = np.array([[[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0.01]],
                    [[0.05, 0, 0], [0.05, 0.05, 0.01], [0, 0.05, 0.01]]], float)
    good = tmp_path / "good.stl"
    good.write_bytes(_binary_stl(tri))
    v, f = read_mesh(good)
    assert v.shape[1] == 3 and len(f) == 2
    for name, data, words in (
            ("cut.stl", _binary_stl(tri)[:-7], "header counts 2 triangles, i.e. 184 bytes, but "
                                                "the file has 177"),
            ("short.stl", b"\x00\xff" * 20, "40 bytes: too short"),
            ("noise.stl", bytes(range(256)) * 3, "not a whole binary STL")):
        path = tmp_path / name
        path.write_bytes(data)
        rc, _, err = call(["simulate", "--surface-mesh", str(path), "--out",
                           str(tmp_path / "out")])
        _refused(rc, err, name, words)
        assert "charset_normalizer" not in err


# ---- property tests ------------------------------------------------------------------------------
@SETTINGS
@given(value=st.one_of(ANY_FLOAT, st.text(max_size=8), st.none()),
       lo=st.one_of(st.none(), st.floats(-1e3, 1e3)), width=st.floats(0, 1e3))
def test_require_in_range_returns_a_value_in_range_or_names_the_field(value, lo, width):
    hi = None if lo is None else lo + width
    try:
        v = require_in_range(value, lo, hi, field="the thing", where="here", unit="m")
    except InputError as e:
        msg = str(e)
        assert msg.startswith("here: the thing is ") and "; give the thing" in msg
        return
    assert math.isfinite(v) and (lo is None or lo <= v <= hi)
    assert require_finite(v, field="x", where="y") == v


@SETTINGS
@given(numbers=st.lists(ANY_FLOAT, min_size=4, max_size=4))
def test_parse_sphere_gives_a_ball_within_reach_or_a_sentence(numbers):
    from palpate.pad_calibration import (MAX_SPHERE_CENTRE_M, SPHERE_RADIUS_RANGE_M,
                                         parse_sphere)

    try:
        centre, radius = parse_sphere(",".join(repr(x) for x in numbers))
    except InputError as e:
        assert str(e).startswith("--sphere: the ")
        return
    assert np.all(np.abs(centre) <= MAX_SPHERE_CENTRE_M)
    assert SPHERE_RADIUS_RANGE_M[0] <= radius <= SPHERE_RADIUS_RANGE_M[1]


@SETTINGS
@given(values=st.dictionaries(st.sampled_from(["tilt_arm_m", "face_offset_m",
                                               "face_offset_std_m", "offset_residual_m"]),
                              st.one_of(ANY_FLOAT, st.none()), max_size=4))
def test_read_pad_calibration_gives_the_pad_s_range_or_a_sentence(tmp_path, values):
    from palpate.pad_calibration import (MAX_FACE_OFFSET_M, MAX_TILT_ARM_M,
                                         read_pad_calibration)

    def y(v):
        return "null" if v is None else ".nan" if v != v else \
            (".inf" if v > 0 else "-.inf") if math.isinf(v) else repr(v)

    path = tmp_path / "pad.yaml"
    path.write_text("".join(f"{k}: {y(v)}\n" for k, v in values.items()))
    try:
        cal = read_pad_calibration(path)
    except InputError as e:
        assert str(e).startswith(str(path))
        return
    assert 0.0 <= cal.tilt_arm_m <= MAX_TILT_ARM_M and abs(cal.face_offset_m) <= MAX_FACE_OFFSET_M
    assert cal.face_offset_std_m >= 0 and cal.offset_residual_m >= 0
    assert {"tilt_arm_m", "face_offset_m"} <= set(values)


@SETTINGS
@given(force=st.one_of(ANY_FLOAT, st.floats(0.01, 10)),
       speed=st.one_of(ANY_FLOAT, st.floats(1e-4, 0.05)),
       step=st.one_of(st.floats(1e-4, 0.05), ANY_FLOAT))
def test_an_accepted_scenario_keeps_the_force_within_the_limit_and_the_barometer(force, speed,
                                                                                 step):
    """Whatever force limit, descent speed and time step: accepted only if the limit lies within
    the barometer's range and the force gained over one step plus one barometer period stays
    within FORCE_STEP_FRACTION of the limit; otherwise a sentence naming a key."""
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.scenario_check import FORCE_STEP_FRACTION, validate

    s = Scenario()
    s.survey.force_limit_N, s.survey.descent_speed_mps, s.plant.time_step = force, speed, step
    try:
        validate(s, where="s")
    except InputError as e:
        assert re.search(r"'(survey\.force_limit_N|survey\.descent_speed_mps|plant\.time_step)'",
                         str(e)), str(e)
        return
    b = s.barometer
    assert force <= (b.max_kPa - b.baseline_kPa) / b.kPa_per_N
    gain = s.module.compression_stiffness_N_per_m * speed * (step + 1.0 / b.rate_hz)
    assert gain <= FORCE_STEP_FRACTION * force * (1 + 1e-6) + 1e-9


@SETTINGS
@given(cell=st.one_of(ANY_FLOAT.map(repr), st.sampled_from(["1e308", "-1e13", "1e12", "nan",
                                                               "inf", "x", ""])))
def test_a_recording_value_is_a_reading_or_a_sentence_naming_line_and_column(tmp_path, cell):
    from palpate.recordings import MAX_ABS_VALUE, read_recording

    rows = ["t_s,accel_z"] + [f"{k / 100:.2f},{0.1 * k}" for k in range(20)]
    rows[4] = f"0.03,{cell}"
    path = tmp_path / "r.csv"
    path.write_text("\n".join(rows) + "\n")
    try:
        rec = read_recording(path)
    except InputError as e:
        assert f"{path} line 5 column 2" in str(e), str(e)
        return
    v = rec.columns["accel_z"]
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= MAX_ABS_VALUE)


JSON_TREE = st.recursive(st.one_of(ANY_FLOAT, st.integers(), st.text(max_size=3), st.none()),
                         lambda c: st.one_of(st.lists(c, max_size=3),
                                             st.dictionaries(st.text(max_size=3), c,
                                                             max_size=3)), max_leaves=12)


@SETTINGS
@given(tree=JSON_TREE)
def test_a_model_is_refused_exactly_when_it_holds_a_non_finite_number(tree):
    from palpate.texture_learning import check_model_numbers

    def bad(x):
        if isinstance(x, float):
            return not math.isfinite(x)
        if isinstance(x, dict):
            return any(bad(v) for v in x.values())
        if isinstance(x, list):
            return any(bad(v) for v in x)
        return False

    try:
        check_model_numbers(tree, where="m.json")
    except InputError as e:
        assert bad(tree) and "not a finite number" in str(e)
        return
    assert not bad(tree)


@SETTINGS
@given(beta=st.floats(0, 1e4), rate=st.floats(1, 2000))
def test_fuse_accepts_a_gain_only_below_a_quarter_turn_per_sample(tmp_path, beta, rate):
    from palpate.systems.madgwick import correction_step_rad

    imu = _imu(tmp_path, (0.0, 0.0, 9.81), g=(0.0, 0.0, 0.0), n=20, rate=rate)
    rc, _, err = call(["fuse", imu, "--rate", repr(rate), "--beta", repr(beta)])
    step = math.degrees(correction_step_rad(beta, rate))
    assert (rc == 0) == (step < 90.0), (rc, err)
    assert ("warning: --beta" in err) == (5.0 < step < 90.0), err

