"""Texture features of recorded slides and the classifiers learnt from them (pure numpy/scipy).

A recorded slide is a set of channels sampled at a common rate (time t [s]) and, when the
recording holds where the pad was, the end-effector position p_WE (n, 3) [m] in W (base frame).
The slide's *arc length* s(t) [m] follows from the smoothed positions, so the measured speed
(not a nominal one) turns time into distance along the surface.

Features (:func:`slide_features`, defined by a :class:`FeatureDef` that a model file stores):

1. The steady slide: the longest run of samples moving faster than half the typical speed
   (:func:`slide_window`), trimmed by ``trim_s`` at both ends.
2. Each channel resampled on a uniform grid of s (spacing = speed / rate): a grating of spacing
   lambda is then a line at spatial frequency 1 / lambda whatever the speed and its ripple.
3. Welch PSD in spatial frequency k [1/m] (Hann segments of ``segment_m`` of path, linear
   detrend); the axes of one sensor (``ax_S_mps2``, ``ay_S_mps2``, ``az_S_mps2``) are one group
   whose PSDs are summed (independent of how the vibration projects on the axes).
4. Per group: log10 of each log-spaced band's share of the energy between ``k_min`` and the
   group's own upper limit (``group_k_max_per_m``: below its spatial Nyquist, 0.45 x its
   effective rate / the slide speed; issue 28) (the spectrum's shape: free of the gain, which
   grows with normal force and speed),
   and log10 of the group's in-band energy over the pressure group's (normalisation by pressure:
   the IMU's vibration relative to the barometer's, both driven by the same edge motion, so the
   force and speed scale cancel). Without a pressure channel the level feature is left out.

The spectra are taken once per recording (:func:`slide_spectra`, :class:`SlideSpectra`), so
any band (:func:`band_features`) and the baseline's Hz bands (:func:`baseline_features`) are
cheap integrals over them.

Classifiers: :class:`LogisticRegression` (multinomial, L2-regularised, z-scored features, fit by
L-BFGS on the exact gradient) and the baseline of the issue, :func:`welch_hz_features` (log band
powers of Welch spectra in *time* frequency) with :class:`NearestCentroid`
(palpate.systems.texture_features).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from typing import Mapping, Sequence

import numpy as np
from scipy.optimize import minimize
from scipy.signal import welch


@dataclasses.dataclass(frozen=True)
class FeatureDef:
    """What :func:`slide_features` computes (stored in the model file).

    channels: names of the channels, in order; rate_hz: the common rate they are resampled to;
    k_min_per_m, k_max_per_m, n_bands: the log-spaced spatial bands; segment_m: Welch segment
    length along the path [m]; trim_s: cut from both ends of the steady slide [s];
    pressure_channel: the channel the levels are normalised by (ignored when absent);
    absolute_levels: add each group's log10 in-band energy (level information that real
    textures may carry, at the price of the speed/force invariance; off by default);
    assumed_speed_m_s: the slide speed of recordings without end-effector positions (0: such
    recordings are refused).
    """

    channels: tuple[str, ...]
    rate_hz: float
    k_min_per_m: float = 150.0
    k_max_per_m: float = 1250.0
    n_bands: int = 16
    segment_m: float = 0.025
    trim_s: float = 0.2
    pressure_channel: str = "pressure_kPa"
    absolute_levels: bool = False
    assumed_speed_m_s: float = 0.0
    # Per-group upper band limits [1/m] (the adaptive band: below each group's spatial Nyquist
    # at the set's fastest slide); a group not listed uses k_max_per_m.
    group_k_max_per_m: tuple[tuple[str, float], ...] = ()
    # Upper limit of the baseline's Hz bands [Hz] (0: 0.45 x rate_hz).
    baseline_f_max_hz: float = 0.0

    def groups(self) -> list[tuple[str, list[int]]]:
        """(group name, channel indices): axes x/y/z of one sensor form a group."""
        return channel_groups(self.channels)

    def feature_names(self) -> list[str]:
        out = []
        groups = self.groups()
        has_p = any(g == self.pressure_channel for g, _ in groups)
        for g, _ in groups:
            out += [f"{g}:band{j}" for j in range(self.n_bands)]
            if has_p and g != self.pressure_channel:
                out.append(f"{g}:log10_energy_over_pressure")
            if self.absolute_levels:
                out.append(f"{g}:log10_energy")
        return out

    def edges(self, group: str | None = None) -> np.ndarray:
        """Log-spaced band edges [1/m] of ``group`` (its own upper limit when it has one)."""
        k_max = dict(self.group_k_max_per_m).get(group, self.k_max_per_m)
        k_max = min(self.k_max_per_m, k_max)
        return np.geomspace(self.k_min_per_m, max(k_max, 1.5 * self.k_min_per_m),
                            self.n_bands + 1)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["channels"] = list(self.channels)
        d["group_k_max_per_m"] = dict(self.group_k_max_per_m)
        return d

    @classmethod
    def from_json(cls, data: Mapping) -> "FeatureDef":
        fields = {f.name for f in dataclasses.fields(cls)}
        d = {k: v for k, v in data.items() if k in fields}
        d["channels"] = tuple(d["channels"])
        d["group_k_max_per_m"] = tuple((str(k), float(v)) for k, v in
                                       dict(d.get("group_k_max_per_m") or {}).items())
        return cls(**d)


_AXIS = re.compile(r"^([a-z]+)[xyz](_.+)$")


def channel_groups(channels: Sequence[str]) -> list[tuple[str, list[int]]]:
    """Group the axes of one sensor: ``ax_S_mps2, ay_S_mps2, az_S_mps2`` -> ``a*_S_mps2``;
    every other channel is its own group. Order of first appearance."""
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(channels):
        m = _AXIS.match(name)
        key = f"{m.group(1)}*{m.group(2)}" if m else name
        groups.setdefault(key, []).append(i)
    # A lone "axis" (e.g. a column called 'tx_raw') is just a channel under its own name.
    return [(key if len(ix) > 1 else channels[ix[0]], ix) for key, ix in groups.items()]


# ---- the slide in space ------------------------------------------------------------------------
def arc_length(t, p_W, smooth_s: float = 0.3) -> np.ndarray:
    """Arc length s(t) [m] of positions p_W (n, 3) [m] sampled at t (n,) [s], after a centred
    moving average over ``smooth_s`` (servo quantisation makes raw positions step); monotone."""
    t = np.asarray(t, float)
    p = np.asarray(p_W, float)
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(smooth_s / dt)))
    if w > 1:
        pad = np.pad(p, ((w // 2, w - 1 - w // 2), (0, 0)), mode="edge")
        c = np.vstack([np.zeros((1, 3)), np.cumsum(pad, axis=0)])
        p = (c[w:] - c[:-w]) / w
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)])


def slide_window(t, s, *, trim_s: float = 0.2) -> tuple[int, int]:
    """Indices [i0, i1) of the steady slide: the longest run of samples moving faster than half
    the 75th percentile of the speed ds/dt, trimmed by ``trim_s`` at both ends."""
    t, s = np.asarray(t, float), np.asarray(s, float)
    v = np.gradient(s, t)
    ref = float(np.percentile(v, 75))
    if not ref > 0:
        raise ValueError("the pad does not move in this recording (speed 0 from x_E, y_E, z_E)")
    moving = np.concatenate([[False], v > 0.5 * ref, [False]])
    edges = np.flatnonzero(np.diff(moving.astype(np.int8)))
    starts, ends = edges[::2], edges[1::2]
    j = int(np.argmax(ends - starts))              # the first longest run
    best = (int(starts[j]), int(ends[j]))
    dt = float(np.median(np.diff(t)))
    k = int(round(trim_s / dt))
    i0, i1 = best[0] + k, best[1] - k
    if i1 - i0 < 8:
        raise ValueError(f"the steady slide holds {max(0, i1 - i0)} samples; need at least 8")
    return i0, i1


def _detrend_linear(x):
    """The least-squares line removed along the last axis (scipy's ``detrend='linear'``,
    vectorised: the same values to rounding, without a lstsq per segment)."""
    n = x.shape[-1]
    u = np.arange(n) - 0.5 * (n - 1)
    xm = x.mean(axis=-1, keepdims=True)
    slope = (x @ u)[..., None] / float(u @ u)
    return x - xm - slope * u


def _spatial_psd(x_s, ds: float, segment_m: float):
    n = x_s.shape[0]
    nper = int(max(16, min(round(segment_m / ds), n)))
    k, P = welch(x_s, fs=1.0 / ds, window="hann", nperseg=nper, noverlap=nper // 2,
                 detrend=_detrend_linear, axis=0, scaling="density")
    return k, P


def _band_energy(k, P, edges) -> np.ndarray:
    """Integral of the piecewise-linear PSD P(k) over each band [edges[j], edges[j+1]]
    (zero outside k's range)."""
    k, P = np.asarray(k, float), np.asarray(P, float)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * np.diff(k))])
    e = np.asarray(edges, float)
    i = np.clip(np.searchsorted(k, e) - 1, 0, k.size - 2)
    frac = np.clip((e - k[i]) / (k[i + 1] - k[i]), 0.0, 1.0)
    p_e = P[i] + frac * (P[i + 1] - P[i])
    at = cum[i] + 0.5 * (P[i] + p_e) * frac * (k[i + 1] - k[i])
    at = np.where(e <= k[0], 0.0, np.where(e >= k[-1], cum[-1], at))
    return np.diff(at)


