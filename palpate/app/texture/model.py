"""The texture model file and what it holds beyond the classifier (issue 18, 28).

- :class:`BaselineClassifier`: the issue's baseline (Welch Hz band powers + z-scored nearest
  centroid) with probabilities, so it can be selected and calibrated like the learnt model;
- :func:`novelty_model` / :func:`novelty_batch` / :func:`novelty_of`: how far a recording lies
  from the nearest known texture (the novelty of ``unknown``);
- :func:`save_model` / :func:`load_model` / :func:`check_model_numbers`: MODEL.json, refused
  when broken or holding a non-finite number.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from palpate.errors import InputError, input_error
from palpate.fileio import atomic_write_text, check_user_file
from palpate.systems.texture_features import NearestCentroid
from palpate.systems.texture_learn import FeatureDef, LogisticRegression

MODEL_FORMAT = "palpate-texture-model/2"
NOVELTY_SHRINKAGE = 0.5
UNKNOWN = "unknown"
BASELINE = "baseline_nearest_centroid"


class BaselineClassifier:
    """The baseline (Welch Hz band powers + z-scored nearest centroid) with probabilities
    softmax(-d^2 / (2 T)) over the centroid distances d, T the training recordings' mean
    squared distance to their own centroid, for calibration like the logistic model."""

    def __init__(self):
        self.nc = NearestCentroid()

    def fit(self, X, y, **_):
        self.nc.fit(X, y)
        self.classes_, self.mean_ = self.nc.classes_, self.nc.mean_
        self.scale_ = np.where(np.isfinite(self.nc.scale_), self.nc.scale_, 1e300)
        own = [self.classes_.index(c) for c in y]
        d2 = self.nc.distances(X)[np.arange(len(own)), own] ** 2
        self.temperature_ = float(max(np.mean(d2), 1e-12))
        return self

    def predict_proba(self, X):
        d2 = self.nc.distances(X) ** 2
        z = -0.5 * (d2 - d2.min(axis=1, keepdims=True)) / self.temperature_
        p = np.exp(z)
        return p / p.sum(axis=1, keepdims=True)

    def predict(self, X):
        return self.nc.predict(X)

    def to_json(self):
        return {"kind": BASELINE, "temperature": self.temperature_, **self.nc.to_json()}

    @classmethod
    def from_json(cls, data):
        m = cls()
        m.nc = NearestCentroid.from_json(data)
        m.temperature_ = float(data["temperature"])
        m.classes_, m.mean_ = m.nc.classes_, m.nc.mean_
        m.scale_ = np.where(np.isfinite(m.nc.scale_), m.nc.scale_, 1e300)
        return m



def novelty_model(clf, X, labels, *, shrinkage: float = NOVELTY_SHRINKAGE) -> dict:
    """The metric of :func:`novelty_batch` from the training features X (n, d) and labels: in
    the classifier's z-scored space, whitened by the pooled within-class covariance shrunk
    toward its diagonal (``shrinkage``), so a known texture's recordings scatter by about one
    unit in every direction. The class centroids span a subspace of r <= classes - 1
    dimensions through their mean (the directions that tell the known textures apart); the
    rest, d - r, is where the known textures do not differ. A linear model labels a texture it
    never saw with confidence; this distance shows it (``classify --novelty``)."""
    Z = (np.asarray(X, float) - clf.mean_) / clf.scale_
    lab = np.asarray(labels)
    classes = [c for c in clf.classes_ if np.any(lab == c)]
    cent = np.stack([Z[lab == c].mean(axis=0) for c in classes])
    R = np.vstack([Z[lab == c] - cent[i] for i, c in enumerate(classes)])
    Sw = (R.T @ R) / len(R)
    # Shrunk toward its own diagonal (each feature's within-class variance, floored): the
    # directions that tell the textures apart keep their small within-class spread.
    diag = np.maximum(np.diag(Sw), 1e-6)
    w, V = np.linalg.eigh((1 - shrinkage) * Sw + shrinkage * np.diag(diag))
    whiten = (V / np.sqrt(np.maximum(w, 1e-12))) @ V.T          # S^(-1/2), symmetric
    C = cent @ whiten
    centre = C.mean(axis=0)
    U, s, _ = np.linalg.svd((C - centre).T, full_matrices=False)
    r = int(np.sum(s > 1e-9 * max(float(s[0]), 1e-300))) if s.size else 0
    return {"shrinkage": float(shrinkage), "whitening": whiten.tolist(),
            "centroids": {c: C[i].tolist() for i, c in enumerate(classes)},
            "centre": centre.tolist(), "basis": U[:, :r].tolist(),
            "distance": "the larger of the RMS whitened distance to the nearest class centroid "
                        "within the centroids' subspace and the RMS distance out of it"}


def novelty_batch(nov: dict, clf, X) -> np.ndarray:
    """Novelty of every row of X (n, d) (n,): whitened as :func:`novelty_model` says, the
    larger of (a) the distance to the nearest class centroid within the centroids' subspace
    (r dimensions) and (b) the distance out of that subspace (d - r dimensions), each divided
    by the square root of its dimension (so both are about 1 for a known texture's
    recording). A recording of an unseen texture lies between or beside the known ones:
    splitting the two keeps a shift in a few directions from being diluted by the noise of
    all d (measured: a left-out roughness rejected 0.57 instead of 0.24 of the time)."""
    Z = (np.atleast_2d(np.asarray(X, float)) - clf.mean_) / clf.scale_
    W = Z @ np.asarray(nov["whitening"], float) - np.asarray(nov["centre"], float)
    U = np.asarray(nov["basis"], float).reshape(W.shape[1], -1)
    C = np.asarray(list(nov["centroids"].values()), float) - np.asarray(nov["centre"], float)
    a, ca = W @ U, C @ U
    d_in = np.sqrt(((a[:, None, :] - ca[None, :, :]) ** 2).sum(axis=-1).min(axis=1))
    d_out = np.sqrt(np.maximum((W * W).sum(axis=1) - (a * a).sum(axis=1), 0.0))
    r, d = U.shape[1], W.shape[1]
    return np.maximum(d_in / math.sqrt(max(r, 1)), d_out / math.sqrt(max(d - r, 1)))


def novelty_of(nov: dict, clf, x) -> float:
    """:func:`novelty_batch` of one feature vector ``x``."""
    return float(novelty_batch(nov, clf, np.asarray(x, float)[None])[0])


def check_model_numbers(model, *, where: str, key: str = "") -> None:
    """Refuse (InputError naming the key) a model holding a non-finite number: JSON readers
    accept NaN and Infinity, and a classifier with one such weight says "unknown (confidence
    nan)" for every recording."""
    if isinstance(model, dict):
        for k, v in model.items():
            check_model_numbers(v, where=where, key=f"{key}.{k}" if key else str(k))
    elif isinstance(model, list):
        for i, v in enumerate(model):
            check_model_numbers(v, where=where, key=f"{key}[{i}]")
    elif isinstance(model, float) and not np.isfinite(model):
        raise input_error(f"{key or 'the model'} is {model}, not a finite number", where=where,
                          fix="train the model again (palpate texture train) on recordings "
                              "with finite values")


