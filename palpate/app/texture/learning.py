"""Train, classify and evaluate textures from recordings (palpate.io.recordings).

- :func:`set_spectra`: each recording's spectra (palpate.systems.texture_learn.SlideSpectra),
  read one file at a time (the samples are dropped once the spectra are taken);
- :func:`adaptive_feature_def`: the spatial band of each channel group follows the set's sample
  rates and slide speeds (below the spatial Nyquist 0.45 x rate / speed of every recording);
- :func:`select_model`: cross-validated choice of band, levels and L2 penalty over a small
  grid, with the Welch + nearest-centroid baseline as one candidate (so the chosen model is
  never worse than the baseline on the training set's own cross-validation);
- :func:`calibrate_unknown`: the novelty limit of ``unknown`` (distance to the nearest known
  texture) from the out-of-fold novelty of the known recordings, so that about
  ``UNKNOWN_BUDGET`` of new recordings of known textures are called unknown;
- :func:`train_model`: the model (palpate.app.texture.model: what it was trained on, what was
  chosen and why, the feature definition, the weights);
- :func:`classify_files`: label and confidence per file, ``unknown`` below the calibrated
  thresholds;
- :func:`evaluate_set`: leave-one-recording-out (or one session out when the set has session
  folders) accuracy and per-class recall of the selected model and of the baseline (Welch band
  powers in Hz + nearest centroid) on the same folds, and the confusion matrices' PNG.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

# scipy before threadpool_limits (_one_blas_thread): the limits reach only libraries loaded.
import scipy.linalg  # noqa: F401
import scipy.optimize  # noqa: F401
import scipy.signal  # noqa: F401
from threadpoolctl import threadpool_limits

from palpate.app.texture.model import (BASELINE, MODEL_FORMAT, UNKNOWN, BaselineClassifier,
                                       load_model, novelty_batch, novelty_model, novelty_of)
from palpate.app.texture.plots import plot_confusions
from palpate.errors import input_error
from palpate.io.recordings import (POSITION_COLUMNS, TIME_COLUMN, Recording, common_channels,
                                   list_set, read_recording)
from palpate.systems.texture_features import NearestCentroid, confusion_matrix
from palpate.systems.texture_learn import (FeatureDef, LogisticRegression, arc_length,
                                           band_features, baseline_features, channel_groups,
                                           slide_spectra)

DEFAULT_THRESHOLD = 0.6
DEFAULT_L2 = 1e-2
#: The grid of the model selection: L2 penalties, fractions of the set's spatial Nyquist for
#: the upper band limit, and whether each group's absolute level is a feature.
L2_GRID = (1e-3, 1e-2, 1e-1, 1.0)
BAND_FRACTIONS = (1.0, 0.3)
LEVELS = (False, True)
#: Folds of the selection's cross-validation (by recording; by session when there are sessions).
CV_FOLDS = 5
#: Lowest spatial frequency of the adaptive band [1/m]: two cycles per 25 mm Welch segment.
K_MIN_PER_M = 80.0
#: Fraction of known recordings that calibrated thresholds may call unknown (out of fold), kept
#: under the issue's 5 % to leave room for the final model's difference from the fold models.
UNKNOWN_BUDGET = 0.03
#: Folds of the out-of-fold values the unknown thresholds are calibrated on.
CALIBRATION_FOLDS = 10

Progress = Callable[[str, int, int], None]


def _no_progress(stage: str, done: int, total: int) -> None:
    return None


@dataclasses.dataclass
class Features:
    """One recording's features: ours (x), the baseline's (x_base), mean slide speed [m/s]."""

    x: np.ndarray
    x_base: np.ndarray
    speed_m_s: float


def recording_spectra(rec: Recording, channels: Sequence[str], *, assumed_speed_m_s: float = 0.0,
                      segment_m: float = 0.025, trim_s: float = 0.2):
    """The SlideSpectra of ``rec`` (at its own rate). A recording without x_E_m, y_E_m, z_E_m
    (and no ``assumed_speed_m_s``), or whose pad does not slide, is an InputError."""
    t, X, p = rec.resampled(channels, rec.rate_hz)
    if p is not None:
        s = arc_length(t, p)
    elif assumed_speed_m_s > 0:
        s = assumed_speed_m_s * (t - t[0])
    else:
        raise input_error(f"has no {', '.join(POSITION_COLUMNS)} columns", where=str(rec.path),
                          fix="record where the end effector was (the slide speed comes from "
                              "it), or give --speed MM_S, the speed all slides were made at")
    try:
        return slide_spectra(t, X, s, channels, segment_m=segment_m, trim_s=trim_s)
    except ValueError as e:
        raise input_error(str(e), where=str(rec.path),
                          fix="record a slide at constant speed of at least a second") from None


def recording_features(rec: Recording, fdef) -> Features:
    """Features of ``rec`` under the FeatureDef ``fdef`` and the baseline's."""
    sp = recording_spectra(rec, fdef.channels, assumed_speed_m_s=fdef.assumed_speed_m_s,
                           segment_m=fdef.segment_m, trim_s=fdef.trim_s)
    return Features(band_features(sp, fdef), baseline_features(sp, _baseline_f_max(fdef)),
                    sp.speed_m_s)


