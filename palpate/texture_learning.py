"""Train, classify and evaluate textures from recordings (palpate.recordings), and write them.

- :func:`recording_features`: a recording's features (palpate.systems.texture_learn) and the
  baseline's, with its measured speed;
- :func:`train_model` / :func:`save_model` / :func:`load_model`: MODEL.json holds what the model
  was trained on (channels, rate, speed, labels, counts), the feature definition and weights;
- :func:`classify_files`: label and confidence per file, ``unknown`` below the threshold;
- :func:`evaluate_set`: leave-one-recording-out (or one session out when the set has session
  folders) accuracy and per-class recall of ours and of the baseline (Welch band powers in Hz +
  nearest centroid) on the same folds, and the confusion matrices' PNG;
- :func:`recording_from_streams` / :func:`write_synthetic_set`: simulated slides (the texture
  excitation core) as recordings, so simulated and real sets train the same way.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from palpate.errors import InputError, input_error
from palpate.fileio import atomic_write_text
from palpate.recordings import (POSITION_COLUMNS, Recording, common_channels, list_set,
                                read_recording, write_recording)

MODEL_FORMAT = "palpate-texture-model/1"
DEFAULT_THRESHOLD = 0.6
DEFAULT_L2 = 1e-2
NOVELTY_SHRINKAGE = 0.5
UNKNOWN = "unknown"


@dataclasses.dataclass
class Features:
    """One recording's features: ours (x), the baseline's (x_base), mean slide speed [m/s]."""

    x: np.ndarray
    x_base: np.ndarray
    speed_m_s: float


def recording_features(rec: Recording, fdef) -> Features:
    """Features of ``rec`` under the FeatureDef ``fdef`` (resampled to ``fdef.rate_hz``).
    A recording without x_E_m, y_E_m, z_E_m, or whose pad does not slide, is an InputError."""
    from palpate.systems.texture_learn import (arc_length, slide_features, slide_window,
                                               welch_hz_features)

    t, X, p = rec.resampled(fdef.channels, fdef.rate_hz)
    if p is not None:
        s = arc_length(t, p)
    elif fdef.assumed_speed_m_s > 0:
        s = fdef.assumed_speed_m_s * (t - t[0])
    else:
        raise input_error(f"has no {', '.join(POSITION_COLUMNS)} columns", where=str(rec.path),
                          fix="record where the end effector was (the slide speed comes from "
                              "it), or give --speed MM_S, the speed all slides were made at")
    try:
        x = slide_features(t, X, s, fdef)
        i0, i1 = slide_window(t, s, trim_s=fdef.trim_s)
    except ValueError as e:
        raise input_error(str(e), where=str(rec.path),
                          fix="record a slide at constant speed of at least a second") from None
    speed = float((s[i1 - 1] - s[i0]) / (t[i1 - 1] - t[i0]))
    xb = welch_hz_features(X[i0:i1], fdef.rate_hz, fdef.channels)
    return Features(x, xb, speed)


def _load_all(items):
    return [read_recording(i.path) for i in items]


def default_feature_def(recordings: Sequence[Recording], channels: Sequence[str] | None = None,
                        rate_hz: float | None = None, *, where: str = "--channels",
                        assumed_speed_m_s: float = 0.0):
    """The FeatureDef for a set: ``channels`` (default: every channel all recordings have) at
    ``rate_hz`` (default: the slowest recording's rate); ``assumed_speed_m_s`` for recordings
    without end-effector positions."""
    from palpate.systems.texture_learn import FeatureDef

    have = common_channels(recordings)
    if channels:
        missing = [c for c in channels if c not in have]
        if missing:
            raise input_error(f"{', '.join(missing)} is not in every recording", where=where,
                              fix=f"choose among {', '.join(have) or '(none)'}")
        chans = list(channels)
    else:
        chans = have
    if not chans:
        raise input_error("the recordings share no channel", where=where,
                          fix="record the same streams in every recording")
    rate = float(rate_hz) if rate_hz else float(min(r.rate_hz for r in recordings))
    return FeatureDef(channels=tuple(chans), rate_hz=round(rate, 6),
                      assumed_speed_m_s=float(assumed_speed_m_s))


def train_model(set_dir, *, channels: Sequence[str] | None = None, l2: float = DEFAULT_L2,
                threshold: float = DEFAULT_THRESHOLD, speed_m_s: float = 0.0) -> dict:
    """Fit the classifier on every recording of ``set_dir``; returns the model (JSON-ready).
    ``speed_m_s``: the slide speed of recordings without positions (kept in the model)."""
    from palpate.systems.texture_learn import LogisticRegression

    items = list_set(set_dir)
    recs = _load_all(items)
    fdef = default_feature_def(recs, channels, assumed_speed_m_s=speed_m_s)
    feats = [recording_features(r, fdef) for r in recs]
    labels = [i.label for i in items]
    X = np.stack([f.x for f in feats])
    clf = LogisticRegression(l2).fit(X, labels)
    speeds = np.array([f.speed_m_s for f in feats])
    return {"format": MODEL_FORMAT, "channels": list(fdef.channels), "rate_hz": fdef.rate_hz,
            "speed_m_s": {"median": float(np.median(speeds)), "min": float(speeds.min()),
                          "max": float(speeds.max())},
            "labels": clf.classes_, "counts": {c: labels.count(c) for c in clf.classes_},
            "sessions": sorted({i.group for i in items}) if _has_sessions(items) else [],
            "threshold": float(threshold), "novelty": novelty_model(clf, X, labels),
            "features": fdef.to_json(),
            "feature_names": fdef.feature_names(), "classifier": clf.to_json(),
            "trained_on": str(set_dir)}


def novelty_model(clf, X, labels, *, shrinkage: float = NOVELTY_SHRINKAGE) -> dict:
    """Per class, the centroid of its training features in the classifier's z-scored space, and
    the pooled within-class covariance shrunk toward the identity (``shrinkage``), whose
    Mahalanobis distance measures how unlike the training set a recording is; each class's
    radius is its farthest member's distance (classes of one recording get the median radius of
    the others). A linear model labels a texture it never saw with confidence; the distance in
    radii to the predicted class's centroid shows it (``classify --novelty``)."""
    Z = (np.asarray(X, float) - clf.mean_) / clf.scale_
    lab = np.asarray(labels)
    cent = {c: Z[lab == c].mean(axis=0) for c in clf.classes_}
    R = np.vstack([Z[lab == c] - cent[c] for c in clf.classes_])
    S = (1 - shrinkage) * (R.T @ R) / len(R) + shrinkage * np.eye(Z.shape[1])
    Si = np.linalg.inv(S)

    def dist(v, c):
        d = v - cent[c]
        return float(np.sqrt(max(d @ Si @ d, 0.0)))

    rad = {c: max(dist(z, c) for z in Z[lab == c]) for c in clf.classes_}
    positive = [r for r in rad.values() if r > 0]
    fallback = float(np.median(positive)) if positive else 1.0
    return {"shrinkage": float(shrinkage), "inverse_covariance": Si.tolist(),
            "centroids": {c: cent[c].tolist() for c in clf.classes_},
            "radius": {c: (r if r > 0 else fallback) for c, r in rad.items()}}


