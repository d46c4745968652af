"""Texture figures: the held-out confusion matrices of ``palpate texture evaluate``
(:func:`plot_confusions`), and for the simulated slide each stream and its spectrum against
spatial frequency (:func:`plot_run`) and the per-sensor comparisons of thesis figures
5.122-5.129 (:func:`plot_comparison`). Streams are in the sensor frame S."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from palpate.fileio import atomic_write_bytes
from palpate.systems.texture import TEXTURES


def plot_confusions(path, res: dict) -> None:
    """Ours and the baseline's confusion matrices side by side (rows true, columns predicted),
    atomically written to ``path``."""

    matplotlib.use("Agg")

    labels = res["labels"]
    longest = max(map(len, labels))
    extra = 0.09 * longest if longest > 3 else 0.0      # room for the rotated names
    fig, axes = plt.subplots(1, 2, figsize=(4 + 1.2 * len(labels),
                                            2.8 + 0.6 * len(labels) + extra))
    for ax, key, title in zip(axes, ("ours", "baseline"),
                              ("learnt: spatial features, selected by cross-validation",
                               "Welch Hz band powers + nearest centroid")):
        C = np.asarray(res[key]["confusion"], float)
        frac = C / np.maximum(C.sum(axis=1, keepdims=True), 1)
        ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(labels)):
            for j in range(len(labels)):
                ax.text(j, i, f"{int(C[i, j])}", ha="center", va="center",
                        color="white" if frac[i, j] > 0.5 else "black", fontsize=9)
        ax.set_xticks(range(len(labels)), labels, rotation=45 if max(map(len, labels)) > 3
                      else 0, ha="right" if max(map(len, labels)) > 3 else "center")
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



_SENSORS = (("pressure", "Barometer", "pressure [kPa]"),
            ("accel", "Accelerometer", "specific force [m/s$^2$]"),
            ("gyro", "Gyroscope", "angular rate [rad/s]"),
            ("mag", "Magnetometer", "field [uT]"))


def _series(streams, name):
    x, fs = streams.segment(name)
    t0 = streams.window[0]
    if name == "pressure":
        t = streams.t_baro[(streams.t_baro >= t0) & (streams.t_baro <= streams.window[1])]
    else:
        t = streams.t_imu[(streams.t_imu >= t0) & (streams.t_imu <= streams.window[1])]
    return t - t0, np.asarray(x)


def plot_run(path: Path, name: str, streams, spectra) -> None:
    """Each stream over the slide (left) and its Welch spectrum against spatial frequency
    (right), with the gratings' spatial frequencies marked."""
    matplotlib.use("Agg")


    fig, axes = plt.subplots(4, 2, figsize=(11, 10))
    for row, (key, title, unit) in enumerate(_SENSORS):
        t, x = _series(streams, key)
        ax = axes[row, 0]
        if x.ndim == 1:
            ax.plot(t, x, lw=0.8)
        else:
            for j, lab in enumerate("xyz"):
                ax.plot(t, x[:, j] - np.mean(x[:, j]), lw=0.8, label=f"{lab} (mean removed)")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_title(f"{title}, texture {name}")
        ax.set_xlabel("time in slide [s]")
        ax.set_ylabel(unit)
        s = spectra[key]
        ax = axes[row, 1]
        ax.semilogy(s.k, np.maximum(s.P, 1e-30), lw=1.0)
        for tn, tx in TEXTURES.items():
            ax.axvline(1 / tx.spacing_m, color="0.6", ls=":", lw=0.8)
            ax.text(1 / tx.spacing_m, 1.0, tn, transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7, color="0.4")
        ax.axvline(s.k_dominant, color="C3", lw=0.8)
        ax.set_xlim(0, 1500)
        ax.set_xlabel("spatial frequency f / v [1/m]")
        ax.set_ylabel("PSD [unit$^2$/Hz]")
        ax.set_title(f"{title} spectrum: peak {s.k_dominant:.0f} /m ({s.f_dominant:.2f} Hz)",
                     fontsize=9, pad=12)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_comparison(rep: Path, results: dict) -> None:
    """Per sensor, each texture's stream over the slide (one row each, axes with their means
    removed) and the spectra overlaid against spatial frequency (thesis figures 5.122-5.129
    compare A with B and C with D per sensor; here all four)."""
    matplotlib.use("Agg")
    names = sorted(results)
    for key, title, unit in _SENSORS:
        fig = plt.figure(figsize=(12, 1.6 + 1.7 * len(names)))
        grid = fig.add_gridspec(len(names), 2)
        spec_ax = fig.add_subplot(grid[:, 1])
        for i, name in enumerate(names):
            e = results[name]
            t, x = _series(e["run"].streams, key)
            ax = fig.add_subplot(grid[i, 0])
            if x.ndim == 1:
                ax.plot(t, x - np.mean(x), lw=0.8, color=f"C{i}")
            else:
                for j, lab in enumerate("xyz"):
                    ax.plot(t, x[:, j] - np.mean(x[:, j]), lw=0.7, label=lab)
                if i == 0:
                    ax.legend(fontsize=7, loc="upper right", ncol=3)
            ax.set_ylabel(f"{name}: {unit}", fontsize=8)
            if i == 0:
                ax.set_title(f"{title} comparison (means removed)")
            if i == len(names) - 1:
                ax.set_xlabel("time in slide [s]")
            s = e["spectra"][key]
            spec_ax.semilogy(s.k, np.maximum(s.P, 1e-30), lw=1.0, color=f"C{i}",
                             label=f"texture {name} (peak {s.k_dominant:.0f} /m)")
        spec_ax.set_xlim(0, 1500)
        spec_ax.set_xlabel("spatial frequency f / v [1/m]")
        spec_ax.set_ylabel("PSD [unit$^2$/Hz]")
        spec_ax.set_title(f"{title} spectra")
        spec_ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(rep / f"compare_{key}.png", dpi=90)
        plt.close(fig)


__all__ = ["plot_comparison", "plot_confusions", "plot_run"]
