"""Survey report: metrics against ground truth and PNG plots like thesis figures 5.3-5.9.

Inputs are plain arrays (recorded by the survey diagram or read back from ``DIR/streams``):

- ``streams``: ``{name: {column: array}}``, each stream with its own ``t`` [s] column; the
  survey writes ``imu`` (accel_S (n,3) [m/s^2], gyro_S (n,3) [rad/s], mag_S (n,3) [uT]),
  ``barometer`` (pressure_kPa, excess_kPa, in_contact), ``arm`` (q_measured (n,4),
  q_command (n,4) [rad], p_WE (n,3) [m], phase), ``fusion`` (q_NS (n,4), w-x-y-z) and, in
  simulation, ``truth`` (p_WF (n,3) [m], R_WS (n,9) row-major, pad_force_N).
- contacts: ``palpate.systems.contact.Contact`` records (W, metres); their true positions and
  normals (W) for the metrics.
- the estimate's control nets ``(P, 3, 3, 3)`` (``palpate.systems.bezier`` layout) and height
  functions ``f(x, y) -> z`` of the estimate and of the truth.

Figures (thesis chapter 5, one survey line, the middle one as in the thesis):
5.3 barometer, 5.4 accelerometer x, 5.5 gyroscope x (deg/s), 5.6 end-effector x-z path,
5.7 end-effector and sensor pitch, 5.8 contacts with normals and control points, 5.9 patches.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Callable, Sequence

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.transforms import ScaledTranslation

from palpate.fileio import atomic_write_bytes, atomic_write_text


# ---- metrics -------------------------------------------------------------------------------
def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise angle between vectors a (n,3) and b (n,3) [deg] (robust near 0 and 180)."""
    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    dot = np.einsum("ij,ij->i", a, b)
    return np.degrees(np.arctan2(cross, dot))


def surface_errors(height_est: Callable, height_true: Callable, region, n: int = 41,
                   margin: float = 0.0) -> dict:
    """Vertical error of an estimate over the probed region, on an n x n grid.

    Returns rmse_mm, max_mm, bias_mm (mean of estimate - truth), below_fraction (estimate under
    the truth) and coverage (fraction of grid points where the estimate is defined, i.e. finite).
    """
    x0, y0, x1, y1 = region
    xs = np.linspace(x0 + margin, x1 - margin, n)
    ys = np.linspace(y0 + margin, y1 - margin, n)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ze = np.asarray(height_est(X.ravel(), Y.ravel()), float).reshape(-1)
    zt = np.asarray(height_true(X.ravel(), Y.ravel()), float).reshape(-1)
    ok = np.isfinite(ze) & np.isfinite(zt)
    if not ok.any():
        return {"rmse_mm": float("nan"), "max_mm": float("nan"), "bias_mm": float("nan"),
                "below_fraction": float("nan"), "coverage": 0.0}
    err = ze[ok] - zt[ok]
    return {"rmse_mm": float(np.sqrt(np.mean(err ** 2)) * 1e3),
            "max_mm": float(np.max(np.abs(err)) * 1e3),
            "bias_mm": float(np.mean(err) * 1e3),
            "below_fraction": float(np.mean(err < 0.0)),
            "coverage": float(ok.mean())}