def novelty_of(nov: dict, clf, x, label: str) -> float:
    """Mahalanobis distance of features ``x`` to ``label``'s training centroid, in radii."""
    z = (np.asarray(x, float) - clf.mean_) / clf.scale_
    d = z - np.asarray(nov["centroids"][label])
    Si = np.asarray(nov["inverse_covariance"])
    return float(np.sqrt(max(d @ Si @ d, 0.0)) / nov["radius"][label])


def _has_sessions(items) -> bool:
    return any("/" not in i.group for i in items)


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


def save_model(model: dict, path) -> None:
    check_model_numbers(model, where=f"the model for {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(model, indent=1) + "\n")


def load_model(path):
    """(model dict, FeatureDef, LogisticRegression) from MODEL.json; InputError if broken."""
    from palpate.systems.texture_learn import FeatureDef, LogisticRegression

    path = Path(path)
    try:
        model = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(model, dict):
            raise ValueError(f"it holds {type(model).__name__} {str(model)[:40]}, not a model")
        check_model_numbers(model, where=str(path))
        if model.get("format") != MODEL_FORMAT:
            raise ValueError(f"format is {model.get('format')!r}, not {MODEL_FORMAT!r}")
        return model, FeatureDef.from_json(model["features"]), \
            LogisticRegression.from_json(model["classifier"])
    except InputError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise input_error(f"is not a texture model ({e})", where=str(path),
                          fix="give a file written by palpate texture train") from None


def classify_files(model_path, files: Sequence, *, threshold: float | None = None,
                   novelty: float | None = None) -> list[dict]:
    """Per file: label (``unknown`` when the top probability is below the threshold, or, when
    ``novelty`` is given, when the recording lies more than ``novelty`` class radii from the best
    class's training centroid: :func:`novelty_model`), confidence (that probability), novelty
    (that distance in radii), best label and every class's probability."""
    model, fdef, clf = load_model(model_path)
    thr = model["threshold"] if threshold is None else float(threshold)
    nov = model.get("novelty")
    out = []
    for f in files:
        rec = read_recording(f)
        x = recording_features(rec, fdef).x
        p = clf.predict_proba(x[None])[0]
        i = int(np.argmax(p))
        best = clf.classes_[i]
        far = None if nov is None else novelty_of(nov, clf, x, best)
        known = p[i] >= thr and (novelty is None or far is None or far <= novelty)
        out.append({"file": str(f), "label": best if known else UNKNOWN, "best": best,
                    "confidence": float(p[i]), "novelty": far,
                    "probabilities": dict(zip(clf.classes_, map(float, p)))})
    return out


def _recall(y, pred, labels):
    return {c: (sum(1 for a, b in zip(y, pred) if a == c and b == c)
                / max(1, sum(1 for a in y if a == c))) for c in labels}


def evaluate_features(X, Xb, labels, groups, *, l2: float = DEFAULT_L2) -> dict:
    """Hold out each group in turn (a recording, or a session), fit ours (logistic regression)
    and the baseline (nearest centroid on Welch Hz band powers) on the rest, predict the
    held-out: accuracy, per-class recall and confusion matrix of both on the same folds."""
    from palpate.systems.texture_features import NearestCentroid, confusion_matrix
    from palpate.systems.texture_learn import LogisticRegression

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


def evaluate_set(set_dir, *, channels: Sequence[str] | None = None, l2: float = DEFAULT_L2,
                 png=None, speed_m_s: float = 0.0) -> dict:
    """:func:`evaluate_features` on the recordings of ``set_dir``; the confusion matrices of
    ours and the baseline as one PNG at ``png`` when given."""
    items = list_set(set_dir)
    recs = _load_all(items)
    fdef = default_feature_def(recs, channels, assumed_speed_m_s=speed_m_s)
    feats = [recording_features(r, fdef) for r in recs]
    res = evaluate_features([f.x for f in feats], [f.x_base for f in feats],
                            [i.label for i in items], [i.group for i in items], l2=l2)
    res.update({"channels": list(fdef.channels), "rate_hz": fdef.rate_hz,
                "files": [str(i.path) for i in items],
                "speed_m_s": [f.speed_m_s for f in feats]})
    if png is not None:
        plot_confusions(png, res)
    return res


def plot_confusions(path, res: dict) -> None:
    """Ours and the baseline's confusion matrices side by side (rows true, columns predicted),
    atomically written to ``path``."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from palpate.fileio import atomic_write_bytes

    labels = res["labels"]
    fig, axes = plt.subplots(1, 2, figsize=(4 + 1.2 * len(labels), 2.8 + 0.6 * len(labels)))
    for ax, key, title in zip(axes, ("ours", "baseline"),
                              ("spatial features + logistic regression",
                               "Welch Hz band powers + nearest centroid")):
        C = np.asarray(res[key]["confusion"], float)
        frac = C / np.maximum(C.sum(axis=1, keepdims=True), 1)
        ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(labels)):
            for j in range(len(labels)):
                ax.text(j, i, f"{int(C[i, j])}", ha="center", va="center",
                        color="white" if frac[i, j] > 0.5 else "black", fontsize=9)
        ax.set_xticks(range(len(labels)), labels)
        ax.set_yticks(range(len(labels)), labels)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{title}\naccuracy {res[key]['accuracy']:.3f}", fontsize=9)
    fig.suptitle(f"held out by {res['grouping']} ({res['folds']} folds, "
                 f"{res['recordings']} recordings)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())


# ---- simulated slides as recordings ------------------------------------------------------------
IMU_COLUMNS = ("ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps", "gy_S_radps", "gz_S_radps",
               "mx_S_uT", "my_S_uT", "mz_S_uT")


def recording_columns(t_imu, accel_S, gyro_S, mag_S, t_baro, pressure_kPa, p_WE) -> dict:
    """Recording columns at the IMU's times: the IMU axes, the pressure held from its own
    (slower) samples, and the end-effector position p_WE (n, 3) [m] in W."""
    t_imu, t_baro = np.asarray(t_imu, float), np.asarray(t_baro, float)
    idx = np.clip(np.searchsorted(t_baro, t_imu + 1e-9, side="right") - 1, 0, len(t_baro) - 1)
    cols = {}
    for j, name in enumerate(IMU_COLUMNS):
        src = (accel_S, gyro_S, mag_S)[j // 3]
        cols[name] = np.asarray(src, float)[:, j % 3]
    cols["pressure_kPa"] = np.asarray(pressure_kPa, float)[idx]
    p = np.asarray(p_WE, float)
    for j, name in enumerate(POSITION_COLUMNS):
        cols[name] = p[:, j]
    return cols


def recording_from_streams(streams, *, window: tuple[float, float] | None = None):
    """(t, columns) of a SlideStreams (palpate.systems.texture_features) with p_WE, cropped to
    ``window`` [s] (default: the whole stream) and started at t = 0."""
    if streams.p_WE is None:
        raise ValueError("the streams hold no end-effector positions")
    cols = recording_columns(streams.t_imu, streams.accel_S, streams.gyro_S, streams.mag_S,
                             streams.t_baro, streams.pressure_kPa, streams.p_WE)
    t = np.asarray(streams.t_imu, float)
    keep = np.ones(t.size, bool) if window is None else (t >= window[0]) & (t <= window[1])
    return t[keep] - t[keep][0], {k: v[keep] for k, v in cols.items()}


def recording_from_logs(logs: dict, window: tuple[float, float]):
    """(t, columns) of a slide's logs (palpate.diagrams.texture.run_texture_slide: simulated or
    hardware station) inside ``window`` [s]; p_WE by forward kinematics of the measured joints."""
    from palpate.systems.arm_ik import fk_X_WE

    t, a = logs["imu_accel_S"]
    tq, q = logs["arm_position_measured"]
    qi = np.column_stack([np.interp(t, tq, q[:, j]) for j in range(q.shape[1])])
    p = np.stack([np.asarray(fk_X_WE(qq))[:3, 3] for qq in qi])
    tb, pb = logs["pressure_kPa"]
    cols = recording_columns(t, a, logs["imu_gyro_S"][1], logs["imu_mag_S"][1], tb, pb[:, 0], p)
    keep = (t >= window[0]) & (t <= window[1])
    return t[keep] - t[keep][0], {k: v[keep] for k, v in cols.items()}


def write_synthetic_set(out, *, textures: Sequence[str] = ("A", "B", "C", "D"),
                        speeds_m_s: Sequence[float] = (0.01,), forces_N: Sequence[float] = (1.0,),
                        seeds: Sequence[int] = (0, 1, 2), session: str | None = None,
                        surface_name: str = "curved_ramp", x_start: float = 0.17,
                        x_end: float = 0.13, y0: float = 0.0, scenario=None,
                        params=None) -> list[Path]:
    """Simulated slides (palpate.systems.texture.synthetic_slide over the truth surface, with the
    station's sensor models) as recordings ``out/<texture>/[<session>/]v<mm/s>_f<N>_s<seed>.csv``
    for every texture, speed, force and seed (``params``: the excitation model's
    ExcitationParams, default its defaults). Returns the files."""
    from palpate.diagrams.scenario import Scenario
    from palpate.models.surfaces import get_surface
    from palpate.systems.texture import TEXTURES, ExcitationParams, synthetic_slide

    scenario = Scenario() if scenario is None else scenario
    surface = get_surface(surface_name)
    files = []
    for name in textures:
        for v in speeds_m_s:
            for fN in forces_N:
                for seed in seeds:
                    st = synthetic_slide(TEXTURES[name], surface, scenario, speed_m_s=float(v),
                                         seed=int(seed), x_start=x_start, x_end=x_end, y0=y0,
                                         force_N=float(fN),
                                         params=params or ExcitationParams())
                    t, cols = recording_from_streams(st)
                    folder = Path(out) / name / (session or "")
                    files.append(write_recording(
                        folder / f"v{v * 1e3:g}_f{fN:g}_s{seed}.csv", t, cols))
    return files


__all__ = ["DEFAULT_THRESHOLD", "Features", "IMU_COLUMNS", "MODEL_FORMAT", "UNKNOWN",
           "classify_files", "default_feature_def", "evaluate_features", "evaluate_set",
           "load_model", "novelty_model", "novelty_of", "plot_confusions", "recording_columns",
           "recording_features", "recording_from_logs", "recording_from_streams", "save_model",
           "train_model", "write_synthetic_set"]
