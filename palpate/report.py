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


def line_window(contact_t: Sequence[float], lead_s: float = 3.0, tail_s: float = 1.5):
    """Time window [s] covering the probes of one line (their record times)."""
    t = np.asarray(contact_t, float)
    return float(t.min() - lead_s), float(t.max() + tail_s)


def _window(stream: dict, t0: float, t1: float) -> np.ndarray:
    t = np.asarray(stream["t"], float)
    return (t >= t0) & (t <= t1)


def _mark_contacts(ax, times, labels=True):
    for k, tc in enumerate(times):
        ax.axvline(tc, color="0.6", lw=0.8, ls="--", zorder=0)
        if labels:
            ax.annotate(chr(ord("A") + k % 26), (tc, 1.0), xycoords=("data", "axes fraction"),
                        ha="center", va="bottom", fontsize=8, color="0.3")


def pitch_deg(R: np.ndarray) -> np.ndarray:
    """Pitch (about y_W, roll-pitch-yaw extrinsic x-y-z) of rotation matrices (n,3,3) [deg]."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    return np.degrees(np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0)))


def plot_line_signals(out_dir: Path, streams: dict, contact_times: Sequence[float],
                      title: str = "") -> list[Path]:
    """Figures 5.3-5.5 over one line: barometer, accelerometer x, gyroscope x."""
    plt = _plt()
    out_dir = Path(out_dir)
    t0, t1 = line_window(contact_times)
    paths = []
    b = streams["barometer"]
    m = _window(b, t0, t1)
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(b["t"][m], b["pressure_kPa"][m], lw=1.0, label="barometer")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pressure [kPa]")
    ax.set_title(f"Barometer over a line{title} (cf. thesis fig. 5.3)", pad=14)
    _mark_contacts(ax, contact_times)
    paths.append(_save(fig, out_dir / "fig5_3_barometer.png"))
    imu = streams["imu"]
    m = _window(imu, t0, t1)
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(imu["t"][m], imu["accel_S"][m, 0], lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("accelerometer x_S [m/s$^2$]")
    ax.set_title(f"Accelerometer x over a line{title} (cf. thesis fig. 5.4)", pad=14)
    _mark_contacts(ax, contact_times)
    paths.append(_save(fig, out_dir / "fig5_4_accelerometer.png"))
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(imu["t"][m], np.degrees(imu["gyro_S"][m, 0]), lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("gyroscope x_S [deg/s]")
    ax.set_title(f"Gyroscope x over a line{title} (cf. thesis fig. 5.5)", pad=14)
    _mark_contacts(ax, contact_times)
    paths.append(_save(fig, out_dir / "fig5_5_gyroscope.png"))
    return paths


def plot_path_and_pitch(out_dir: Path, streams: dict, contact_times: Sequence[float],
                        pitch_E_deg: np.ndarray, pitch_S_deg: np.ndarray,
                        pitch_S_true_deg: np.ndarray | None = None, title: str = "") -> list[Path]:
    """Figures 5.6 (end-effector x-z path) and 5.7 (end-effector and sensor pitch) over a line.

    ``pitch_*`` are sampled at ``streams['arm']['t']``.
    """
    plt = _plt()
    out_dir = Path(out_dir)
    t0, t1 = line_window(contact_times)
    arm = streams["arm"]
    m = _window(arm, t0, t1)
    p = np.asarray(arm["p_WE"], float)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(p[m, 0] * 1e3, p[m, 2] * 1e3, lw=1.0)
    ax.set_xlabel("end effector x_W [mm]")
    ax.set_ylabel("end effector z_W [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"End-effector path over a line{title} (cf. thesis fig. 5.6)")
    paths = [_save(fig, out_dir / "fig5_6_translation.png")]
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(arm["t"][m], np.asarray(pitch_E_deg)[m], lw=1.0, color="C0")
    axes[0].set_ylabel("end effector pitch [deg]")
    axes[1].plot(arm["t"][m], np.asarray(pitch_S_deg)[m], lw=1.0, color="C1",
                 label="sensor (fused, aligned)")
    if pitch_S_true_deg is not None:
        axes[1].plot(arm["t"][m], np.asarray(pitch_S_true_deg)[m], lw=0.8, ls=":", color="k",
                     label="sensor (simulation truth)")
        axes[1].legend(fontsize=8)
    axes[1].set_ylabel("sensor pitch [deg]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        _mark_contacts(ax, contact_times, labels=ax is axes[0])
    axes[0].set_title(f"Orientation over a line{title} (cf. thesis fig. 5.7)", pad=14)
    paths.append(_save(fig, out_dir / "fig5_7_orientation.png"))
    return paths


def _equal_3d(ax, pts):
    """Equal x-y scale; z on its own range (relief is small against the region: exaggerated,
    as in the thesis's figures), drawn half as tall as wide."""
    pts = np.asarray(pts, float).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, max((hi[:2] - lo[:2]).max() / 2, 1e-3)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    rz = max((hi[2] - lo[2]) / 2, 1e-3) * 1.1
    ax.set_zlim(c[2] - rz, c[2] + rz)
    ax.set_box_aspect((1.0, 1.0, 0.5))


#: Marker colour of each contact quality class (systems/contact_quality.py) in the figures.
QUALITY_COLORS = {"ok": "C3", "edge": "C1", "bridged": "C4", "tainted": "k"}


def plot_markers(out_dir: Path, p_W: np.ndarray, n_W: np.ndarray, nets: np.ndarray,
                 title: str = "", quality=None) -> Path:
    """Figure 5.8: contacts with their normals, and the calculated control points (green);
    with ``quality`` (one class per contact) the contacts drawn per class."""
    plt = _plt()
    p_W = np.asarray(p_W, float).reshape(-1, 3) * 1e3
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    q = (np.array(["ok"] * len(p_W)) if quality is None
         else np.asarray(quality).reshape(-1))
    for cls, colour in QUALITY_COLORS.items():
        m = q == cls
        if m.any():
            ax.scatter(p_W[m, 0], p_W[m, 1], p_W[m, 2], color=colour, s=25,
                       marker="o" if cls == "ok" else "X", depthshade=False,
                       label="contacts" if quality is None else f"contacts: {cls} ({m.sum()})")
    if len(p_W):
        span = max(np.ptp(p_W[:, 0]), np.ptp(p_W[:, 1]), 10.0)
        L = 0.12 * span
        ax.quiver(p_W[:, 0], p_W[:, 1], p_W[:, 2], n_W[:, 0] * L, n_W[:, 1] * L, n_W[:, 2] * L,
                  color="C0", lw=1.0, label="normals")
    pts = [p_W]
    if nets is not None and len(nets):
        nets = np.asarray(nets, float) * 1e3
        ctrl = np.concatenate([nets[:, 1, :, :].reshape(-1, 3), nets[:, :, 1, :].reshape(-1, 3)])
        ctrl = np.unique(np.round(ctrl, 9), axis=0)
        ax.scatter(ctrl[:, 0], ctrl[:, 1], ctrl[:, 2], color="C2", s=10, label="control points",
                   depthshade=False)
        pts.append(ctrl)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm] (scale exaggerated)")
    pts = np.concatenate(pts)
    if len(pts):                    # guard: an empty survey has nothing to frame
        _equal_3d(ax, pts)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Contacts, normals and control points{title} (cf. thesis fig. 5.8)")
    return _save(fig, Path(out_dir) / "fig5_8_markers.png")


