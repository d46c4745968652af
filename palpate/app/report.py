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

import json
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    import io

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
        ax.axvline(tc, color="0.45", lw=0.8, ls=":", zorder=0)
        if tr > tc:
            ax.axvspan(tc, tr, color="0.85", lw=0, zorder=0)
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


PROBES_CAPTION = ("dotted: contact detected; shaded: the dwell until the contact is "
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
    from matplotlib.collections import LineCollection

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
        fig.colorbar(lc, ax=ax, label="time [s]", pad=0.02)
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
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.13), ncol=3,
                  frameon=False)                  # under the axes: never over the path
    ax.set_xlabel("end effector x_W [mm]")
    ax.set_ylabel("end effector z_W [mm]")
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"End-effector path over a line{title} (cf. thesis fig. 5.6)")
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


def _frame_3d(ax, pts, *, exaggerate_to: float | None = None, margin: float = 0.08) -> float:
    """Frame 3-D points (mm): x and y at one scale with ``margin`` of their span around them
    (border points stay inside), z at the same scale (returns 1.0) or, with ``exaggerate_to``,
    drawn at least that fraction of the x-y span tall; returns the z exaggeration drawn."""
    pts = np.asarray(pts, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c = (lo + hi) / 2
    r = max((hi[:2] - lo[:2]).max() / 2, 1.0) * (1.0 + margin)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    rz = max((hi[2] - lo[2]) / 2, 0.5) * (1.0 + margin)
    ax.set_zlim(c[2] - rz, c[2] + rz)
    factor = 1.0
    if exaggerate_to is not None:
        factor = max(1.0, exaggerate_to * r / rz)
    ax.set_box_aspect((1.0, 1.0, rz * factor / r))
    return factor


def _z_label(factor: float) -> str:
    return ("z_W [mm] (true scale)" if factor < 1.05
            else f"z_W [mm] (drawn {factor:.1f}x taller than x, y)")


#: Marker colour of each contact quality class (systems/contact_quality.py) in the figures.
QUALITY_COLORS = {"ok": "C3", "edge": "C1", "bridged": "C4", "tainted": "k"}


def plot_markers(out_dir: Path, p_W: np.ndarray, n_W: np.ndarray, nets: np.ndarray,
                 title: str = "", quality=None) -> Path:
    """Figure 5.8: contacts with their normals, and the calculated control points (green), all
    W, at true scale (x, y and z in one scale, so a normal's tilt is the one drawn); with
    ``quality`` (one class per contact) the contacts drawn per class."""
    plt = _plt()
    p_W = np.asarray(p_W, float).reshape(-1, 3) * 1e3
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    q = (np.array(["ok"] * len(p_W)) if quality is None
         else np.asarray(quality).reshape(-1))
    for cls, colour in QUALITY_COLORS.items():
        m = q == cls
        if m.any():
            ax.scatter(p_W[m, 0], p_W[m, 1], p_W[m, 2], color=colour, s=25,
                       marker="o" if cls == "ok" else "X", depthshade=False,
                       label="contacts" if quality is None else f"contacts: {cls} ({m.sum()})")
    pts = [p_W]
    L = 0.0
    if len(p_W):
        span = max(np.ptp(p_W[:, 0]), np.ptp(p_W[:, 1]), 10.0)
        L = 0.15 * span
        ax.quiver(p_W[:, 0], p_W[:, 1], p_W[:, 2], n_W[:, 0] * L, n_W[:, 1] * L, n_W[:, 2] * L,
                  color="C0", lw=1.2, arrow_length_ratio=0.15,
                  label=f"normals ({L:.0f} mm long)")
        pts.append(p_W + n_W * L)
    if nets is not None and len(nets):
        nets = np.asarray(nets, float) * 1e3
        ctrl = np.concatenate([nets[:, 1, :, :].reshape(-1, 3), nets[:, :, 1, :].reshape(-1, 3)])
        ctrl = np.unique(np.round(ctrl, 9), axis=0)
        ax.scatter(ctrl[:, 0], ctrl[:, 1], ctrl[:, 2], color="C2", s=10, label="control points",
                   depthshade=False)
        pts.append(ctrl)
    ax.set_xlabel("x_W [mm]")
    ax.set_ylabel("y_W [mm]")
    pts = np.concatenate(pts)
    factor = _frame_3d(ax, pts) if len(pts) else 1.0   # an empty survey has nothing to frame
    ax.set_zlabel(_z_label(factor))
    from matplotlib.ticker import MaxNLocator

    ax.zaxis.set_major_locator(MaxNLocator(4))
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Contacts, normals and control points{title}\n(cf. thesis fig. 5.8; true "
                 "scale: a normal's tilt is as measured)")
    return _save(fig, Path(out_dir) / "fig5_8_markers.png")


def plot_estimate(out_dir: Path, estimate, region, p_W: np.ndarray | None = None, *,
                  truth=None, rmse_mm: float | None = None, title: str = "",
                  n: int = 41) -> Path:
    """Figure 5.9 of the estimate the run reports (any estimate with ``height(x, y)`` in W [m]:
    the GP or the thesis patches), sampled on an n x n grid over ``region`` (x0, y0, x1, y1)
    [m], coloured by height, with the truth (``truth.height``) as a black wire-frame when known
    and the contacts (W [m]) as black dots. z is drawn exaggerated, by the factor its label
    states."""
    plt = _plt()
    x0, y0, x1, y1 = (float(v) for v in region)
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = np.asarray(estimate.height(X, Y), float).reshape(X.shape)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    pts = [np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]) * 1e3]
    ax.plot_surface(X * 1e3, Y * 1e3, np.ma.masked_invalid(Z * 1e3), cmap="viridis", alpha=0.9,
                    linewidth=0, antialiased=True, rcount=n, ccount=n)
    handles = []
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    method = getattr(estimate, "method", type(estimate).__name__)
    handles.append(Patch(color=plt.get_cmap("viridis")(0.6), label=f"estimate ({method})"))
    if truth is not None:
        k = max(1, n // 10)
        Zt = np.asarray(truth.height(X, Y), float).reshape(X.shape)
        ax.plot_wireframe(X * 1e3, Y * 1e3, Zt * 1e3, rstride=k, cstride=k, color="k", lw=0.5,
                          alpha=0.7)
        pts.append(np.column_stack([X.ravel(), Y.ravel(), Zt.ravel()]) * 1e3)
        handles.append(Line2D([], [], color="k", lw=0.6, label="truth (simulation)"))
    if p_W is not None and len(p_W):
        p = np.asarray(p_W, float).reshape(-1, 3) * 1e3
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], color="k", s=8, depthshade=False)
        pts.append(p)
        handles.append(Line2D([], [], color="k", marker="o", ls="", ms=3, label="contacts"))
    ax.set_xlabel("x_W [mm]")
    ax.set_ylabel("y_W [mm]")
    factor = _frame_3d(ax, np.concatenate(pts), exaggerate_to=0.5, margin=0.03)
    ax.set_zlabel(_z_label(factor))
    ax.legend(handles=handles, fontsize=8, loc="upper left")
    err = "" if rmse_mm is None or not np.isfinite(rmse_mm) else f", RMSE {rmse_mm:.2f} mm"
    ax.set_title(f"Estimated surface{title}: {method}{err}\n(cf. thesis fig. 5.9; "
                 f"z drawn {factor:.1f}x)")
    return _save(fig, Path(out_dir) / "fig5_9_estimation.png")