def _baseline_f_max(fdef) -> float:
    return fdef.baseline_f_max_hz or 0.45 * fdef.rate_hz


def read_columns(path) -> list[str]:
    """The column names of a recording's header (the first line only)."""
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as f:
            head = f.readline()
    except (OSError, UnicodeDecodeError) as e:
        raise input_error(f"cannot be read ({e})", where=str(path),
                          fix="give a readable UTF-8 CSV recording") from None
    return [h.strip() for h in head.split(",")]


def set_channels(paths: Sequence, channels: Sequence[str] | None = None, *,
                 where: str = "--channels") -> list[str]:
    """``channels`` (checked against every file's header) or every channel all files have."""
    headers = [read_columns(p) for p in paths]
    skip = set(POSITION_COLUMNS) | {TIME_COLUMN}
    have = [c for c in headers[0] if c not in skip and all(c in h for h in headers[1:])]
    if channels:
        missing = [c for c in channels if c not in have]
        if missing:
            raise input_error(f"{', '.join(missing)} is not in every recording", where=where,
                              fix=f"choose among {', '.join(have) or '(none)'}")
        return list(channels)
    if not have:
        raise input_error("the recordings share no channel", where=where,
                          fix="record the same streams in every recording")
    return have


def set_spectra(paths: Sequence, channels: Sequence[str], *, assumed_speed_m_s: float = 0.0,
                progress: Progress = _no_progress) -> list:
    """The SlideSpectra of every file, one file in memory at a time."""
    out = []
    for i, p in enumerate(paths):
        out.append(recording_spectra(read_recording(p), channels,
                                     assumed_speed_m_s=assumed_speed_m_s))
        progress("spectra", i + 1, len(paths))
    return out


def adaptive_feature_def(spectra: Sequence, channels: Sequence[str], *, band=None,
                         n_bands: int = 16, band_fraction: float = 1.0,
                         absolute_levels: bool = False, assumed_speed_m_s: float = 0.0):
    """The FeatureDef for a set from its spectra: each channel group's band runs from
    K_MIN_PER_M (or ``band[0]``) to ``band_fraction`` of the lowest spatial Nyquist
    (0.45 x effective rate / 95th-percentile speed) over the recordings, and at most
    ``band[1]`` when given; the baseline's Hz bands end at 0.45 x the slowest row rate."""
    rate = min(sp.rate_hz for sp in spectra)
    nyq = {g: min(sp.spatial_nyquist()[g] for sp in spectra) for g, _ in
           channel_groups(channels)}
    k_lo = float(band[0]) if band else K_MIN_PER_M
    k_hi = float(band[1]) if band else math.inf
    limits = {g: max(1.5 * k_lo, min(k_hi, band_fraction * k)) for g, k in nyq.items()}
    return FeatureDef(channels=tuple(channels), rate_hz=round(rate, 6), k_min_per_m=k_lo,
                      k_max_per_m=max(limits.values()), n_bands=int(n_bands),
                      absolute_levels=bool(absolute_levels),
                      assumed_speed_m_s=float(assumed_speed_m_s),
                      group_k_max_per_m=tuple((g, round(v, 3)) for g, v in limits.items()),
                      baseline_f_max_hz=round(0.45 * rate, 6))