def plot_patches(out_dir: Path, nets: np.ndarray, p_W: np.ndarray | None = None,
                 title: str = "", samples: int = 12) -> Path:
    """Figure 5.9: the Bezier patches, each in its own colour, with its iso-curves."""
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
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm] (scale exaggerated)")
    if pts:
        _equal_3d(ax, np.concatenate(pts))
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


def error_maps_figure(fields: dict, p_W, *, title: str = ""):
    """The map figure (a matplotlib Figure, x_W right, y_W up, millimetres): beside each other
    the height error and normal error (when the truth is known) and the estimate's std (or a
    panel saying the method gives none), each with its labelled colour bar and the probe points
    (contacts ``p_W`` (n, 3), W [m]) as black dots."""
    plt = _plt()
    from matplotlib.ticker import MaxNLocator

    scales = map_scales(fields)
    panels = [k for k in ("height_error_m", "normal_error_deg") if fields.get(k) is not None]
    panels.append("std_m")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.2), squeeze=False)
    xs, ys = fields["xs"] * 1e3, fields["ys"] * 1e3
    extent = (xs[0], xs[-1], ys[0], ys[-1])
    p = np.asarray(p_W, float).reshape(-1, 3) * 1e3
    names = {"height_error_m": "Height error", "normal_error_deg": "Normal error",
             "std_m": "Estimate std"}
    for ax, key in zip(axes[0], panels):
        ax.set_xlabel("x_W [mm]")
        ax.set_ylabel("y_W [mm]")
        mx, my = 0.04 * (extent[1] - extent[0]), 0.04 * (extent[3] - extent[2])
        ax.set_xlim(extent[0] - mx, extent[1] + mx)      # probe points on the edge show whole
        ax.set_ylim(extent[2] - my, extent[3] + my)
        ax.set_aspect("equal")
        ax.xaxis.set_major_locator(MaxNLocator(4))      # readable on a narrow region too
        ax.yaxis.set_major_locator(MaxNLocator(5))
        if key in scales:
            cmap_name, vmin, vmax, unit, label = scales[key]
            cmap = plt.get_cmap(cmap_name).with_extremes(bad="0.85")
            data = np.ma.masked_invalid(fields[key] * unit)
            im = ax.imshow(data.T, origin="lower", extent=extent, cmap=cmap, vmin=vmin,
                           vmax=vmax, interpolation="nearest", aspect="equal")
            bar = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
            bar.set_label(label)
            ax.set_title(names[key])
        else:
            ax.set_facecolor("0.93")
            ax.text(0.5, 0.5, f"no std: method {fields['method']}\ngives no uncertainty\n"
                    "(the GP does)", transform=ax.transAxes, ha="center", va="center",
                    fontsize=10, zorder=4, bbox=dict(facecolor="w", edgecolor="0.5"))
            ax.set_title("Estimate std: not available")
        if len(p):
            ax.scatter(p[:, 0], p[:, 1], s=14, c="k", edgecolors="w", linewidths=0.6,
                       label="probe points", zorder=3)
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
