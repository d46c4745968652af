"""Barometric contact detector: synthetic presses with MPL115A2-like noise, quantisation and
drift."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from palpate.errors import InputError
from palpate.systems.contact_detector import (ContactDetector, DetectorConfig, DetectorState,
                                              confirmed, detect_series, detector_step)

RATE = 100.0          # barometer samples per second
COUNT = 0.0635        # MPL115A2 resolution [kPa per count]


def presses(seed: int, drift_kPa_s: float = 0.0, noise_counts: float = 1.0, n=5):
    """Synthetic barometer trace: n presses of 1 s at 1.2 kPa, 2 s apart, on a drifting baseline,
    with Gaussian noise and 10-bit quantisation.  Returns t, p, truth (bool per sample)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 2.0 + n * 3.0, 1.0 / RATE)
    truth = np.zeros(len(t), dtype=bool)
    for k in range(n):
        t0 = 2.0 + 3.0 * k
        truth |= (t >= t0) & (t < t0 + 1.0)
    p = 101.3 + drift_kPa_s * t + 1.2 * truth + rng.normal(0.0, noise_counts * COUNT, len(t))
    return t, np.round(p / COUNT) * COUNT, truth


def rising_edges(flags: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.diff(flags.astype(int)) == 1) + 1


@pytest.mark.parametrize("drift", [0.0, 0.02, -0.02])
def test_detects_every_press_once_with_noise_and_drift(drift):
    cfg = DetectorConfig()
    t, p, truth = presses(seed=3, drift_kPa_s=drift)
    out = detect_series(cfg, t, p)
    on = rising_edges(out["in_contact"])
    assert len(on) == 5, f"expected 5 contact onsets, got {len(on)} at t={t[on]}"
    # Each onset within on_samples (+1 for quantisation) samples of the true press.
    true_on = rising_edges(truth)
    assert np.all(np.abs(on - true_on) <= cfg.on_samples + 1)
    # Agreement with truth on nearly every sample (edges only may differ).
    assert np.mean(out["in_contact"] == truth) > 0.99
    # The baseline tracks drift: at the end it is within the low-pass lag drift*tau + 2 counts.
    expected = 101.3 + drift * t[-1]
    assert abs(out["baseline_kPa"][-1] - expected) < abs(drift) * cfg.baseline_tau_s + 2 * COUNT


def test_without_baseline_tracking_drift_would_false_trigger():
    # The same drift against a fixed baseline crosses the 0.3 kPa threshold within 15 s; the
    # tracked baseline is what prevents it (this guards that tracking is not a no-op).
    t, p, truth = presses(seed=4, drift_kPa_s=0.05, n=5)
    p = p - 1.2 * truth                # the same trace without its presses
    assert p[-1] - p[0] > DetectorConfig().on_kPa
    out = detect_series(DetectorConfig(), t, p)
    assert not out["in_contact"].any()


def test_single_spike_rejected_and_hysteresis_holds_through_dip():
    cfg = DetectorConfig(on_kPa=0.3, off_kPa=0.15, on_samples=2, off_samples=2)
    t = np.arange(0, 3, 0.01)
    p = np.full(len(t), 100.0)
    p[50] += 1.0                       # one-sample spike: no contact
    p[100:200] += 0.5                  # a press
    p[150] = 100.0 + 0.2               # a dip between off and on: still in contact
    out = detect_series(cfg, t, p)
    assert not out["in_contact"][:100].any()
    assert out["in_contact"][102:200].all()
    assert not out["in_contact"][203:].any()


def test_baseline_frozen_during_long_press():
    cfg = DetectorConfig(baseline_tau_s=0.5)
    t = np.arange(0, 20, 0.01)
    p = 100.0 + 0.8 * (t >= 1.0)
    out = detect_series(cfg, t, p)
    assert out["in_contact"][-1]
    assert out["baseline_kPa"][-1] == pytest.approx(100.0, abs=1e-9)