def plot_patches(out_dir: Path, nets: np.ndarray, p_W: np.ndarray | None = None,
                 title: str = "", samples: int = 12) -> Path:
    """The Bezier patches, each in its own colour, with its iso-curves (W, mm; z exaggerated by
    the factor its label states) into ``fig5_9_estimation.png``; :func:`plot_estimate` draws
    the estimate a survey reports."""
    from palpate.systems.bezier import evaluate_grid

    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    pts = []
    if nets is not None and len(nets):
        u = np.linspace(0.0, 1.0, samples)
        grid = evaluate_grid(np.asarray(nets, float), u, u) * 1e3
        cmap = plt.get_cmap("tab20")
        for k, g in enumerate(grid):
            ax.plot_surface(g[..., 0], g[..., 1], g[..., 2], color=cmap(k % 20), alpha=0.85,
                            linewidth=0.3, edgecolor="0.2", shade=True)
        pts.append(grid.reshape(-1, 3))
    if p_W is not None and len(p_W):
        p = np.asarray(p_W, float).reshape(-1, 3) * 1e3
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], color="k", s=8, depthshade=False)
        pts.append(p)
    ax.set_xlabel("x_W [mm]")
    ax.set_ylabel("y_W [mm]")
    factor = _frame_3d(ax, np.concatenate(pts), exaggerate_to=0.5, margin=0.03) if pts else 1.0
    ax.set_zlabel(_z_label(factor))
    n = 0 if nets is None else len(nets)
    ax.set_title(f"Estimated surface: {n} Bezier patches{title} (cf. thesis fig. 5.9)")
    return _save(fig, Path(out_dir) / "fig5_9_estimation.png")