@dataclasses.dataclass
class SlideSpectra:
    """What a recording's features are computed from, once (any band is then cheap).

    spatial: group -> (k [1/m], PSD per 1/m) over the steady slide on a uniform grid of arc
    length; hz: group -> (f [Hz], PSD per Hz) of the same samples in time (the baseline's);
    speed_m_s: mean speed over the steady slide; speed_p95_m_s: its 95th percentile (from
    ds/dt smoothed over 0.1 s); rate_hz: the recording's row rate; group_rate_hz: each group's
    effective rate [Hz] (a channel held from a slower sensor changes value at its own rate)."""

    spatial: dict
    hz: dict
    speed_m_s: float
    speed_p95_m_s: float
    rate_hz: float
    group_rate_hz: dict

    def cumulative(self, which: str = "spatial") -> dict:
        """Per group, the running integral of the spatial (or ``"hz"``) PSD over k (or f)."""
        spectra = self.spatial if which == "spatial" else self.hz
        return {g: _cumulative(np.asarray(k, float), np.asarray(P, float))
                for g, (k, P) in spectra.items()}

    def spatial_nyquist(self) -> dict:
        """Per group, the highest spatial frequency it resolves [1/m] at the fast end of the
        slide: 0.45 x its effective rate / the 95th-percentile speed."""
        return {g: 0.45 * r / self.speed_p95_m_s for g, r in self.group_rate_hz.items()}