#: Physical ranges of a model's recording rates and sliding speeds (the generator makes 200 to
#: 3000 Hz and 5 to 100 mm/s; a real BioTac set is 2.2 kHz at ~20 mm/s): beyond them a model's
#: numbers are damage, not a texture (1e308 classified).
MODEL_RANGES = {"rates_hz": (1.0, 100_000.0, "Hz"), "speed_m_s": (1e-5, 1.0, "m/s")}


def check_model_ranges(model: dict, *, where: str) -> None:
    """Refuse a model whose ``rates_hz`` or ``speed_m_s`` {min, max} are outside
    :data:`MODEL_RANGES` or reversed, naming the key, the value and the range."""
    for key, (lo, hi, unit) in MODEL_RANGES.items():
        span = model.get(key)
        if span is None:
            continue
        if not isinstance(span, dict):
            raise input_error(f"{key} is {span!r}, not {{min, max}}", where=where,
                              fix="train the model again (palpate texture train)")
        for end in ("min", "max"):
            v = span.get(end)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise input_error(f"{key}.{end} is {v!r} {unit}, outside {lo:g} to {hi:g} {unit}",
                                  where=where,
                                  fix="train the model again (palpate texture train) on real "
                                      "recordings")
        if span["min"] > span["max"]:
            raise input_error(f"{key} runs from {span['min']} to {span['max']} (min above max)",
                              where=where, fix="train the model again (palpate texture train)")


def save_model(model: dict, path) -> None:
    check_model_numbers(model, where=f"the model for {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(model, indent=1) + "\n")


def load_model(path):
    """(model dict, FeatureDef, classifier) from MODEL.json; InputError if broken."""
    path = Path(path)
    if path.exists():  # a pipe or a device would be waited on forever: a sentence instead
        check_user_file(path, fix="give a file written by palpate texture train")
    try:
        model = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(model, dict):  # `[]`, a number: a JSON file, not a model
            raise ValueError(f"it holds {type(model).__name__} {str(model)[:40]}, not a model")
        check_model_numbers(model, where=str(path))
        check_model_ranges(model, where=str(path))
        if model.get("format") != MODEL_FORMAT:
            raise ValueError(f"format is {model.get('format')!r}, not {MODEL_FORMAT!r}")
        data = model["classifier"]
        clf = (BaselineClassifier.from_json(data) if data.get("kind") == BASELINE
               else LogisticRegression.from_json(data))
        return model, FeatureDef.from_json(model["features"]), clf
    except InputError:
        raise
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError) as e:
        raise input_error(f"is not a texture model ({e})", where=str(path),
                          fix="give a file written by palpate texture train") from None



__all__ = ["BASELINE", "BaselineClassifier", "MODEL_FORMAT", "NOVELTY_SHRINKAGE", "UNKNOWN",
           "MODEL_RANGES", "check_model_numbers", "check_model_ranges", "load_model",
           "novelty_batch", "novelty_model", "novelty_of",
           "save_model"]