def plot_probe_order(out_dir: Path, estimate, p_W: np.ndarray, region, *,
                     seeds: int = 0, title: str = "") -> Path:
    """``probe_order.png``: the estimate's height over the region (W, x forward, y left, mm
    colours) with the probes numbered in the order they were taken; the first ``seeds`` (the
    adaptive survey's seed grid) drawn as squares, the planned ones as circles joined by the
    path the pad travelled."""
    plt = _plt()
    x0, y0, x1, y1 = (float(v) for v in region)
    fig, ax = plt.subplots(figsize=(6.2, 5.2))
    if estimate is not None:
        X, Y = np.meshgrid(np.linspace(x0, x1, 81), np.linspace(y0, y1, 81))
        Z = np.asarray(estimate.height(X, Y), float)
        cs = ax.contourf(X * 1e3, Y * 1e3, Z * 1e3, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=ax, label="estimated height z_W [mm]")
    p = np.asarray(p_W, float).reshape(-1, 3)
    if len(p):
        ax.plot(p[:, 0] * 1e3, p[:, 1] * 1e3, "-", color="white", lw=0.8, alpha=0.8)
        k = min(seeds, len(p))
        ax.plot(p[:k, 0] * 1e3, p[:k, 1] * 1e3, "s", ms=8, mfc="none", mec="red",
                label="seed probes")
        ax.plot(p[k:, 0] * 1e3, p[k:, 1] * 1e3, "o", ms=8, mfc="none", mec="orange",
                label="planned probes")
        for i, (x, y) in enumerate(p[:, :2] * 1e3, start=1):
            ax.annotate(str(i), (x, y), xytext=(4, 4), textcoords="offset points",
                        color="white", fontsize=8)
        ax.legend(loc="lower right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no contacts: nothing to draw", ha="center", va="center",
                transform=ax.transAxes)
    mx, my = 0.06 * (x1 - x0) + 1e-4, 0.06 * (y1 - y0) + 1e-4   # room for border probes
    ax.set_xlim((x0 - mx) * 1e3, (x1 + mx) * 1e3)
    ax.set_ylim((y0 - my) * 1e3, (y1 + my) * 1e3)
    ax.set_aspect("equal")
    ax.set_xlabel("x_W [mm]")
    ax.set_ylabel("y_W [mm]")
    ax.set_title(title or f"probe order ({len(p)} contacts)")
    return _save(fig, Path(out_dir) / "probe_order.png")
# ---- error and uncertainty maps (frame W, seen from above) -------------------------------------
HEIGHT_ERROR_CMAP = "RdBu_r"
"""Height error colours: blue where the estimate lies below the truth, red above, white 0."""
NORMAL_ERROR_CMAP = "viridis"
STD_CMAP = "magma"