def contact_metrics(p_W: np.ndarray, n_W: np.ndarray, p_true: np.ndarray,
                    n_true: np.ndarray) -> dict:
    """Normal error [deg] and position error [mm] of recorded contacts against truth (all W)."""
    p_W, n_W = np.asarray(p_W, float).reshape(-1, 3), np.asarray(n_W, float).reshape(-1, 3)
    p_true, n_true = (np.asarray(p_true, float).reshape(-1, 3),
                      np.asarray(n_true, float).reshape(-1, 3))
    if len(p_W) == 0:
        nan = float("nan")
        return {"normal_error_deg": {"median": nan, "mean": nan, "max": nan},
                "position_error_mm": {"median": nan, "max": nan, "vertical_max": nan}}
    ang = angle_between_deg(n_W, n_true)
    ok = np.all(np.isfinite(n_true), axis=1)
    dp = (p_W - p_true) * 1e3
    okp = np.all(np.isfinite(p_true), axis=1)

    def stats(v):
        v = v[np.isfinite(v)]
        if len(v) == 0:
            return float("nan"), float("nan"), float("nan")
        return float(np.median(v)), float(np.mean(v)), float(np.max(v))

    med, mean, mx = stats(ang[ok]) if ok.any() else stats(np.array([]))
    dist = np.linalg.norm(dp[okp], axis=1) if okp.any() else np.array([])
    pmed, _, pmax = stats(dist)
    vmax = float(np.max(np.abs(dp[okp, 2]))) if okp.any() else float("nan")
    # Distance of the recorded point from the true tangent plane (through the true point, with
    # the true normal): what matters to an estimator that uses the point with its normal.
    okb = okp & ok
    plane = (np.abs(np.einsum("ij,ij->i", dp[okb], n_true[okb])) if okb.any() else np.array([]))
    plmed, _, plmax = stats(plane)
    return {"normal_error_deg": {"median": med, "mean": mean, "max": mx,
                                 "per_contact": [float(a) for a in ang]},
            "position_error_mm": {"median": pmed, "max": pmax, "vertical_max": vmax},
            "tangent_plane_distance_mm": {"median": plmed, "max": plmax}}


def write_metrics(path, metrics: dict) -> None:
    """Write the metrics as indented JSON (NaN as null), atomically."""

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (np.floating, float)):
            return None if not math.isfinite(float(v)) else float(v)
        if isinstance(v, (np.integer,)):
            return int(v)
        if isinstance(v, np.bool_):
            return bool(v)
        return v

    atomic_write_text(path, json.dumps(clean(metrics), indent=2) + "\n")


# ---- plots -------------------------------------------------------------------------------------
def _plt():
    matplotlib.use("Agg")
    return plt


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


LINE_LEAD_S = 3.0
"""Without the controller's phase stream: how long before a line's first contact its window
starts [s] (about one move between points)."""
LINE_TAIL_S = 1.0
"""Without the phase stream: how long after a line's last record its window ends [s]."""
ROBUST_PERCENTILES = (1.0, 99.0)
"""Percentiles of a trace's samples that set its y-limits (plus a margin): a spike of a few
samples (a lift-off's gyro burst) is marked at the border instead of flattening the trace."""


def _probe_pairs(contact_times) -> np.ndarray:
    """(n, 2) [t_contact, t_record] [s] from pairs or from record times alone."""
    a = np.asarray(contact_times, float)
    if a.ndim == 1:
        a = np.column_stack([a, a])
    return a.reshape(-1, 2)


def line_window(contact_times, lead_s: float = LINE_LEAD_S, tail_s: float = LINE_TAIL_S,
                phase: tuple | None = None, move_code: int | None = None,
                hold_codes: Sequence[int] = ()) -> tuple[float, float]:
    """Time window [s] of one survey line: its own probes and nothing of its neighbours'.

    ``contact_times``: the line's probes as record times or (t_contact, t_record) pairs. With
    the controller's phase stream ``phase = (t, code)``: the window starts where the move onto
    the line's first point starts (the last switch into ``move_code`` before its first
    contact) and ends where the retract after its last record ends (the first sample after it
    whose code is not in ``hold_codes``, the dwell and retract); without it ``lead_s`` before
    the first contact and ``tail_s`` after the last record."""
    pr = _probe_pairs(contact_times)
    first, last = float(pr[:, 0].min()), float(pr[:, 1].max())
    t0, t1 = first - lead_s, last + tail_s
    if phase is not None and move_code is not None:
        t, code = np.asarray(phase[0], float), np.asarray(phase[1]).reshape(-1).astype(int)
        starts = np.flatnonzero((code[1:] == move_code) & (code[:-1] != move_code)) + 1
        starts = starts[t[starts] < first]
        if len(starts):
            t0 = float(t[starts[-1]])
        after = np.flatnonzero((t > last) & ~np.isin(code, list(hold_codes)))
        if len(after):
            t1 = float(t[after[0]])
    return t0, t1