def test_imu_settling_confirmation():
    cfg = DetectorConfig(require_settle=True, settle_s=0.15, still_gyro_rad_s=0.05)
    t = np.arange(0, 2, 0.01)
    p = 100.0 + 1.0 * (t >= 0.5)
    gyro = np.zeros((len(t), 3))
    gyro[t < 0.8, 0] = 0.3            # the pad keeps vibrating until 0.8 s
    out = detect_series(cfg, t, p, gyro)
    first_contact = t[np.argmax(out["in_contact"])]
    first_confirmed = t[np.argmax(out["confirmed"])]
    assert first_contact == pytest.approx(0.51, abs=0.011)
    assert first_confirmed == pytest.approx(0.8 + cfg.settle_s, abs=0.011)


def test_nan_sample_ignored():
    cfg = DetectorConfig()
    s = detector_step(cfg, DetectorState(), 0.0, 100.0)
    s2 = detector_step(cfg, s, 0.01, float("nan"))
    assert s2.baseline_kPa == s.baseline_kPa and not s2.in_contact


def test_bad_config_names_field():
    with pytest.raises(InputError, match="off_kPa"):
        DetectorConfig(on_kPa=0.2, off_kPa=0.3)
    with pytest.raises(InputError, match="on_samples"):
        DetectorConfig(on_samples=0)


def test_leaf_system_through_context():
    builder = DiagramBuilder()
    det = builder.AddSystem(ContactDetector(DetectorConfig(), period_s=0.01))
    src = builder.AddSystem(ConstantVectorSource([100.0]))
    builder.Connect(src.get_output_port(), det.GetInputPort("pressure_kPa"))
    diagram = builder.Build()
    from pydrake.systems.analysis import Simulator
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    sim.AdvanceTo(0.5)
    dctx = det.GetMyContextFromRoot(ctx)
    assert det.GetOutputPort("in_contact").Eval(dctx)[0] == 0.0
    assert det.GetOutputPort("baseline_kPa").Eval(dctx)[0] == pytest.approx(100.0)
    # Press: raise the source.
    src.get_mutable_source_value(src.GetMyContextFromRoot(ctx)).SetFromVector([101.0])
    sim.AdvanceTo(0.6)
    assert det.GetOutputPort("in_contact").Eval(dctx)[0] == 1.0
    assert det.GetOutputPort("pressure_excess_kPa").Eval(dctx)[0] == pytest.approx(1.0)
    # No gyro connected: never settled.
    assert det.GetOutputPort("imu_settled").Eval(dctx)[0] == 0.0


@pytest.mark.parametrize("require_settle", [False, True])
def test_outputs_are_the_pure_functions_of_the_state_in_the_context(require_settle):
    """Each output port reads the Context's DetectorState by field name, and
    ``contact_confirmed`` is :func:`confirmed` itself, for every in_contact/settled pair; the
    state's vector round-trips every field."""
    cfg = DetectorConfig(require_settle=require_settle)
    det = ContactDetector(cfg, period_s=0.01)
    ctx = det.CreateDefaultContext()
    for in_contact in (False, True):
        for settled in (False, True):
            s = DetectorState(initialized=True, baseline_kPa=100.25, in_contact=in_contact,
                              run_above=1, run_below=3, still_since_s=0.5, settled=settled,
                              last_t=1.25, excess_kPa=0.75)
            assert DetectorState.from_vector(s.to_vector()) == s
            ctx.SetDiscreteState(s.to_vector())
            assert det.state(ctx) == s
            out = {name: det.GetOutputPort(name).Eval(ctx)[0] for name in (
                "in_contact", "contact_confirmed", "imu_settled", "pressure_excess_kPa",
                "baseline_kPa")}
            assert out == {"in_contact": float(in_contact),
                           "contact_confirmed": float(confirmed(cfg, s)),
                           "imu_settled": float(settled), "pressure_excess_kPa": 0.75,
                           "baseline_kPa": 100.25}
            assert confirmed(cfg, s) == (in_contact and (settled or not require_settle))