def default_feature_def(recordings: Sequence[Recording], channels: Sequence[str] | None = None,
                        rate_hz: float | None = None, *, where: str = "--channels",
                        assumed_speed_m_s: float = 0.0):
    """The adaptive FeatureDef (full band, no levels) for recordings already read: ``channels``
    (default: every channel all recordings have)."""
    have = common_channels(recordings)
    if channels:
        missing = [c for c in channels if c not in have]
        if missing:
            raise input_error(f"{', '.join(missing)} is not in every recording", where=where,
                              fix=f"choose among {', '.join(have) or '(none)'}")
    chans = list(channels or have)
    if not chans:
        raise input_error("the recordings share no channel", where=where,
                          fix="record the same streams in every recording")
    spectra = [recording_spectra(r, chans, assumed_speed_m_s=assumed_speed_m_s)
               for r in recordings]
    fdef = adaptive_feature_def(spectra, chans, assumed_speed_m_s=assumed_speed_m_s)
    return fdef if rate_hz is None else dataclasses.replace(fdef, rate_hz=float(rate_hz))


# ---- model selection -----------------------------------------------------------------------------
def cv_folds(labels: Sequence[str], groups: Sequence[str], n_folds: int = CV_FOLDS) -> np.ndarray:
    """Fold index per recording: whole groups (sessions) when there are session groups (one
    fold per session up to ``n_folds``), else recordings dealt label by label in file order
    (stratified, deterministic)."""
    labels, groups = list(labels), list(groups)
    fold = np.zeros(len(labels), int)
    if any("/" not in g for g in groups):
        names = sorted(set(groups))
        index = {g: i % n_folds for i, g in enumerate(names)}
        return np.array([index[g] for g in groups])
    seen: dict[str, int] = {}
    for i, lab in enumerate(labels):
        fold[i] = seen.get(lab, 0) % n_folds
        seen[lab] = seen.get(lab, 0) + 1
    return fold



def _make(cand: dict):
    return BaselineClassifier() if cand["kind"] == BASELINE else LogisticRegression(cand["l2"])


def _oof(cand: dict, X, labels, folds, *, novelty: bool = False):
    """Out-of-fold probabilities (n, classes) of a candidate and, with ``novelty``, each
    recording's novelty under its fold's model (:func:`novelty_batch`; else zeros)."""
    labels = list(labels)
    classes = sorted(set(labels))
    P = np.zeros((len(labels), len(classes)))
    nov = np.zeros(len(labels))
    for f in np.unique(folds):
        tr, te = np.flatnonzero(folds != f), np.flatnonzero(folds == f)
        ytr = [labels[i] for i in tr]
        if len(set(ytr)) < 2:
            continue
        m = _make(cand).fit(X[tr], ytr)
        cols = [classes.index(c) for c in m.classes_]
        P[np.ix_(te, cols)] = m.predict_proba(X[te])
        if novelty:
            nov[te] = novelty_batch(novelty_model(m, X[tr], ytr), m, X[te])
    return P, nov


def candidate_grid(*, band=None, n_bands=None, l2=None) -> list[dict]:
    """The candidates of :func:`select_model`: the logistic model over band fraction x levels x
    L2 (a fixed ``band`` [1/m] / ``n_bands`` / ``l2`` narrows the grid), and the baseline."""
    fracs = (1.0,) if band else BAND_FRACTIONS
    out = [{"kind": "logistic", "band_fraction": fr, "absolute_levels": lv, "l2": lam,
            "n_bands": int(n_bands or 16)}
           for fr in fracs for lv in LEVELS for lam in ((l2,) if l2 else L2_GRID)]
    return out + [{"kind": BASELINE}]


