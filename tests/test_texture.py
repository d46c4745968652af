"""Texture exploration cores (thesis 5.3): the texture geometry, the excitation model, the
spectral features, the classifier, the slide plan and its safety supervisor."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from palpate.diagrams.scenario import Scenario
from palpate.errors import InputError, UnreachableError
from palpate.models.surfaces import get_surface
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import fk_p_WT
from palpate.systems.slide_plan import (PHASES, SafetyState, SlideConfig, SlideSupervisor, downhill,
                                        plan_slide)
from palpate.systems.texture import (TEXTURES, ExcitationParams, PadOscillator, Texture,
                                     TextureExcitation, TextureField, get_texture,
                                     grating_harmonics, rock_axis_S, turn_field)
from palpate.systems.slide_streams import SlideStreams
from palpate.systems.texture_features import (NearestCentroid, accuracy, band_energies,
                                              confusion_matrix, dominant_frequency,
                                              stream_spectra, synthetic_dataset, welch_psd)

RAMP = get_surface("curved_ramp")
FLAT = get_surface("flat")


# ---- texture geometry --------------------------------------------------------------------------
def test_grating_series_reproduces_the_ridges():
    sharp = Texture("T", "grating", spacing_m=2e-3, depth_m=0.3e-3, duty=0.5, edge_round_m=0.0)
    mean, n, a = grating_harmonics(sharp, 0.0, tol=1e-7)
    assert mean == pytest.approx(0.15e-3)
    h = lambda s: mean + np.sum(a * np.cos(2 * np.pi * n * s / 2e-3))  # noqa: E731
    # Ridge centre at s = 0 is the full depth, the groove centre at s = spacing/2 is zero (the
    # truncated square wave's error there is far below 2 % of the depth).
    assert h(0.0) == pytest.approx(0.3e-3, abs=0.006e-3)
    assert h(1e-3) == pytest.approx(0.0, abs=0.006e-3)


def test_contact_window_attenuates_each_harmonic_as_a_gaussian():
    t = TEXTURES["D"]
    _, n0, a0 = grating_harmonics(t, 0.0)
    sigma = 0.2e-3
    _, n1, a1 = grating_harmonics(t, sigma)
    k = 2 * np.pi / t.spacing_m
    assert n0[0] == n1[0] == 1
    assert a1[0] / a0[0] == pytest.approx(math.exp(-0.5 * (k * sigma) ** 2), rel=1e-9)


def test_get_texture_names_the_choices():
    assert get_texture("b") is TEXTURES["B"]
    with pytest.raises(InputError, match="--texture.*A, B, C, D"):
        get_texture("E")


def test_arc_length_coordinate():
    flat = TextureField(TEXTURES["C"], FLAT, x_range=(0.12, 0.18), y0=0.0)
    assert flat.s_of_x(0.15) == pytest.approx(0.03, abs=1e-12)
    ramp = TextureField(TEXTURES["C"], RAMP, x_range=(0.11, 0.19), y0=0.0)
    x = np.linspace(0.11, 0.19, 20001)
    chord = np.sum(np.hypot(np.diff(x), np.diff(RAMP.height(x, 0 * x))))
    assert ramp.s_range[1] == pytest.approx(chord, rel=1e-6)
    assert ramp.s_range[1] > 0.08            # longer than its plan length on a slope


def test_profile_is_zero_off_the_print():
    f = TextureField(TEXTURES["B"], FLAT, x_range=(0.12, 0.18), y0=0.0)
    assert f.profile(np.array([-0.001, 0.07]))[0] == 0.0
    assert np.ptp(f.profile(np.linspace(0.01, 0.02, 200))) > 0.2e-3


def test_bump_texture_is_fixed_by_its_layout_and_varies_along_the_path():
    a = TEXTURES["A"]
    f1 = TextureField(a, FLAT, x_range=(0.12, 0.18), y0=0.0)
    f2 = TextureField(a, FLAT, x_range=(0.12, 0.18), y0=0.0)
    s = np.linspace(0.005, 0.05, 300)
    assert np.array_equal(f1.profile(s), f2.profile(s))
    assert np.std(f1.profile(s)) > 0.02e-3


# ---- the excitation model ----------------------------------------------------------------------
def _slide_on_flat(texture, v, *, seconds=4.0, force=1.0, params=ExcitationParams()):
    field = TextureField(texture, FLAT, x_range=(0.10, 0.20), y0=0.0, params=params)
    model = TextureExcitation(field, direction=1.0, kPa_per_N=2.5)
    t = np.arange(0.0, seconds, model.dt)
    x = 0.12 + v * t
    p = np.column_stack([x, 0 * x, FLAT.height(x, 0 * x)])
    R = np.repeat(np.eye(3)[None], t.size, axis=0)
    return model.run(t, p, R, np.full(t.size, force)), model


@pytest.mark.parametrize("name", ["B", "C", "D"])
@pytest.mark.parametrize("v", [0.01, 0.02])
def test_every_stream_vibrates_at_speed_over_spacing(name, v):
    ex, model = _slide_on_flat(TEXTURES[name], v)
    fs = 1.0 / model.dt
    expected = v / TEXTURES[name].spacing_m
    skip = int(0.5 * fs)                      # the oscillator's start-up
    for sig in (ex.pressure_kPa, ex.accel_S[:, 2], ex.gyro_S[:, 1]):
        f, P = welch_psd(sig[skip:], fs, nperseg=int(2.0 * fs))
        # Parabolic peak refinement on a 0.5 Hz grid: within a tenth of a bin.
        assert dominant_frequency(f, P, 1.0, 30.0) == pytest.approx(expected, abs=0.05)


def test_no_force_no_vibration_and_gating_scales():
    ex0, _ = _slide_on_flat(TEXTURES["C"], 0.01, seconds=1.0, force=0.0)
    assert not np.any(ex0.u) and not np.any(ex0.pressure_kPa) and not np.any(ex0.gyro_S)
    p = ExcitationParams()
    half, _ = _slide_on_flat(TEXTURES["C"], 0.01, seconds=1.0, force=0.5 * p.force_ref_N)
    full, _ = _slide_on_flat(TEXTURES["C"], 0.01, seconds=1.0, force=2 * p.force_ref_N)
    np.testing.assert_allclose(half.u, 0.5 * full.u, rtol=1e-12, atol=1e-18)


def test_pressure_follows_the_edge_force_quasi_statically():
    # Far below the pad mode (3.3 Hz vs 60 Hz) the edge follows the texture: dp = gain k x ~ u.
    ex, _ = _slide_on_flat(TEXTURES["B"], 0.01)
    p = ExcitationParams()
    k = slice(500, None)
    gain = 2.5 * p.k_edge_N_per_m
    np.testing.assert_allclose(ex.pressure_kPa[k], gain * ex.x[k])
    assert np.max(np.abs(ex.x[k] - ex.u[k])) < 0.05 * np.ptp(ex.u[k])


def test_oscillator_static_gain_and_resonance_transmissibility():
    dt = 1e-4
    osc = PadOscillator(60.0, 0.6, dt)
    out = osc.run(np.full(5000, 1e-3))
    assert out[-1, 0] == pytest.approx(1e-3, rel=1e-6)
    # Base excitation at wn: |X/U| = sqrt(1 + (2 zeta)^2) / (2 zeta).
    osc = PadOscillator(60.0, 0.6, dt)
    t = np.arange(0, 0.5, dt)
    x = osc.run(1e-3 * np.sin(2 * np.pi * 60.0 * t))[:, 0]
    amp = 0.5 * np.ptp(x[t > 0.3])
    assert amp / 1e-3 == pytest.approx(math.sqrt(1 + 1.2 ** 2) / 1.2, rel=0.01)


def test_oscillator_batch_equals_streaming():
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(size=400)) * 1e-5
    a, b = PadOscillator(60, 0.6, 0.002), PadOscillator(60, 0.6, 0.002)
    batch = a.run(u)
    stream = np.array([b.step(v) for v in u])
    np.testing.assert_allclose(batch, stream, rtol=1e-7, atol=1e-9 * np.abs(stream).max())
    np.testing.assert_allclose(a.x, b.x, rtol=1e-7, atol=1e-12)


def test_rock_axis_turns_the_riding_edge_up():
    # Sliding toward -x with the trailing edge (at +x, behind) riding a ridge: that edge rises,
    # which is a rotation about -y (RotY(+theta) would lower the +x edge).
    a, t_S = rock_axis_S(np.eye(3), np.array([-1.0, 0.0, 0.0]), edge=-1)
    np.testing.assert_allclose(t_S, [-1, 0, 0])
    np.testing.assert_allclose(a, [0, -1, 0])
    a2, _ = rock_axis_S(np.eye(3), np.array([1.0, 0.0, 0.0]), edge=-1)
    np.testing.assert_allclose(a2, [0, 1, 0])


def test_turn_field_is_the_small_rotation():
    from scipy.spatial.transform import Rotation

    m = np.array([15.0, 4.0, -50.0])
    axis = np.array([0.0, 1.0, 0.0])
    theta = 0.01
    exact = Rotation.from_rotvec(theta * axis).as_matrix().T @ m
    assert np.linalg.norm(turn_field(m, axis, theta) - exact) < theta ** 2 * np.linalg.norm(m)


# ---- features ----------------------------------------------------------------------------------
def _sine_streams(f_hz, v, seconds=4.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    ti = np.arange(0, seconds, 0.01)
    tb = np.arange(0, seconds, 0.02)
    s3 = (np.column_stack([np.sin(2 * np.pi * f_hz * ti)] * 3)
          + noise * rng.normal(size=(ti.size, 3)))
    return SlideStreams(t_imu=ti, accel_S=s3, gyro_S=0.1 * s3, mag_S=s3 + 30.0, t_baro=tb,
                        pressure_kPa=100 + 0.3 * np.sin(2 * np.pi * f_hz * tb + 0.4),
                        window=(0.0, seconds), speed_m_s=v)


def test_dominant_frequency_of_a_known_sinusoid():
    fs, f0 = 100.0, 7.3
    t = np.arange(0, 8, 1 / fs)
    f, P = welch_psd(np.sin(2 * np.pi * f0 * t) + 0.5 * t, fs, nperseg=256)
    df = f[1] - f[0]
    assert dominant_frequency(f, P) == pytest.approx(f0, abs=0.15 * df)
    assert math.isnan(dominant_frequency(f, P, 60.0, 70.0))


def test_band_energy_is_the_variance():
    fs = 100.0
    t = np.arange(0, 20, 1 / fs)
    x = 0.7 * np.sin(2 * np.pi * 5.0 * t)
    f, P = welch_psd(x, fs, nperseg=512)
    e = band_energies(f, P, [0.0, 4.0, 6.0, 50.0])
    assert e.sum() == pytest.approx(np.var(x), rel=0.05)          # Parseval
    assert e[1] / e.sum() > 0.95


@pytest.mark.parametrize("v", [0.01, 0.02])
def test_spatial_frequency_is_frequency_over_speed(v):
    f_hz = 500.0 * v                                               # 500 /m
    sp = stream_spectra(_sine_streams(f_hz, v, seconds=0.08 / v))
    for name in ("pressure", "accel", "gyro", "mag"):
        assert sp[name].k_dominant == pytest.approx(500.0, rel=0.02)
        assert sp[name].f_dominant == pytest.approx(f_hz, rel=0.02)


def test_streams_window_too_short():
    st = _sine_streams(5.0, 0.01)
    st.window = (1.0, 1.02)
    with pytest.raises(ValueError, match="sliding window"):
        stream_spectra(st)


# ---- classifier --------------------------------------------------------------------------------
def test_nearest_centroid_on_separable_blobs_and_round_trip():
    rng = np.random.default_rng(0)
    centres = {"a": [0, 0, 5], "b": [3, 0, 5], "c": [0, 3, 5]}
    X = np.vstack([rng.normal(c, 0.3, size=(20, 3)) for c in centres.values()])
    y = [k for k in centres for _ in range(20)]
    clf = NearestCentroid().fit(X[::2], y[::2])
    pred = clf.predict(X[1::2])
    assert accuracy(y[1::2], pred) == 1.0
    clone = NearestCentroid.from_json(clf.to_json())
    assert clone.predict(X[1::2]) == pred
    with pytest.raises(ValueError, match="not fitted"):
        NearestCentroid().predict(X)


def test_confusion_matrix_counts():
    C = confusion_matrix(["A", "A", "B", "C"], ["A", "B", "B", "A"], ["A", "B", "C"])
    assert C.tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 0]]
    assert accuracy(["A", "B"], ["A", "A"], among=("B",)) == 0.0


@pytest.mark.slow
def test_classifier_on_held_out_seeds_at_both_speeds():
    sc = Scenario()
    kw = dict(x_start=0.17, x_end=0.13, y0=0.0)
    names, speeds = ("B", "C", "D"), (0.01, 0.02)
    Xtr, ytr, _ = synthetic_dataset(RAMP, sc, textures=names, speeds_m_s=speeds, seeds=(1000,),
                                    **kw)
    Xte, yte, runs = synthetic_dataset(RAMP, sc, textures=names, speeds_m_s=speeds,
                                       seeds=(0, 1), **kw)
    pred = NearestCentroid().fit(Xtr, ytr).predict(Xte)
    assert accuracy(yte, pred) >= 0.95
    assert {r[1] for r in runs} == set(speeds)


# ---- the slide plan ----------------------------------------------------------------------------
class _Conservative:
    """Truth ramp + 0.2 mm as the 'conservative estimate'."""

    def height_upper(self, x, y):
        return RAMP.height(x, y) + 0.2e-3


def test_plan_puts_the_face_below_the_conservative_estimate_at_constant_speed():
    est = _Conservative()
    x0, x1 = downhill(est, 0.13, 0.17, 0.0)
    assert (x0, x1) == (0.17, 0.13)                    # the ramp rises with x: slide down it
    cfg = SlideConfig(speed_m_s=0.01, press_depth_m=0.5e-3, step_m=1e-3)
    plan = plan_slide(est, x_start=x0, x_end=x1, y0=0.0, config=cfg,
                      q_start=Scenario().servo.q0)
    knots = plan.slide_index
    p = np.array([fk_p_WT(q, P_EF) for q in plan.q[knots]])
    np.testing.assert_allclose(p, plan.p_WF[knots], atol=1e-9)
    np.testing.assert_allclose(p[:, 2], est.height_upper(p[:, 0], p[:, 1]) - 0.5e-3, atol=2e-6)
    arc = np.sum(np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=1))
    assert arc / (plan.window[1] - plan.window[0]) == pytest.approx(0.01, rel=0.01)
    assert np.all(np.diff(plan.t) > 0)
    assert [PHASES[i] for i in sorted(set(plan.phase))] == list(PHASES[:6])
    lift = np.array([fk_p_WT(q, P_EF) for q in plan.q_lift])
    np.testing.assert_allclose(lift[:, 2] - p[:, 2], cfg.press_depth_m + cfg.approach_height_m,
                               atol=1e-9)


def test_plan_errors_name_the_problem():
    est = _Conservative()
    with pytest.raises(InputError, match="shorter than"):
        plan_slide(est, x_start=0.15, x_end=0.152, y0=0.0)
    with pytest.raises(UnreachableError, match="slide .*waypoint|slide approach"):
        plan_slide(est, x_start=0.30, x_end=0.36, y0=0.0)
    with pytest.raises(InputError, match="press_depth_m"):
        plan_slide(est, x_start=0.17, x_end=0.13, y0=0.0,
                   config=SlideConfig(press_depth_m=0.01))


def test_supervisor_stops_on_excess_pressure_and_lifts():
    est = _Conservative()
    plan = plan_slide(est, x_start=0.17, x_end=0.13, y0=0.0, q_start=Scenario().servo.q0)
    sup = SlideSupervisor(plan, max_excess_kPa=7.5)
    state = SafetyState()
    for k, t in enumerate(np.arange(0.0, 1.0, 0.01)):
        q, ph, state = sup.step(t, 101.3 + (0.1 if k % 2 else -0.1), state)
        assert PHASES[ph] == "MOVE"
    # Every in-air reading counted once: 100 readings alternating +-0.1 kPa average to 101.3.
    assert state.n_base == 100
    assert state.baseline_kPa == pytest.approx(101.3, abs=1e-9)
    t_mid = 0.5 * (plan.window[0] + plan.window[1])
    q, ph, state = sup.step(t_mid, 101.3 + 7.0, state)
    assert PHASES[ph] == "SLIDE" and sup.stop_reason(state) == ""
    np.testing.assert_allclose(q, plan.q_at(t_mid))
    q, ph, state = sup.step(t_mid + 0.01, 101.3 + 8.0, state)
    assert PHASES[ph] == "STOPPED"
    assert "8.000 kPa over the limit 7.500" in sup.stop_reason(state)
    p_stop = fk_p_WT(q, P_EF)
    i = int(np.argmin(np.abs(plan.t[plan.slide_index] - t_mid)))
    assert p_stop[2] > plan.p_WF[plan.slide_index[i]][2] + 0.01   # lifted off the surface
    q2, ph2, state2 = sup.step(t_mid + 1.0, 101.3, state)           # latched
    assert PHASES[ph2] == "STOPPED" and state2 == state
    np.testing.assert_allclose(q2, q)
    assert SafetyState.from_vector(state.vector()) == state


def test_slide_config_rejects_bad_values():
    with pytest.raises(InputError, match="speed_m_s"):
        SlideConfig(speed_m_s=0.0).check()
    with pytest.raises(InputError, match="settle_s"):
        dataclasses.replace(SlideConfig(), settle_s=-1.0).check()