def effective_rate(x, rate_hz: float) -> float:
    """The rate [Hz] at which the columns of ``x`` (n, c) are sampled, at most ``rate_hz``: a
    channel held from a slower sensor repeats each value for rate / its rate rows. The median
    run between value changes (any column) gives it, robust to a quantised value that happens
    to repeat."""
    x = np.asarray(x, float).reshape(len(x), -1)
    change = np.flatnonzero(np.any(np.diff(x, axis=0) != 0, axis=1))
    if change.size < 3:
        return 1.0
    return float(rate_hz / max(1.0, float(np.median(np.diff(change)))))


def slide_spectra(t, X, s, channels: Sequence[str], *, segment_m: float = 0.025,
                  trim_s: float = 0.2, hz_segment_s: float = 1.28) -> SlideSpectra:
    """:class:`SlideSpectra` of one slide: X (n, C) channels (``channels`` order) at uniform
    times t (n,) [s]; s (n,) arc length [m]. Welch, Hann, 50 % overlap, linear detrend;
    spatial segments of ``segment_m`` of path, time segments of ``hz_segment_s``."""
    t, X, s = np.asarray(t, float), np.asarray(X, float), np.asarray(s, float)
    rate = 1.0 / float(np.median(np.diff(t)))
    i0, i1 = slide_window(t, s, trim_s=trim_s)
    tt, ss, XX = t[i0:i1], s[i0:i1], X[i0:i1]
    speed = float((ss[-1] - ss[0]) / (tt[-1] - tt[0]))
    w = max(1, int(round(0.1 * rate)))
    v = np.gradient(ss, tt)
    if w > 1:
        c = np.concatenate([[0.0], np.cumsum(v)])
        v = (c[w:] - c[:-w]) / w
    p95 = float(max(np.percentile(v, 95), speed))
    ds = speed / rate
    grid = np.arange(ss[0], ss[-1], ds)
    s_mono = ss + 1e-12 * np.arange(ss.size)          # strictly increasing for interpolation
    Xs = np.column_stack([np.interp(grid, s_mono, XX[:, c]) for c in range(XX.shape[1])])
    k, P = _spatial_psd(Xs, ds, segment_m)
    nper = int(max(16, min(round(hz_segment_s * rate), XX.shape[0])))
    f, Ph = welch(XX, fs=rate, window="hann", nperseg=nper, noverlap=nper // 2,
                  detrend=_detrend_linear, axis=0, scaling="density")
    groups = channel_groups(channels)
    # Kept as float32 (a set's spectra stay in memory; 7 digits are ample for band shares).
    k, f = k.astype(np.float32), f.astype(np.float32)
    return SlideSpectra(spatial={g: (k, P[:, ix].sum(axis=1).astype(np.float32))
                                 for g, ix in groups},
                        hz={g: (f, Ph[:, ix].sum(axis=1).astype(np.float32))
                            for g, ix in groups},
                        speed_m_s=speed, speed_p95_m_s=p95, rate_hz=rate,
                        group_rate_hz={g: effective_rate(XX[:, ix], rate) for g, ix in groups})