def _design(cand, spectra, channels, *, band, assumed_speed_m_s):
    if cand["kind"] == BASELINE:
        fdef = adaptive_feature_def(spectra, channels, band=band,
                                    assumed_speed_m_s=assumed_speed_m_s)
        return fdef, np.stack([baseline_features(sp, fdef.baseline_f_max_hz)
                               for sp in spectra])
    fdef = adaptive_feature_def(spectra, channels, band=band, n_bands=cand["n_bands"],
                                band_fraction=cand["band_fraction"],
                                absolute_levels=cand["absolute_levels"],
                                assumed_speed_m_s=assumed_speed_m_s)
    return fdef, np.stack([band_features(sp, fdef) for sp in spectra])


def select_model(spectra, labels, groups, channels, *, band=None, n_bands=None, l2=None,
                 assumed_speed_m_s: float = 0.0, progress: Progress = _no_progress) -> dict:
    """Cross-validate every candidate of :func:`candidate_grid` on the same folds
    (:func:`cv_folds`); the most accurate wins (ties: the spatial model over the baseline, the
    narrower band, no levels, the lower log-loss). Returns {"chosen", "fdef", "X", "table",
    "folds", "oof", "groups"}."""
    labels = list(labels)
    folds = cv_folds(labels, groups)
    cands = candidate_grid(band=band, n_bands=n_bands, l2=l2)
    table, best = [], None
    for j, cand in enumerate(cands):
        fdef, X = _design(cand, spectra, channels, band=band,
                          assumed_speed_m_s=assumed_speed_m_s)
        P, nov = _oof(cand, X, labels, folds)
        classes = sorted(set(labels))
        acc = float(np.mean([classes[i] == y for i, y in zip(P.argmax(axis=1), labels)]))
        own = P[np.arange(len(labels)), [classes.index(y) for y in labels]]
        logloss = float(-np.mean(np.log(np.clip(own, 1e-12, 1.0))))
        table.append({**cand, "cv_accuracy": acc, "cv_log_loss": logloss,
                      "features": int(X.shape[1])})
        # Ties: the spatial model (speed-free), the narrower band (room for faster slides at
        # classify time), no levels (gain-free), then the better cross-validated log-loss
        # (the better calibrated probabilities).
        key = (acc, cand["kind"] != BASELINE, -cand.get("band_fraction", 1.0),
               not cand.get("absolute_levels", False), -logloss)
        if best is None or key > best[0]:
            best = (key, cand, fdef, X, P, nov)
        progress("model selection", j + 1, len(cands))
    _, cand, fdef, X, P, nov = best
    return {"chosen": cand, "fdef": fdef, "X": X, "table": table, "folds": folds,
            "oof": (P, nov), "groups": list(groups)}


def calibrate_unknown(sel: dict, labels, *, budget: float = UNKNOWN_BUDGET) -> dict:
    """The novelty limit of ``unknown`` from the training set: the ``1 - budget`` quantile of
    the known recordings' out-of-fold novelty (palpate.app.texture.model.novelty_batch: the
    whitened distance to the nearest known texture, within and out of the subspace the class
    centroids span; each recording measured by a model fitted without it), so that about
    ``budget`` of new recordings of known textures come out unknown. No confidence floor
    (0): between two close known textures a linear model's confidence drops, which is no sign
    of an unseen one. Also estimated: the fraction of each texture's recordings beyond the
    limit when that texture is left out of the novelty model (its "unseen" rejection)."""
    labels = list(labels)
    classes = sorted(set(labels))
    cand, X = sel["chosen"], sel["X"]
    # Folds close to the final model's size: 10 (the selection's 5-fold models hold a fifth
    # less data, which inflates their distances).
    groups = sel.get("groups") or [f"{y}/{i}" for i, y in enumerate(labels)]
    P, nov = _oof(cand, X, labels, cv_folds(labels, groups, n_folds=CALIBRATION_FOLDS),
                  novelty=True)
    lim = float(np.quantile(nov, 1.0 - budget, method="higher"))
    known = float(np.mean(nov > lim))
    rejected = None
    if len(classes) >= 3:
        clf = _make(cand).fit(X, labels)
        lab = np.asarray(labels)
        flags = []
        for c in classes:
            rest = lab != c
            # The classifier's z-scoring, the other textures' centroids and spread.
            m = novelty_model(clf, X[rest], lab[rest])
            flags.extend(novelty_batch(m, clf, X[~rest]) > lim)
        rejected = float(np.mean(flags))
    return {"threshold": 0.0, "novelty_limit": lim, "cv_known_unknown": known,
            "held_out_texture_rejected": rejected, "budget": budget,
            "method": f"{CALIBRATION_FOLDS}-fold out-of-fold novelty quantile (whitened by "
                      "the pooled within-class covariance; nearest class centroid within the "
                      "centroids' subspace, and the distance out of it); each texture left out "
                      "of the novelty model in turn as the unseen one"}


