"""Spectral features of sliding streams, spatial frequency, and a texture classifier (thesis 5.3).

The thesis reads the textures off the frequency of the barometer's pressure changes and of the
accelerometer's and gyroscope's vibrations (figures 5.122-5.129: "Texture C has a lower frequency
while Texture D has a higher frequency which matches their gratings"). Made quantitative here:

- :func:`welch_psd`: Welch power spectral density of a stream over the sliding window (linear
  trend removed per segment: the ramp's slope drifts the readings slowly), Hann segments.
  Segments span a fixed *path length* (``segment_m``), so the spatial resolution is the same at
  every sliding speed. A 3-axis stream's PSD is the sum over its axes (independent of how the
  vibration projects on S).
- :func:`dominant_frequency`: the highest PSD peak in a band, refined by a parabola through the
  log-PSD at the peak bin and its neighbours [Hz].
- :func:`band_energies`: the PSD integrated over bands [units^2].
- spatial frequency ``k = f / v`` [1/m] (v the sliding speed along the surface [m/s]): a grating
  of spacing lambda vibrates at k = 1 / lambda whatever the speed.
- :func:`texture_features`: per stream (pressure, accelerometer, gyroscope), the fraction of the
  spectral energy in log-spaced spatial-frequency bands (log10) and log10 of the dominant spatial
  frequency: shape features, free of the speed's effect on amplitudes.
- :class:`NearestCentroid`: z-scored nearest-centroid classifier; :func:`confusion_matrix`;
  :func:`synthetic_dataset` / :func:`train_classifier`: features of synthetic slides (the pure
  excitation core with the station's sensor models) for training and evaluation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np
from scipy.signal import welch

from palpate.systems.slide_streams import SlideStreams
from palpate.systems.texture import TEXTURES, ExcitationParams, synthetic_slide

#: Spatial-frequency band of the features [1/m]: 150 /m (6.7 mm) to 1250 /m (0.8 mm), which the
#: 50 Hz barometer resolves up to 31 mm/s and the 100 Hz IMU up to 62 mm/s.
K_MIN_PER_M, K_MAX_PER_M = 150.0, 1250.0
#: Number of log-spaced feature bands between K_MIN and K_MAX.
N_BANDS = 12
#: Path length of one Welch segment [m] (spatial resolution ~ 1 / 25 mm = 40 /m).
SEGMENT_M = 0.025
STREAMS = ("pressure", "accel", "gyro")


def welch_psd(x, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (f [Hz], P [units^2/Hz]) of ``x`` (n,) or (n, k): Hann segments of ``nperseg``
    (clipped to n), 50 % overlap, linear detrend; a multi-axis stream's PSDs are summed."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    nper = int(max(8, min(nperseg, n)))
    f, P = welch(x, fs=fs, window="hann", nperseg=nper, noverlap=nper // 2, detrend="linear",
                 axis=0, scaling="density")
    return f, P.sum(axis=1)


def dominant_frequency(f, P, f_lo: float = 0.0, f_hi: float = math.inf) -> float:
    """Frequency [Hz] of the highest PSD bin within [f_lo, f_hi], refined by a parabola through
    log P at that bin and its neighbours (NaN if the band holds no bin)."""
    f, P = np.asarray(f, float), np.asarray(P, float)
    band = np.flatnonzero((f >= f_lo) & (f <= f_hi))
    if band.size == 0:
        return float("nan")
    i = int(band[np.argmax(P[band])])
    if 0 < i < len(f) - 1 and np.all(P[i - 1:i + 2] > 0):
        a, b, c = np.log(P[i - 1:i + 2])
        den = a - 2 * b + c
        if den < 0:
            shift = 0.5 * (a - c) / den
            return float(f[i] + np.clip(shift, -0.5, 0.5) * (f[1] - f[0]))
    return float(f[i])


def band_energies(f, P, edges: Sequence[float]) -> np.ndarray:
    """Energy of the PSD in each band [edges[j], edges[j+1]) (trapezoid over bins on a fine
    interpolation so narrow bands get their share) [units^2]."""
    f, P = np.asarray(f, float), np.asarray(P, float)
    edges = np.asarray(edges, float)
    out = np.zeros(len(edges) - 1)
    for j in range(len(edges) - 1):
        g = np.linspace(edges[j], edges[j + 1], 33)
        out[j] = np.trapezoid(np.interp(g, f, P, left=0.0, right=0.0), g)
    return out


def spatial_edges(k_min: float = K_MIN_PER_M, k_max: float = K_MAX_PER_M,
                  n: int = N_BANDS) -> np.ndarray:
    """Log-spaced spatial-frequency band edges [1/m]."""
    return np.geomspace(k_min, k_max, n + 1)


@dataclasses.dataclass
class StreamSpectrum:
    """A stream's spectrum over the slide: f [Hz], P, k = f / v [1/m], dominant f and k."""

    name: str
    f: np.ndarray
    P: np.ndarray
    k: np.ndarray
    f_dominant: float
    k_dominant: float