def spatial_spectra(t, X, s, fdef: FeatureDef):
    """Per channel group the spatial PSD over the steady slide: ({group: (k [1/m], P)},
    mean speed [m/s]). X (n, C) channels at times t (n,) [s]; s (n,) arc length [m]."""
    sp = slide_spectra(t, X, s, fdef.channels, segment_m=fdef.segment_m, trim_s=fdef.trim_s)
    return sp.spatial, sp.speed_m_s


def _cumulative(k, P) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * np.diff(k))])


def _band_energy_cum(k, cum, edges) -> np.ndarray:
    """Band energies from the cumulative integral ``cum`` of a PSD over ``k`` (linear between
    bins: the same as :func:`_band_energy` to the PSD's curvature within a bin)."""
    return np.diff(np.interp(edges, k, cum))


def band_features(sp: SlideSpectra, fdef: FeatureDef) -> np.ndarray:
    """The feature vector of one slide from its spectra (module docstring, step 4),
    ``fdef.feature_names()`` order."""
    cum = sp.cumulative()
    energy = {g: _band_energy_cum(np.asarray(k, float), cum[g], _edges(fdef, g))
              for g, (k, _) in sp.spatial.items()}
    total = {g: max(float(e.sum()), 1e-300) for g, e in energy.items()}
    has_p = fdef.pressure_channel in energy
    feats = []
    for g, _ in fdef.groups():
        feats.extend(np.log10(energy[g] / total[g] + 1e-6))
        if has_p and g != fdef.pressure_channel:
            feats.append(math.log10(total[g] / total[fdef.pressure_channel]))
        if fdef.absolute_levels:
            feats.append(math.log10(total[g]))
    return np.asarray(feats)


@functools.lru_cache(maxsize=256)
def _geomspace(lo: float, hi: float, n: int) -> np.ndarray:
    out = np.geomspace(lo, hi, n + 1)
    out.flags.writeable = False
    return out


def _edges(fdef: FeatureDef, group: str) -> np.ndarray:
    k_max = min(fdef.k_max_per_m, dict(fdef.group_k_max_per_m).get(group, fdef.k_max_per_m))
    return _geomspace(fdef.k_min_per_m, max(k_max, 1.5 * fdef.k_min_per_m), fdef.n_bands)


def slide_features(t, X, s, fdef: FeatureDef) -> np.ndarray:
    """The feature vector of one slide (module docstring, steps 1-4), ``fdef.feature_names()``
    order. X (n, C) channels in ``fdef.channels`` order at times t (n,) [s]; s (n,) [m]."""
    sp = slide_spectra(t, X, s, fdef.channels, segment_m=fdef.segment_m, trim_s=fdef.trim_s)
    return band_features(sp, fdef)


# ---- the baseline: Welch band powers in time frequency -----------------------------------------
def baseline_features(sp: SlideSpectra, f_max_hz: float, *, n_bands: int = 16,
                      f_min_hz: float = 1.0) -> np.ndarray:
    """The issue's baseline features from a slide's Hz spectra: per channel group, log10 of the
    Welch PSD's energy in ``n_bands`` log-spaced bands from ``f_min_hz`` to ``f_max_hz``."""
    edges = _geomspace(f_min_hz, f_max_hz, n_bands)
    cum = sp.cumulative("hz")
    return np.concatenate([np.log10(_band_energy_cum(np.asarray(f, float), cum[g], edges)
                                    + 1e-30) for g, (f, _) in sp.hz.items()])


def welch_hz_features(X, rate_hz: float, channels: Sequence[str], *, n_bands: int = 16,
                      f_min_hz: float = 1.0, segment_s: float = 1.28) -> np.ndarray:
    """The issue's baseline features: per channel group, log10 of the Welch PSD's energy in
    ``n_bands`` log-spaced bands from ``f_min_hz`` to 0.9 x Nyquist [Hz] (no speed, no
    normalisation). X (n, C) over the slide at ``rate_hz``."""
    X = np.asarray(X, float)
    nper = int(max(16, min(round(segment_s * rate_hz), X.shape[0])))
    f, P = welch(X, fs=rate_hz, window="hann", nperseg=nper, noverlap=nper // 2,
                 detrend="linear", axis=0, scaling="density")
    edges = np.geomspace(f_min_hz, 0.45 * rate_hz, n_bands + 1)
    feats = []
    for _, ix in channel_groups(channels):
        feats.extend(np.log10(_band_energy(f, P[:, ix].sum(axis=1), edges) + 1e-30))
    return np.asarray(feats)