def error_fields(estimate, region, *, surface=None, n: int = 61) -> dict:
    """The maps of an estimate over ``region`` (x0, y0, x1, y1) in W [m] on an n x n grid.

    Returns ``xs``, ``ys`` (n,) [m] and, indexed [i_x, i_y] (NaN where the estimate is not
    defined): ``height_error_m`` (estimate minus truth along z_W) and ``normal_error_deg``
    (angle between the estimate's and the truth's outward normals) when ``surface`` (the truth:
    ``height(x, y)``, ``normal(x, y)``) is given, else None; ``std_m`` (the estimate's posterior
    standard deviation of z_W, for estimates with ``std``, i.e. the GP) else None; ``method``.
    """
    x0, y0, x1, y1 = (float(v) for v in region)
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    z = np.asarray(estimate.height(X, Y), float).reshape(X.shape)
    out = {"xs": xs, "ys": ys, "method": getattr(estimate, "method", "?"),
           "height_error_m": None, "normal_error_deg": None, "std_m": None}
    if surface is not None:
        zt = np.asarray(surface.height(X, Y), float).reshape(X.shape)
        out["height_error_m"] = z - zt
        ne = np.asarray(estimate.normal_at(X, Y), float).reshape(-1, 3)
        nt = np.asarray(surface.normal(X, Y), float).reshape(-1, 3)
        ang = angle_between_deg(ne, nt).reshape(X.shape)
        ang[~np.isfinite(z)] = np.nan
        out["normal_error_deg"] = ang
    if hasattr(estimate, "std"):
        s = np.asarray(estimate.std(X, Y), float).reshape(X.shape)
        s[~np.isfinite(z)] = np.nan
        out["std_m"] = s
    return out


def _finite_max(a, floor: float) -> float:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return max(float(a.max()), floor) if a.size else floor


def map_scales(fields: dict) -> dict:
    """The colour scale of each map: ``{name: (cmap, vmin, vmax, unit scale, label)}``.

    Height error is symmetric about 0 (its largest |error|, at least 0.01 mm), normal error and
    std run from 0 to their maximum. The replay's vertex colours use the same scales.
    """
    scales = {}
    if fields.get("height_error_m") is not None:
        e = _finite_max(np.abs(fields["height_error_m"]) * 1e3, 0.01)
        scales["height_error_m"] = (HEIGHT_ERROR_CMAP, -e, e, 1e3,
                                    "height error, estimate - truth [mm]")
    if fields.get("normal_error_deg") is not None:
        scales["normal_error_deg"] = (NORMAL_ERROR_CMAP, 0.0,
                                      _finite_max(fields["normal_error_deg"], 0.1), 1.0,
                                      "normal error [deg]")
    if fields.get("std_m") is not None:
        scales["std_m"] = (STD_CMAP, 0.0, _finite_max(fields["std_m"] * 1e3, 0.001), 1e3,
                           "estimate std (GP posterior) [mm]")
    return scales