def stream_spectra(streams: SlideStreams, *, names: Sequence[str] = STREAMS + ("mag",),
                   segment_m: float = SEGMENT_M) -> dict[str, StreamSpectrum]:
    """Welch spectra of the named streams over the sliding window, with their dominant
    frequency in the feature band (K_MIN..K_MAX converted to Hz at the sliding speed)."""
    v = float(streams.speed_m_s)
    if not v > 0:
        raise ValueError(f"sliding speed {v} m/s is not positive")
    out = {}
    for name in names:
        x, fs = streams.segment(name)
        f, P = welch_psd(x, fs, nperseg=int(round(fs * segment_m / v)))
        fd = dominant_frequency(f, P, K_MIN_PER_M * v, K_MAX_PER_M * v)
        out[name] = StreamSpectrum(name, f, P, f / v, fd, fd / v)
    return out


def texture_features(streams: SlideStreams, *, edges=None,
                     segment_m: float = SEGMENT_M) -> np.ndarray:
    """The classifier's feature vector: for pressure, accel and gyro, log10 of the fraction of
    energy in each spatial band (``edges`` [1/m], default :func:`spatial_edges`) and log10 of
    the dominant spatial frequency [1/m]: 3 * (N_BANDS + 1) values."""
    edges = spatial_edges() if edges is None else np.asarray(edges, float)
    spectra = stream_spectra(streams, names=STREAMS, segment_m=segment_m)
    feats = []
    for name in STREAMS:
        s = spectra[name]
        e = band_energies(s.k, s.P * streams.speed_m_s, edges)   # P per (1/m): P(f) df = P v dk
        frac = e / max(float(e.sum()), 1e-300)
        feats.extend(np.log10(frac + 1e-6))
        feats.append(math.log10(s.k_dominant) if np.isfinite(s.k_dominant) and s.k_dominant > 0
                     else math.log10(K_MIN_PER_M))
    return np.asarray(feats)


def feature_names(n_bands: int = N_BANDS) -> list[str]:
    """Names of :func:`texture_features`'s entries."""
    out = []
    for name in STREAMS:
        out += [f"{name}_band{j}" for j in range(n_bands)] + [f"{name}_log10_k_dominant"]
    return out