def _one_blas_thread():
    """BLAS on one thread: these matrices are small, and OpenBLAS's pool on a loaded machine
    made each L-BFGS step 40x slower (measured here). The limits reach only libraries already
    loaded, so scipy's (with its own OpenBLAS) is imported at the top of this module."""
    return threadpool_limits(limits=1)


def train_model(set_dir, *, channels: Sequence[str] | None = None, l2: float | None = None,
                threshold: float | None = None, speed_m_s: float = 0.0, band=None,
                n_bands: int | None = None, progress: Progress = _no_progress) -> dict:
    """Fit the selected classifier on every recording of ``set_dir``; returns the model
    (JSON-ready). ``speed_m_s``: the slide speed of recordings without positions (kept in the
    model); ``band`` (k_min, k_max) [1/m], ``n_bands``, ``l2`` fix those choices; ``threshold``
    replaces the calibrated confidence floor."""
    items = list_set(set_dir)
    paths = [i.path for i in items]
    chans = set_channels(paths, channels)
    labels = [i.label for i in items]
    groups = [i.group for i in items]
    with _one_blas_thread():
        spectra = set_spectra(paths, chans, assumed_speed_m_s=speed_m_s, progress=progress)
        sel = select_model(spectra, labels, groups, chans, band=band, n_bands=n_bands, l2=l2,
                           assumed_speed_m_s=speed_m_s, progress=progress)
        unknown = calibrate_unknown(sel, labels)
        clf = _make(sel["chosen"]).fit(sel["X"], labels)
    if threshold is not None:
        unknown["threshold"] = float(threshold)
        unknown["method"] += "; confidence floor given by --threshold"
    fdef, X = sel["fdef"], sel["X"]
    speeds = np.array([sp.speed_m_s for sp in spectra])
    base = next(r for r in sel["table"] if r["kind"] == BASELINE)
    chosen = next(r for r in sel["table"] if all(r.get(k) == v for k, v in
                                                 sel["chosen"].items()))
    return {"format": MODEL_FORMAT, "channels": list(fdef.channels), "rate_hz": fdef.rate_hz,
            "rates_hz": {"min": float(min(sp.rate_hz for sp in spectra)),
                         "max": float(max(sp.rate_hz for sp in spectra))},
            "speed_m_s": {"median": float(np.median(speeds)), "min": float(speeds.min()),
                          "max": float(speeds.max())},
            "labels": clf.classes_, "counts": {c: labels.count(c) for c in clf.classes_},
            "sessions": sorted({i.group for i in items}) if _has_sessions(items) else [],
            "threshold": float(unknown["threshold"]), "unknown": unknown,
            "selection": {"chosen": chosen, "baseline_cv_accuracy": base["cv_accuracy"],
                          "folds": int(len(np.unique(sel["folds"]))),
                          "grouping": "session" if _has_sessions(items) else "recording",
                          "candidates": sel["table"]},
            "novelty": novelty_model(clf, X, labels),
            "features": fdef.to_json(), "feature_kind": sel["chosen"]["kind"],
            "feature_names": (fdef.feature_names() if sel["chosen"]["kind"] != BASELINE
                              else [f"{g}:hz_band{j}" for g, _ in fdef.groups()
                                    for j in range(16)]),
            "classifier": clf.to_json(), "trained_on": str(set_dir)}