def _window(stream: dict, t0: float, t1: float) -> np.ndarray:
    t = np.asarray(stream["t"], float)
    return (t >= t0) & (t <= t1)


def _letter(k: int) -> str:
    return chr(ord("A") + k % 26) + ("" if k < 26 else str(k // 26))


def _mark_contacts(ax, probes, labels=True):
    """Each probe of the line: a dotted line where the contact is detected, its dwell shaded up
    to the record (the sample contacts.csv keeps), and its letter (A, B, ...) at the contact."""
    for k, (tc, tr) in enumerate(_probe_pairs(probes)):
        if tr > tc:
            ax.axvspan(tc, tr, color="0.85", lw=0, zorder=0)
        # Over the shade (its left edge), under the signal: the dotted line is seen.
        ax.axvline(tc, color="0.15", lw=1.1, ls=(0, (1.0, 1.5)), zorder=1.5)
        if labels:
            ax.annotate(_letter(k), (tc, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                        fontsize=9, fontweight="bold", color="0.2")


def robust_limits(y, percentiles=ROBUST_PERCENTILES, margin: float = 0.15,
                  min_span: float = 1e-9) -> tuple[float, float]:
    """y-limits from the ``percentiles`` of the finite samples, widened by ``margin`` of their
    span on each side (at least ``min_span`` wide)."""
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if not len(y):
        return -1.0, 1.0
    lo, hi = np.percentile(y, percentiles)
    span = max(hi - lo, min_span)
    return float(lo - margin * span), float(hi + margin * span)


def _robust_plot(ax, t, y, unit: str, **style) -> int:
    """Plot y(t) inside robust y-limits; samples beyond them are drawn as red triangles on the
    border (legend: how many and the extreme). Returns the number off scale."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    lo, hi = robust_limits(y, min_span=style.pop("min_span", 1e-9))
    ax.plot(t, np.clip(y, lo, hi), **style)
    ax.set_ylim(lo, hi)
    over, under = y > hi, y < lo
    n = int(over.sum() + under.sum())
    if n:
        ext = y[over | under][np.argmax(np.abs(y[over | under] - (lo + hi) / 2))]
        ax.plot(t[over], np.full(over.sum(), hi), "^", color="C3", ms=5, clip_on=False,
                label=f"{n} samples off scale (extreme {ext:.3g} {unit})")
        ax.plot(t[under], np.full(under.sum(), lo), "v", color="C3", ms=5, clip_on=False)
        ax.legend(fontsize=7, loc="lower right", framealpha=0.8)
    return n


PROBES_CAPTION = ("dotted: contact detected (the left edge of each shade); shaded: the dwell until "
                  "the contact is "
                  "recorded (its sample in contacts.csv).")


def _caption(ax, probes, line_label: str, extra: str = "", below_pt: float = 34.0) -> None:
    """A caption under ``ax`` (``below_pt`` points under its bottom, clear of the x label): what
    the letters are, then ``extra`` on a line of its own."""
    n = len(_probe_pairs(probes))
    letters = f"{_letter(0)}-{_letter(n - 1)}" if n > 1 else _letter(0)
    text = f"{letters}: the {n} probes of {line_label}, in the order taken."
    if extra:
        text += "\n" + extra
    ax.annotate(text, (0.0, 0.0), xycoords="axes fraction", xytext=(0, -below_pt),
                textcoords="offset points", ha="left", va="top", fontsize=7.5, color="0.25")


def pitch_deg(R: np.ndarray) -> np.ndarray:
    """Pitch (about y_W, roll-pitch-yaw extrinsic x-y-z) of rotation matrices (n,3,3) [deg]."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    return np.degrees(np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0)))


def plot_line_signals(out_dir: Path, streams: dict, contact_times: Sequence,
                      title: str = "", window: tuple[float, float] | None = None,
                      line_label: str = "the line") -> list[Path]:
    """Figures 5.3-5.5 over one line: barometer, accelerometer x, gyroscope x.

    ``contact_times``: the line's probes, record times or (t_contact, t_record) pairs [s];
    ``window``: the line's time window (:func:`line_window`; default from the probes alone)."""
    plt = _plt()
    out_dir = Path(out_dir)
    t0, t1 = window if window is not None else line_window(contact_times)
    paths = []
    b = streams["barometer"]
    imu = streams["imu"]
    mb, mi = _window(b, t0, t1), _window(imu, t0, t1)
    specs = [("fig5_3_barometer.png", b["t"][mb], np.asarray(b["pressure_kPa"])[mb],
              "pressure [kPa]", "kPa", "Barometer", "5.3", 0.05),
             ("fig5_4_accelerometer.png", imu["t"][mi], np.asarray(imu["accel_S"])[mi, 0],
              "accelerometer x_S [m/s$^2$]", "m/s^2", "Accelerometer x", "5.4", 0.05),
             ("fig5_5_gyroscope.png", imu["t"][mi], np.degrees(np.asarray(imu["gyro_S"])[mi, 0]),
              "gyroscope x_S [deg/s]", "deg/s", "Gyroscope x", "5.5", 0.5)]
    for name, t, y, ylabel, unit, what, thesis, min_span in specs:
        fig, ax = plt.subplots(figsize=(8, 3))
        _robust_plot(ax, t, y, unit, lw=0.9, color="C0", min_span=min_span)
        ax.set_xlim(t0, t1)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{what} over a line{title} (cf. thesis fig. {thesis})", pad=16)
        _mark_contacts(ax, contact_times)
        _caption(ax, contact_times, line_label, PROBES_CAPTION + "\ny-limits: 1st-99th "
                 "percentile of the window; red triangles: samples beyond them.")
        paths.append(_save(fig, out_dir / name))
    return paths


def _arrows_along(ax, x, y, every: float, color="0.2"):
    """Arrowheads along the polyline (x, y) every ``every`` of arc length (its units)."""
    d = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(d)])
    for target in np.arange(every / 2, s[-1], every):
        k = int(np.searchsorted(s, target))
        k = min(max(k, 1), len(x) - 1)
        j = max(k - 1, 0)
        while j > 0 and np.hypot(x[k] - x[j], y[k] - y[j]) < 1e-6:
            j -= 1
        if np.hypot(x[k] - x[j], y[k] - y[j]) < 1e-6:
            continue
        ax.annotate("", xy=(x[k], y[k]), xytext=(x[j], y[j]),
                    arrowprops=dict(arrowstyle="-|>", color=color, lw=0, mutation_scale=11))


def plot_path_and_pitch(out_dir: Path, streams: dict, contact_times: Sequence,
                        pitch_E_deg: np.ndarray, pitch_S_deg: np.ndarray,
                        pitch_S_true_deg: np.ndarray | None = None, title: str = "",
                        window: tuple[float, float] | None = None,
                        line_label: str = "the line") -> list[Path]:
    """Figures 5.6 (end-effector x-z path in W, coloured by time, arrows along the direction
    of travel, each probe's end-effector position at its record lettered) and 5.7
    (end-effector and sensor pitch) over a line. ``pitch_*`` are sampled at
    ``streams['arm']['t']``; ``contact_times`` and ``window`` as in :func:`plot_line_signals`."""
    plt = _plt()
    out_dir = Path(out_dir)
    t0, t1 = window if window is not None else line_window(contact_times)
    pr = _probe_pairs(contact_times)
    arm = streams["arm"]
    m = _window(arm, t0, t1)
    ta = np.asarray(arm["t"], float)
    p = np.asarray(arm["p_WE"], float)
    x, z, tw = p[m, 0] * 1e3, p[m, 2] * 1e3, ta[m]
    fig, ax = plt.subplots(figsize=(7, 4.6))
    if len(x) > 1:
        seg = np.stack([np.column_stack([x[:-1], z[:-1]]), np.column_stack([x[1:], z[1:]])],
                       axis=1)
        lc = LineCollection(seg, cmap="viridis", lw=1.6)
        lc.set_array(tw[:-1])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="time [s]", pad=0.02, shrink=0.85)
        span = max(np.ptp(x), np.ptp(z), 1.0)
        _arrows_along(ax, x, z, every=span / 6)
        ax.plot(x[0], z[0], "o", mfc="w", mec="k", ms=7, label="start of the line's window")
        ax.plot(x[-1], z[-1], "s", mfc="w", mec="k", ms=7, label="end")
        for k, (_, tr) in enumerate(pr):
            i = int(np.clip(np.searchsorted(ta, tr), 0, len(ta) - 1))
            ax.plot(p[i, 0] * 1e3, p[i, 2] * 1e3, "x", color="C3", ms=8, mew=2,
                    label="contact recorded" if k == 0 else None)
            ax.annotate(_letter(k), (p[i, 0] * 1e3, p[i, 2] * 1e3), xytext=(0, -13),
                        textcoords="offset points", ha="center", fontsize=9, fontweight="bold",
                        color="C3")
        mx, mz = 0.08 * max(np.ptp(x), 5.0), 0.12 * max(np.ptp(z), 5.0)
        ax.set_xlim(x.min() - mx, x.max() + mx)
        ax.set_ylim(z.min() - mz - 3.0, z.max() + mz)

        # Under the axes and their x label, a fixed 33 points down whatever the axes' height
        # (equal scales make it vary): never over the path, never over the label.
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 0.0), ncol=3,
                  frameon=False, bbox_transform=ax.transAxes + ScaledTranslation(
                      0.0, -33.0 / 72.0, fig.dpi_scale_trans))
    ax.set_xlabel("end effector x_W [mm]")
    ax.set_ylabel("end effector z_W [mm]")
    ax.set_aspect("equal", adjustable="box")
    # Two lines, within the axes' width: the colour bar beside them never runs under it.
    ax.set_title("End-effector path over a line (cf. thesis fig. 5.6)"
                 + (f"\n{title.strip()}" if title.strip() else ""), fontsize=11)
    _caption(ax, contact_times, line_label, "x: the end effector when each contact is "
             "recorded; arrows: direction of travel;\ncolour: time; equal scales.",
             below_pt=52.0)
    paths = [_save(fig, out_dir / "fig5_6_translation.png")]
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    _robust_plot(axes[0], ta[m], np.asarray(pitch_E_deg)[m], "deg", lw=1.0, color="C0",
                 min_span=0.5)
    axes[0].set_ylabel("end effector pitch [deg]")
    ys = np.asarray(pitch_S_deg)[m]
    both = ys if pitch_S_true_deg is None else np.concatenate(
        [ys, np.asarray(pitch_S_true_deg)[m]])
    lo, hi = robust_limits(both, min_span=0.5)
    axes[1].plot(ta[m], np.clip(ys, lo, hi), lw=1.0, color="C1", label="sensor (fused, aligned)")
    if pitch_S_true_deg is not None:
        axes[1].plot(ta[m], np.clip(np.asarray(pitch_S_true_deg)[m], lo, hi), lw=0.8, ls=":",
                     color="k", label="sensor (simulation truth)")
    axes[1].set_ylim(lo, hi)
    axes[1].legend(fontsize=8)
    axes[1].set_ylabel("sensor pitch [deg]")
    axes[1].set_xlabel("time [s]")
    axes[1].set_xlim(t0, t1)
    for ax in axes:
        _mark_contacts(ax, contact_times, labels=ax is axes[0])
    axes[0].set_title(f"Orientation over a line{title} (cf. thesis fig. 5.7)", pad=16)
    _caption(axes[1], contact_times, line_label, PROBES_CAPTION + "\ny-limits: 1st-99th "
             "percentile of the window; values beyond drawn at the border.")
    paths.append(_save(fig, out_dir / "fig5_7_orientation.png"))
    return paths