class NearestCentroid:
    """Nearest class centroid in z-scored feature space (per-feature mean and std of the
    training set; features with zero spread are ignored)."""

    def __init__(self):
        self.classes_: list[str] = []
        self.mean_ = self.scale_ = self.centroids_ = None

    def fit(self, X, y) -> "NearestCentroid":
        X = np.asarray(X, float)
        y = list(y)
        if X.ndim != 2 or X.shape[0] != len(y) or X.shape[0] == 0:
            raise ValueError(f"fit: X {X.shape} and {len(y)} labels do not match")
        self.classes_ = sorted(set(y))
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, np.inf)
        Z = (X - self.mean_) / self.scale_
        lab = np.asarray(y)
        self.centroids_ = np.stack([Z[lab == c].mean(axis=0) for c in self.classes_])
        return self

    def distances(self, X) -> np.ndarray:
        """(n, classes) Euclidean distances to each centroid in z-scored space."""
        if self.centroids_ is None:
            raise ValueError("the classifier is not fitted: call fit(X, y) first")
        Z = (np.atleast_2d(np.asarray(X, float)) - self.mean_) / self.scale_
        return np.linalg.norm(Z[:, None, :] - self.centroids_[None], axis=2)

    def predict(self, X) -> list[str]:
        d = self.distances(X)
        return [self.classes_[i] for i in np.argmin(d, axis=1)]

    def to_json(self) -> dict:
        return {"classes": self.classes_, "mean": self.mean_.tolist(),
                "scale": [float(s) if np.isfinite(s) else None for s in self.scale_],
                "centroids": self.centroids_.tolist(), "features": feature_names()}

    @classmethod
    def from_json(cls, data: Mapping) -> "NearestCentroid":
        c = cls()
        c.classes_ = list(data["classes"])
        c.mean_ = np.asarray(data["mean"], float)
        c.scale_ = np.asarray([np.inf if s is None else s for s in data["scale"]], float)
        c.centroids_ = np.asarray(data["centroids"], float)
        return c


def confusion_matrix(y_true, y_pred, labels: Sequence[str]) -> np.ndarray:
    """Counts C[i, j] of runs of true class labels[i] predicted as labels[j]."""
    index = {c: i for i, c in enumerate(labels)}
    C = np.zeros((len(labels), len(labels)), dtype=int)
    for t, p in zip(y_true, y_pred):
        C[index[t], index[p]] += 1
    return C


def accuracy(y_true, y_pred, among: Sequence[str] | None = None) -> float:
    """Fraction of correct predictions (only over runs whose true class is in ``among``)."""
    pairs = [(t, p) for t, p in zip(y_true, y_pred) if among is None or t in among]
    if not pairs:
        return float("nan")
    return sum(t == p for t, p in pairs) / len(pairs)


__all__ = [
    "K_MAX_PER_M", "K_MIN_PER_M", "N_BANDS", "NearestCentroid", "SEGMENT_M", "STREAMS",
    "StreamSpectrum", "accuracy", "band_energies", "confusion_matrix",
    "dominant_frequency", "feature_names", "spatial_edges", "stream_spectra",
    "synthetic_dataset", "texture_features", "train_classifier", "welch_psd",
]


# ----------------------------------------------------------------------------------------------
# Training and evaluation on synthetic slides (the pure excitation core, many runs)
# ----------------------------------------------------------------------------------------------

def synthetic_dataset(surface, scenario, *, textures: Sequence[str], speeds_m_s: Sequence[float],
                      seeds: Sequence[int], x_start: float, x_end: float, y0: float = 0.0,
                      params=None):
    """Features of synthetic slides (palpate.systems.texture.synthetic_slide) for every
    (texture, speed, seed): (X (n, features), labels (n,), runs [(texture, speed, seed)])."""
    params = ExcitationParams() if params is None else params
    X, y, runs = [], [], []
    for name in textures:
        for v in speeds_m_s:
            for seed in seeds:
                st = synthetic_slide(TEXTURES[name], surface, scenario, speed_m_s=float(v),
                                     seed=int(seed), x_start=x_start, x_end=x_end, y0=y0,
                                     params=params)
                X.append(texture_features(st))
                y.append(name)
                runs.append((name, float(v), int(seed)))
    return np.asarray(X), y, runs


def train_classifier(surface, scenario, *, speeds_m_s: Sequence[float],
                     seeds: Sequence[int] = (1000, 1001, 1002), x_start: float, x_end: float,
                     y0: float = 0.0, textures: Sequence[str] = ("A", "B", "C", "D"),
                     params=None) -> NearestCentroid:
    """A :class:`NearestCentroid` fitted on synthetic slides of ``textures`` at ``speeds_m_s``
    with noise ``seeds`` (keep them disjoint from the seeds it is evaluated on)."""
    X, y, _ = synthetic_dataset(surface, scenario, textures=textures, speeds_m_s=speeds_m_s,
                                seeds=seeds, x_start=x_start, x_end=x_end, y0=y0, params=params)
    return NearestCentroid().fit(X, y)