def _has_sessions(items) -> bool:
    return any("/" not in i.group for i in items)



def classify_files(model_path, files: Sequence, *, threshold: float | None = None,
                   novelty: float | None = None,
                   progress: Progress = _no_progress) -> list[dict]:
    """Per file: label (``unknown`` when the top probability is below the confidence floor or
    the recording's novelty, its whitened distance to the nearest known texture
    (palpate.app.texture.model.novelty_batch), is beyond the limit calibrated at training;
    ``threshold`` / ``novelty`` replace them), confidence (that probability), novelty (that
    distance), best label and every class's probability."""
    model, fdef, clf = load_model(model_path)
    thr = model["threshold"] if threshold is None else float(threshold)
    nov = model.get("novelty")
    if novelty is None:
        novelty = (model.get("unknown") or {}).get("novelty_limit")
    baseline = model.get("feature_kind") == BASELINE
    out = []
    for j, f in enumerate(files):
        sp = recording_spectra(read_recording(f), fdef.channels,
                               assumed_speed_m_s=fdef.assumed_speed_m_s,
                               segment_m=fdef.segment_m, trim_s=fdef.trim_s)
        x = baseline_features(sp, _baseline_f_max(fdef)) if baseline else band_features(sp, fdef)
        p = clf.predict_proba(x[None])[0]
        i = int(np.argmax(p))
        best = clf.classes_[i]
        far = None if nov is None else novelty_of(nov, clf, x)
        known = p[i] >= thr and (novelty is None or far is None or far <= novelty)
        nyq = sp.spatial_nyquist()
        beyond = [g for g, _ in fdef.groups() if nyq[g] < 0.99 * fdef.edges(g)[-1]]
        out.append({"file": str(f), "label": best if known else UNKNOWN, "best": best,
                    "confidence": float(p[i]), "novelty": far,
                    "beyond_nyquist": sorted(beyond) if not baseline else [],
                    "probabilities": dict(zip(clf.classes_, map(float, p)))})
        progress("classify", j + 1, len(files))
    return out


def _recall(y, pred, labels):
    return {c: (sum(1 for a, b in zip(y, pred) if a == c and b == c)
                / max(1, sum(1 for a in y if a == c))) for c in labels}


def evaluate_features(X, Xb, labels, groups, *, l2: float = DEFAULT_L2) -> dict:
    """Hold out each group in turn (a recording, or a session), fit ours (logistic regression)
    and the baseline (nearest centroid on Welch Hz band powers) on the rest, predict the
    held-out: accuracy, per-class recall and confusion matrix of both on the same folds."""
    X, Xb = np.asarray(X, float), np.asarray(Xb, float)
    labels, groups = list(labels), list(groups)
    classes = sorted(set(labels))
    ours, base = [None] * len(labels), [None] * len(labels)
    folds = sorted(set(groups))
    for g in folds:
        test = [i for i, gg in enumerate(groups) if gg == g]
        train = [i for i, gg in enumerate(groups) if gg != g]
        if len({labels[i] for i in train}) < 2:
            raise input_error(f"holding out {g!r} leaves fewer than two labels to train on",
                              where="evaluate", fix="record at least two labels in other "
                                                    "sessions")
        lr = LogisticRegression(l2).fit(X[train], [labels[i] for i in train])
        nc = NearestCentroid().fit(Xb[train], [labels[i] for i in train])
        for i, a, b in zip(test, lr.predict(X[test]), nc.predict(Xb[test])):
            ours[i], base[i] = a, b

    def summary(pred):
        return {"accuracy": float(np.mean([a == b for a, b in zip(labels, pred)])),
                "recall": _recall(labels, pred, classes),
                "confusion": confusion_matrix(labels, pred, classes).tolist(),
                "predictions": pred}

    return {"labels": classes, "folds": len(folds), "recordings": len(labels),
            "grouping": "session" if any("/" not in g for g in groups) else "recording",
            "ours": summary(ours), "baseline": summary(base)}