# ---- multinomial logistic regression -----------------------------------------------------------
class LogisticRegression:
    """Multinomial logistic regression with an L2 penalty on the weights (not the biases), on
    z-scored features; fitted by L-BFGS (scipy.optimize) on the mean cross-entropy plus
    ``l2 / 2 * |W|^2``. Deterministic (starts from zero)."""

    def __init__(self, l2: float = 1e-2):
        self.l2 = float(l2)
        self.classes_: list[str] = []
        self.mean_ = self.scale_ = self.W_ = self.b_ = None

    def fit(self, X, y, *, init: "LogisticRegression | None" = None) -> "LogisticRegression":
        """Fit on X (n, d) and labels y; ``init``: a fitted model of the same classes and
        features to start from (leave-one-out folds converge in a few steps from the full fit;
        the optimum is the same)."""
        X = np.asarray(X, float)
        y = list(y)
        if X.ndim != 2 or X.shape[0] != len(y) or X.shape[0] == 0:
            raise ValueError(f"fit: X {X.shape} and {len(y)} labels do not match")
        self.classes_ = sorted(set(y))
        C, (n, d) = len(self.classes_), X.shape
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        Z = (X - self.mean_) / self.scale_
        Y = np.zeros((n, C))
        Y[np.arange(n), [self.classes_.index(c) for c in y]] = 1.0
        lam = self.l2

        def loss(theta):
            W, b = theta[:C * d].reshape(C, d), theta[C * d:]
            logits = Z @ W.T + b
            logits -= logits.max(axis=1, keepdims=True)
            logp = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
            G = (np.exp(logp) - Y) / n
            f = -np.sum(Y * logp) / n + 0.5 * lam * np.sum(W * W)
            gW = G.T @ Z + lam * W
            return f, np.concatenate([gW.ravel(), G.sum(axis=0)])

        theta0 = np.zeros(C * d + C)
        if (init is not None and init.W_ is not None and init.classes_ == self.classes_
                and init.W_.shape == (C, d)):
            # The same linear function in this fit's z-scores.
            W0 = init.W_ * (self.scale_ / init.scale_)
            b0 = init.b_ + init.W_ @ ((self.mean_ - init.mean_) / init.scale_)
            theta0 = np.concatenate([W0.ravel(), b0])
        res = minimize(loss, theta0, jac=True, method="L-BFGS-B",
                       options={"maxiter": 2000, "gtol": 1e-9})
        self.W_, self.b_ = res.x[:C * d].reshape(C, d), res.x[C * d:]
        return self

    def predict_proba(self, X) -> np.ndarray:
        if self.W_ is None:
            raise ValueError("the classifier is not fitted: call fit(X, y) first")
        Z = (np.atleast_2d(np.asarray(X, float)) - self.mean_) / self.scale_
        logits = Z @ self.W_.T + self.b_
        logits -= logits.max(axis=1, keepdims=True)
        p = np.exp(logits)
        return p / p.sum(axis=1, keepdims=True)

    def predict(self, X) -> list[str]:
        return [self.classes_[i] for i in np.argmax(self.predict_proba(X), axis=1)]

    def to_json(self) -> dict:
        return {"kind": "multinomial_logistic_l2", "l2": self.l2, "classes": self.classes_,
                "mean": self.mean_.tolist(), "scale": self.scale_.tolist(),
                "W": self.W_.tolist(), "b": self.b_.tolist()}

    @classmethod
    def from_json(cls, data: Mapping) -> "LogisticRegression":
        m = cls(float(data["l2"]))
        m.classes_ = list(data["classes"])
        m.mean_ = np.asarray(data["mean"], float)
        m.scale_ = np.asarray(data["scale"], float)
        m.W_ = np.asarray(data["W"], float)
        m.b_ = np.asarray(data["b"], float)
        if m.W_.shape != (len(m.classes_), m.mean_.size) or m.b_.size != len(m.classes_):
            raise ValueError(f"weights {m.W_.shape} do not match {len(m.classes_)} classes and "
                             f"{m.mean_.size} features")
        return m


__all__ = ["FeatureDef", "LogisticRegression", "SlideSpectra", "arc_length", "band_features",
           "baseline_features", "channel_groups", "effective_rate", "slide_features",
           "slide_spectra", "slide_window", "spatial_spectra", "welch_hz_features"]