def colors_for(values, scale) -> np.ndarray:
    """sRGB colours (n, 3) in [0, 1] of ``values`` (SI units) on a scale of :func:`map_scales`;
    NaN values are grey."""
    import matplotlib

    cmap, vmin, vmax, unit, _ = scale
    v = np.asarray(values, float).reshape(-1) * unit
    t = np.clip((v - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    rgb = np.asarray(matplotlib.colormaps[cmap](t))[:, :3]
    rgb[~np.isfinite(v)] = 0.6
    return rgb


MAP_PANEL_IN = 3.4
"""The longer side of one map panel [in]; the other follows the region's aspect."""


def _map_layout(x_span: float, y_span: float, n: int) -> tuple[int, int, float, float]:
    """(rows, columns, panel width, panel height) [in] of ``n`` map panels of a region
    ``x_span`` x ``y_span`` (any unit) at equal scale: side by side unless the region is more
    than twice as wide as tall (then stacked), each panel at least 1.3 in on its short side."""
    a = max(x_span, 1e-12) / max(y_span, 1e-12)
    if a > 2.0:
        w = 2.0 * MAP_PANEL_IN
        return n, 1, w, max(w / a, 1.3)
    h = MAP_PANEL_IN
    return 1, n, max(h * a, 1.3), h


def error_maps_figure(fields: dict, p_W, *, title: str = ""):
    """The map figure (a matplotlib Figure, x_W right, y_W up, millimetres, equal scales, each
    panel sized to the region so a narrow or wide one fills it): the height error and normal
    error (when the truth is known) and the estimate's std (or a panel saying the method gives
    none), each with its labelled colour bar and the probe points (contacts ``p_W`` (n, 3),
    W [m]) as black dots."""
    plt = _plt()
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    scales = map_scales(fields)
    panels = [k for k in ("height_error_m", "normal_error_deg") if fields.get(k) is not None]
    panels.append("std_m")
    xs, ys = fields["xs"] * 1e3, fields["ys"] * 1e3
    extent = (xs[0], xs[-1], ys[0], ys[-1])
    mx, my = 0.04 * (extent[1] - extent[0]), 0.04 * (extent[3] - extent[2])
    mx = my = max(mx, my, 0.5)                     # probe points on the edge show whole
    rows, cols, pw, ph = _map_layout(extent[1] - extent[0] + 2 * mx,
                                     extent[3] - extent[2] + 2 * my, len(panels))
    # Room per panel: the colour bar and its label right (1.5 in), tick labels and the axis
    # label left (0.9 in), the title above and the x label below (0.9 in).
    fig, axes = plt.subplots(rows, cols, figsize=(cols * (pw + 2.0), rows * (ph + 0.9) + 0.8),
                             squeeze=False)
    axes = axes.ravel()
    p = np.asarray(p_W, float).reshape(-1, 3) * 1e3
    names = {"height_error_m": "Height error", "normal_error_deg": "Normal error",
             "std_m": "Estimate std"}
    for ax, key in zip(axes, panels):
        ax.set_xlabel("x_W [mm]")
        ax.set_ylabel("y_W [mm]")
        ax.set_xlim(extent[0] - mx, extent[1] + mx)
        ax.set_ylim(extent[2] - my, extent[3] + my)
        ax.set_aspect("equal")
        # About one tick per 0.8 in: readable on a narrow region too.
        ax.xaxis.set_major_locator(MaxNLocator(max(2, int(pw / 0.8)), steps=[1, 2, 2.5, 5, 10]))
        ax.yaxis.set_major_locator(MaxNLocator(max(2, int(ph / 0.6)), steps=[1, 2, 2.5, 5, 10]))
        if key in scales:
            cmap_name, vmin, vmax, unit, label = scales[key]
            cmap = plt.get_cmap(cmap_name).with_extremes(bad="0.85")
            data = np.ma.masked_invalid(fields[key] * unit)
            im = ax.imshow(data.T, origin="lower", extent=extent, cmap=cmap, vmin=vmin,
                           vmax=vmax, interpolation="nearest", aspect="equal")
            cax = make_axes_locatable(ax).append_axes("right", size=0.15, pad=0.1)
            bar = fig.colorbar(im, cax=cax)
            cax.set_label("<colorbar>")
            bar.set_label(label)
            ax.set_title(names[key])
        else:
            ax.set_facecolor("0.93")
            ax.text(0.5, 0.5, f"no std: method\n{fields['method']}\ngives no\nuncertainty\n"
                    "(the GP does)", transform=ax.transAxes, ha="center", va="center",
                    fontsize=9, zorder=4, bbox=dict(facecolor="w", edgecolor="0.5"))
            ax.set_title("Estimate std:\nnot available" if pw < 2.5
                         else "Estimate std: not available")
        if len(p):
            ax.scatter(p[:, 0], p[:, 1], s=14, c="k", edgecolors="w", linewidths=0.6,
                       label="probe points", zorder=3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    what = ("Where the estimate is wrong or unsure" if len(panels) > 1
            else "Estimate uncertainty")
    fig.suptitle(f"{what}{title}\nmethod {fields['method']}, seen from above; "
                 "black dots: probe points", fontsize=11)
    fig.tight_layout()
    return fig


def plot_error_maps(out_dir, estimate, region, p_W, *, surface=None, title: str = "",
                    n: int = 61, fields: dict | None = None) -> Path:
    """Write ``error_maps.png`` (truth known: height error, normal error, std) or, without the
    truth (the real arm), ``std_map.png`` (the std alone) into ``out_dir``; see
    :func:`error_maps_figure`. ``fields``: those of :func:`error_fields`, if already computed."""
    if fields is None:
        fields = error_fields(estimate, region, surface=surface, n=n)
    fig = error_maps_figure(fields, p_W, title=title)
    name = "error_maps.png" if fields["height_error_m"] is not None else "std_map.png"
    return _save(fig, Path(out_dir) / name)