def evaluate_set(set_dir, *, channels: Sequence[str] | None = None, l2: float | None = None,
                 png=None, speed_m_s: float = 0.0, band=None, n_bands: int | None = None,
                 progress: Progress = _no_progress) -> dict:
    """Hold out each group in turn (a recording, or a session), fit the model that training
    selects and the baseline (nearest centroid on Welch Hz band powers) on the rest and predict
    the held-out: accuracy, per-class recall and confusion matrix of both on the same folds;
    the confusion matrices as one PNG at ``png`` when given. The choice of band, levels and
    penalty is made once on the whole set by :func:`select_model` (its cross-validation table
    is in the result), then held fixed over the folds."""
    items = list_set(set_dir)
    paths = [i.path for i in items]
    chans = set_channels(paths, channels)
    with _one_blas_thread():
        return _evaluate(items, chans, l2=l2, png=png, speed_m_s=speed_m_s, band=band,
                         n_bands=n_bands, progress=progress)


def _evaluate(items, chans, *, l2, png, speed_m_s, band, n_bands, progress) -> dict:
    paths = [i.path for i in items]
    spectra = set_spectra(paths, chans, assumed_speed_m_s=speed_m_s, progress=progress)
    labels, groups = [i.label for i in items], [i.group for i in items]
    sel = select_model(spectra, labels, groups, chans, band=band, n_bands=n_bands, l2=l2,
                       assumed_speed_m_s=speed_m_s, progress=progress)
    cand, X = sel["chosen"], sel["X"]
    _, Xb = _design({"kind": BASELINE}, spectra, chans, band=band,
                    assumed_speed_m_s=speed_m_s)
    classes = sorted(set(labels))
    full = _make(cand).fit(X, labels)
    ours, base = [None] * len(labels), [None] * len(labels)
    folds = sorted(set(groups))
    for n, g in enumerate(folds):
        test = [i for i, gg in enumerate(groups) if gg == g]
        train = [i for i, gg in enumerate(groups) if gg != g]
        ytr = [labels[i] for i in train]
        if len(set(ytr)) < 2:
            raise input_error(f"holding out {g!r} leaves fewer than two labels to train on",
                              where="evaluate", fix="record at least two labels in other "
                                                    "sessions")
        m = _make(cand).fit(X[train], ytr, init=full)
        nc = NearestCentroid().fit(Xb[train], ytr)
        for i, a, b in zip(test, m.predict(X[test]), nc.predict(Xb[test])):
            ours[i], base[i] = a, b
        progress("held-out folds", n + 1, len(folds))

    def summary(pred):
        return {"accuracy": float(np.mean([a == b for a, b in zip(labels, pred)])),
                "recall": _recall(labels, pred, classes),
                "confusion": confusion_matrix(labels, pred, classes).tolist(),
                "predictions": pred}

    res = {"labels": classes, "folds": len(folds), "recordings": len(labels),
           "grouping": "session" if _has_sessions(items) else "recording",
           "ours": summary(ours), "baseline": summary(base),
           "selection": {"chosen": cand, "candidates": sel["table"],
                         "cv_folds": int(len(np.unique(sel["folds"])))},
           "features": sel["fdef"].to_json(), "channels": list(chans),
           "rate_hz": float(min(sp.rate_hz for sp in spectra)),
           "files": [str(i.path) for i in items],
           "speed_m_s": [sp.speed_m_s for sp in spectra]}
    if png is not None:
        plot_confusions(png, res)
    return res


__all__ = ["DEFAULT_THRESHOLD", "Features", "MODEL_FORMAT", "UNKNOWN", "adaptive_feature_def",
           "calibrate_unknown", "classify_files", "default_feature_def", "evaluate_features",
           "evaluate_set", "recording_features", "recording_spectra", "select_model",
           "set_channels", "set_spectra", "train_model"]
