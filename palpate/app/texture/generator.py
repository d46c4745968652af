"""Recordings with the statistics of real tactile sensors, for tests and benchmarks (issue 28).

Real texture sets (a fingertip or a skin patch slid over materials by a robot) differ from the
project's own simulated slides: the vibration is sampled at 200 Hz to 3 kHz, the slide runs at
20-50 mm/s with a speed that wanders, the pressure and the end-effector positions come at a
lower rate (held in the rows), every trial has its own contact force and gain, and the sensor
adds noise, mains hum, an offset and quantisation. A textured surface is a *spatial* spectrum:
gratings (with harmonics and a spacing that wanders), random roughness with a characteristic
length, and mixtures of both. This module makes such recordings, in palpate's recording CSV
format (palpate.io.recordings), so ``palpate texture evaluate`` reads them unchanged.

The physics is written from sensor mechanics, not from the learnt model's features (which are
band shares of Welch spectra in spatial frequency; palpate.systems.texture_learn):

1. The surface height h(x) [m] along the path x [m] on a 5 um grid: a grating is a smoothed
   square wave (duty, edge sharpness) whose phase random-walks (spacing jitter); roughness is
   white noise shaped to the von Karman spectrum S(k) ~ (1 + (2 pi k l)^2)^-(1 + H)
   (characteristic length l, Hurst exponent H), scaled to its RMS.
2. The contact patch low-passes the profile: a Gaussian of width a = a0 (F / 1 N)^(1/3) (Hertz
   contact grows with the force F), so a firmer press damps the fine texture.
3. The slide: at rest, a speed ramp, a slide at v0 (per trial in a range) with a slow sinusoidal
   ripple and an Ornstein-Uhlenbeck wander, a ramp down, rest. The path is a straight line in
   the plane at a random heading.
4. Each vibration channel is a sensor mass on the skin's spring and damper (resonance f_n,
   damping ratio zeta) excited at its base by the patch-filtered profile at x(t): the output is
   the mass's acceleration, plus friction noise (white, level ~ mu F v, mu per texture) through
   the same resonance. It is simulated at 4x the channel's rate and decimated with an
   anti-alias filter, then gets a per-trial gain (log-normal), the force's gain F^0.5, white
   noise, mains hum, an offset and an ADC's quantisation.
   The touch-down rings the resonance and the breakaway makes a burst of friction noise (a
   non-stationary onset); the offset drifts (thermal) at a rate drawn per trial.
5. Pressure: the contact force (per trial, with a slow wander, ramped in at the touch-down)
   over the patch plus the texture seen through a wider footprint, at its own rate, with a
   drift, noisy, quantised, held in the rows.
6. Positions p_WE [m] of the end effector in W at their own rate, with noise and quantisation,
   held in the rows.

Every random draw comes from ``numpy.random.default_rng`` seeded from (set seed, texture index,
trial): a set is reproducible file for file.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.signal import bilinear, lfilter, resample_poly

from palpate.diagrams.scenario import ATMOSPHERE_KPA
from palpate.io.recordings import POSITION_COLUMNS, write_recording

PROFILE_DX_M = 5e-6


@dataclasses.dataclass(frozen=True)
class Grating:
    """Ridges of ``spacing_m`` [m], ``depth_m`` [m] deep, ``duty`` of the period high, edges of
    ``sharpness`` (1: nearly a sine; 8: nearly square), phase random walk of ``jitter`` (RMS
    spacing change, fraction of a period per period)."""

    spacing_m: float
    depth_m: float
    duty: float = 0.5
    sharpness: float = 3.0
    jitter: float = 0.02


@dataclasses.dataclass(frozen=True)
class Roughness:
    """Random roughness: RMS ``rms_m`` [m], characteristic length ``length_m`` [m] (the von
    Karman spectrum's corner, 1 / (2 pi length)), Hurst exponent ``hurst``."""

    rms_m: float
    length_m: float
    hurst: float = 0.8


@dataclasses.dataclass(frozen=True)
class TextureSpec:
    """A surface: gratings and roughness added, and its friction coefficient ``mu``."""

    name: str
    gratings: tuple[Grating, ...] = ()
    roughness: tuple[Roughness, ...] = ()
    mu: float = 0.5


@dataclasses.dataclass(frozen=True)
class VibrationChannel:
    """A vibration sensor: column ``name``, resonance ``f_n_hz`` [Hz] with damping ``zeta``,
    ``gain`` [unit per m/s^2], white noise ``noise`` [unit RMS], ``lsb`` [unit], mains hum of
    ``hum`` [unit] at ``hum_hz``, friction noise ``friction`` [m/s^2 RMS per N at 25 mm/s
    and mu = 1], offset drift ``drift`` [unit/s RMS over trials] (thermal)."""

    name: str = "vibration_V"
    f_n_hz: float = 350.0
    zeta: float = 0.35
    gain: float = 0.02
    noise: float = 2e-3
    lsb: float = 1e-3
    hum: float = 1.5e-3
    hum_hz: float = 50.0
    friction: float = 0.05
    drift: float = 0.02


@dataclasses.dataclass(frozen=True)
class SensorSpec:
    """The rig: the row rate (the vibration channels' rate) ``rate_hz`` [Hz], the vibration
    channels, the pressure channel's rate [Hz], gain [kPa/N], texture gain [kPa/m], noise
    [kPa RMS] and LSB [kPa], the positions' rate [Hz], noise [m RMS] and LSB [m], the contact
    patch width at 1 N ``patch_m`` [m], the pressure footprint's width [m] and the barometer's
    drift [kPa/s RMS over trials]."""

    rate_hz: float = 2200.0
    vibration: tuple[VibrationChannel, ...] = (VibrationChannel(),)
    pressure_rate_hz: float = 100.0
    pressure_kpa_per_n: float = 2.5
    pressure_kpa_per_m: float = 2000.0
    pressure_noise_kpa: float = 0.02
    pressure_lsb_kpa: float = 0.01
    position_rate_hz: float = 150.0
    position_noise_m: float = 2e-5
    position_lsb_m: float = 1e-5
    patch_m: float = 20e-6
    footprint_m: float = 3e-3
    pressure_drift_kpa_s: float = 0.01


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """How trials vary: nominal speed range [m/s] (uniform per trial), relative speed ripple
    (sinusoid of 0.3-1.2 Hz) and wander (OU, relative RMS), normal force range [N] (log-uniform
    per trial) with a relative slow wander, the per-trial gain's log-normal sigma, the slide's
    path length [m] and the rest before and after [s]; the non-stationary onset: the touch-down
    (in the first rest, the force ramps up over 0.15 s from a random instant) rings the
    resonance with ``onset`` [m/s^2 per N, up to, uniform per trial], and the breakaway
    (static to sliding friction) multiplies the friction noise by 1 + ``breakaway`` decaying
    over 0.15 s from the slide's start."""

    speed_m_s: tuple[float, float] = (0.023, 0.027)
    speed_ripple: float = 0.05
    speed_wander: float = 0.04
    force_N: tuple[float, float] = (0.8, 1.25)
    force_wander: float = 0.05
    gain_sigma: float = 0.15
    path_m: float = 0.12
    rest_s: float = 0.4
    onset: float = 2.0
    breakaway: float = 3.0


def ten_textures() -> tuple[TextureSpec, ...]:
    """Ten surfaces in the spirit of a materials set: gratings of close spacings, random
    roughness of several characteristic lengths, and mixtures (pairs chosen to be confusable)."""
    um = 1e-6
    fine = (Roughness(4 * um, 0.3e-3),)
    return (
        TextureSpec("grating_2.0", (Grating(2.0e-3, 40 * um, 0.5, 3.0),), fine, 0.45),
        TextureSpec("grating_1.6", (Grating(1.6e-3, 40 * um, 0.5, 3.0),), fine, 0.45),
        TextureSpec("grating_1.0", (Grating(1.0e-3, 25 * um, 0.4, 2.0),), fine, 0.5),
        TextureSpec("grating_0.75", (Grating(0.75e-3, 25 * um, 0.6, 2.0),), fine, 0.5),
        TextureSpec("rough_0.2", (), (Roughness(12 * um, 0.2e-3, 0.8),), 0.6),
        TextureSpec("rough_0.4", (), (Roughness(15 * um, 0.4e-3, 0.8),), 0.6),
        TextureSpec("rough_1.0", (), (Roughness(20 * um, 1.0e-3, 0.6),), 0.55),
        TextureSpec("rough_1.0_fine", (), (Roughness(20 * um, 1.0e-3, 0.6),
                                           Roughness(5 * um, 0.1e-3, 0.9)), 0.55),
        TextureSpec("mix_2.0_rough", (Grating(2.0e-3, 30 * um, 0.5, 3.0),),
                    (Roughness(10 * um, 0.3e-3, 0.8),), 0.5),
        TextureSpec("mix_1.0_rough", (Grating(1.0e-3, 20 * um, 0.5, 2.0),),
                    (Roughness(10 * um, 0.3e-3, 0.8),), 0.5),
    )


def fabric_textures() -> tuple[TextureSpec, ...]:
    """Another material family, for held-out checks (nothing was tuned on it): woven fabrics
    (two interleaved thread gratings and fibre fuzz), felt, sandpapers (grain-sized roughness),
    corrugated card and silk, with their own friction coefficients."""
    um = 1e-6
    fuzz = Roughness(6 * um, 0.08e-3, 0.7)
    return (
        TextureSpec("denim", (Grating(0.8e-3, 30 * um, 0.55, 2.5, 0.04),
                              Grating(0.4e-3, 12 * um, 0.5, 1.5, 0.04)), (fuzz,), 0.7),
        TextureSpec("canvas", (Grating(1.3e-3, 35 * um, 0.5, 1.5, 0.05),), (fuzz,), 0.6),
        TextureSpec("felt", (), (Roughness(25 * um, 0.6e-3, 0.4), fuzz), 0.8),
        TextureSpec("sandpaper_p80", (), (Roughness(40 * um, 0.2e-3, 0.9),), 0.9),
        TextureSpec("corrugated_card", (Grating(3.5e-3, 60 * um, 0.5, 1.0, 0.01),),
                    (Roughness(5 * um, 0.05e-3, 0.8),), 0.5),
        TextureSpec("silk", (Grating(0.25e-3, 5 * um, 0.5, 1.0, 0.03),),
                    (Roughness(2 * um, 0.05e-3, 0.8),), 0.3),
    )


# ---- the surface ---------------------------------------------------------------------------------
def surface_profile(tex: TextureSpec, length_m: float, rng, *, dx_m: float = PROFILE_DX_M):
    """(x (n,) [m], h (n,) [m]): the height of ``tex`` along a path of ``length_m``, sampled
    every ``dx_m``; a random start phase and layout from ``rng``."""
    n = int(math.ceil(length_m / dx_m)) + 1
    x = np.arange(n) * dx_m
    h = np.zeros(n)
    for g in tex.gratings:
        # The phase advances 2 pi per spacing, with a random walk of the spacing.
        steps = 1.0 + g.jitter * rng.standard_normal(int(length_m / g.spacing_m) + 3)
        knots = np.concatenate([[0.0], np.cumsum(steps)]) * g.spacing_m
        cycles = np.interp(x, knots, np.arange(knots.size))
        phase = 2 * np.pi * (cycles + rng.uniform())
        level = np.cos(np.pi * g.duty)
        sq = 0.5 + 0.5 * np.tanh(g.sharpness * (np.cos(phase) - level))
        h += g.depth_m * (sq - sq.mean())
    for r in tex.roughness:
        k = np.fft.rfftfreq(n, dx_m)
        shape = (1.0 + (2 * np.pi * k * r.length_m) ** 2) ** (-(1.0 + r.hurst) / 2)
        spec = shape * (rng.standard_normal(k.size) + 1j * rng.standard_normal(k.size))
        spec[0] = 0.0
        z = np.fft.irfft(spec, n)
        h += r.rms_m * z / max(float(z.std()), 1e-300)
    return x, h


def gaussian_lowpass(h, dx_m: float, width_m: float) -> np.ndarray:
    """``h`` sampled every ``dx_m`` seen through a Gaussian window of standard deviation
    ``width_m`` [m] (the contact patch), by FFT."""
    n = h.size
    k = np.fft.rfftfreq(n, dx_m)
    return np.fft.irfft(np.fft.rfft(h) * np.exp(-0.5 * (2 * np.pi * k * width_m) ** 2), n)


# ---- the motion ----------------------------------------------------------------------------------
def slide_motion(trial: TrialSpec, fs_hz: float, rng):
    """(t (n,) [s], x (n,) [m] path position, v0 [m/s] nominal speed) at ``fs_hz``: rest, ramp
    up (0.25 s), the slide with ripple and wander, ramp down, rest."""
    v0 = rng.uniform(*trial.speed_m_s)
    ramp = 0.25
    t_slide = trial.path_m / v0
    total = 2 * trial.rest_s + 2 * ramp + t_slide
    n = int(total * fs_hz)
    t = np.arange(n) / fs_hz
    f_r, ph = rng.uniform(0.3, 1.2), rng.uniform(0, 2 * np.pi)
    # Ornstein-Uhlenbeck wander (time constant 0.5 s), relative RMS trial.speed_wander.
    tau, dt = 0.5, 1.0 / fs_hz
    a = math.exp(-dt / tau)
    e = rng.standard_normal(n) * trial.speed_wander * math.sqrt(1 - a * a)

    wander = lfilter([1.0], [1.0, -a], e)
    env = np.clip(np.minimum(t - trial.rest_s, total - trial.rest_s - t) / ramp, 0.0, 1.0)
    v = v0 * env * (1.0 + trial.speed_ripple * np.sin(2 * np.pi * f_r * t + ph) + wander)
    v = np.maximum(v, 0.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    return t, x, v0


# ---- the sensors ---------------------------------------------------------------------------------
def _base_excited_acceleration(u, fs_hz: float, f_n: float, zeta: float):
    """Acceleration [m/s^2] of a mass on a spring-damper (f_n [Hz], zeta) whose base moves by
    u [m] sampled at fs_hz: the base's acceleration (second difference) through the
    transmissibility (2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2), by the bilinear transform
    prewarped at f_n."""
    acc_base = np.gradient(np.gradient(u)) * fs_hz * fs_hz
    wp = 2 * fs_hz * math.tan(2 * np.pi * f_n / (2 * fs_hz))
    b, a = bilinear([2 * zeta * wp, wp * wp], [1.0, 2 * zeta * wp, wp * wp], fs_hz)
    return lfilter(b, a, acc_base)


def _resonance(w, fs_hz: float, f_n: float, zeta: float):
    """White input ``w`` through the band-pass 2 zeta wn s / (s^2 + 2 zeta wn s + wn^2) at
    fs_hz (unit gain at f_n)."""
    wp = 2 * fs_hz * math.tan(2 * np.pi * f_n / (2 * fs_hz))
    b, a = bilinear([2 * zeta * wp, 0.0], [1.0, 2 * zeta * wp, wp * wp], fs_hz)
    return lfilter(b, a, w)


def _quantise(x, lsb: float):
    return np.round(x / lsb) * lsb if lsb > 0 else x


def _hold(t_rows, t_src, values):
    """Values sampled at t_src held (zero-order) at the row times t_rows."""
    idx = np.clip(np.searchsorted(t_src, t_rows + 1e-12, side="right") - 1, 0, len(t_src) - 1)
    return values[idx]


def generate_trial(tex: TextureSpec, sensor: SensorSpec, trial: TrialSpec, rng):
    """(t (n,) [s], columns) of one slide of ``sensor`` over ``tex``: the vibration channels at
    ``sensor.rate_hz``, pressure_kPa and x_E_m, y_E_m, z_E_m held from their own rates."""
    over = 4
    fs_int = over * sensor.rate_hz
    t_int, x_int, v0 = slide_motion(trial, fs_int, rng)
    t = t_int[::over]
    n = t.size
    force0 = math.exp(rng.uniform(*np.log(trial.force_N)))
    x_prof, h = surface_profile(tex, float(x_int[-1]) + 1e-3, rng)
    width = sensor.patch_m * force0 ** (1.0 / 3.0)
    h_patch = gaussian_lowpass(h, PROFILE_DX_M, width)
    # Contact: the pad touches down in the first rest and the force ramps in over 0.15 s.
    t_touch = trial.rest_s * rng.uniform(0.2, 0.6)
    contact = np.clip((t_int - t_touch) / 0.15, 0.0, 1.0)
    u = np.interp(x_int, x_prof, h_patch) * contact
    moving = np.gradient(x_int) > 0
    t_start = float(t_int[np.argmax(moving)])
    burst = 1.0 + trial.breakaway * np.exp(-np.maximum(t_int - t_start, 0.0) / 0.15) * moving
    cols = {}
    for ch in sensor.vibration:
        acc = _base_excited_acceleration(u, fs_int, ch.f_n_hz, ch.zeta)
        # Friction noise: white force ~ mu F v through the same resonance (a band-pass), louder
        # at the breakaway.
        fric = (tex.mu * force0 * np.gradient(x_int) * fs_int / 0.025 * ch.friction
                * rng.standard_normal(t_int.size)) * burst
        acc = acc + _resonance(fric, fs_int, ch.f_n_hz, ch.zeta) * moving
        # The touch-down rings the resonance (a decaying sine from t_touch).
        wn, tau = 2 * np.pi * ch.f_n_hz, np.maximum(t_int - t_touch, 0.0)
        ring = np.exp(-ch.zeta * wn * tau) * np.sin(wn * math.sqrt(1 - ch.zeta ** 2) * tau)
        acc = acc + rng.uniform(0.0, trial.onset) * force0 * ring * (t_int >= t_touch)
        y = resample_poly(acc, 1, over)[:n]          # anti-aliased to the channel's rate
        gain = ch.gain * math.exp(trial.gain_sigma * rng.standard_normal()) * force0 ** 0.5
        y = gain * y + ch.noise * rng.standard_normal(n)
        y += ch.hum * np.sin(2 * np.pi * ch.hum_hz * t + rng.uniform(0, 2 * np.pi))
        y += rng.normal(0.0, 0.05) + ch.drift * rng.standard_normal() * t   # offset, drift
        cols[ch.name] = _quantise(y, ch.lsb)
    # Pressure at its own rate: the force (slow wander) and the texture under the footprint.
    tp = np.arange(0.0, t[-1], 1.0 / sensor.pressure_rate_hz)
    xp = np.interp(tp, t_int, x_int)
    h_foot = gaussian_lowpass(h, PROFILE_DX_M, sensor.footprint_m)
    wander = 1 + trial.force_wander * np.sin(2 * np.pi * rng.uniform(0.1, 0.4) * tp
                                              + rng.uniform(0, 2 * np.pi))
    on = np.interp(tp, t_int, contact)
    p = (ATMOSPHERE_KPA + sensor.pressure_kpa_per_n * force0 * wander * on
         + sensor.pressure_kpa_per_m * np.interp(xp, x_prof, h_foot) * on
         + sensor.pressure_drift_kpa_s * rng.standard_normal() * tp
         + sensor.pressure_noise_kpa * rng.standard_normal(tp.size))
    cols["pressure_kPa"] = _hold(t, tp, _quantise(p, sensor.pressure_lsb_kpa))
    # Positions p_WE at their own rate: a straight path at a random heading in the plane.
    tq = np.arange(0.0, t[-1], 1.0 / sensor.position_rate_hz)
    xq = np.interp(tq, t_int, x_int)
    heading = rng.uniform(0, 2 * np.pi)
    start = np.array([0.15, -0.05, 0.04]) + rng.uniform(-0.01, 0.01, 3)
    direction = np.array([math.cos(heading), math.sin(heading), 0.0])
    for j, name in enumerate(POSITION_COLUMNS):
        q = start[j] + direction[j] * xq + sensor.position_noise_m * rng.standard_normal(tq.size)
        cols[name] = _hold(t, tq, _quantise(q, sensor.position_lsb_m))
    return t, cols, {"speed_m_s": v0, "force_N": force0}


def trial_rng(seed: int, texture_index: int, trial: int):
    """The generator of one trial: seeded by (set seed, texture index, trial)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(texture_index),
                                                         int(trial)]))


def write_generated_set(out, *, textures: Sequence[TextureSpec] | None = None, trials: int = 10,
                        sensor: SensorSpec = SensorSpec(), trial: TrialSpec = TrialSpec(),
                        seed: int = 0, first_trial: int = 0,
                        session: str | None = None) -> list[Path]:
    """Write ``trials`` recordings per texture as ``out/<texture>/[<session>/]trial_NNN.csv``
    (palpate.io.recordings format); trial k of texture i is seeded by (seed, i, k), k from
    ``first_trial``. Returns the files."""
    textures = ten_textures() if textures is None else tuple(textures)
    files = []
    for i, tex in enumerate(textures):
        folder = Path(out) / tex.name / (session or "")
        for k in range(first_trial, first_trial + int(trials)):
            t, cols, _ = generate_trial(tex, sensor, trial, trial_rng(seed, i, k))
            files.append(write_recording(folder / f"trial_{k:03d}.csv", t, cols))
    return files


__all__ = ["Grating", "PROFILE_DX_M", "Roughness", "SensorSpec", "TextureSpec", "TrialSpec",
           "VibrationChannel", "fabric_textures", "gaussian_lowpass", "generate_trial",
           "slide_motion", "surface_profile", "ten_textures", "trial_rng", "write_generated_set"]
