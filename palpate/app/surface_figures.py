"""The survey report's surface figures (frame W, millimetres): contacts with normals and control
points (thesis figure 5.8), the estimate and its patches (5.9) and the probe order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from palpate.app.report import _plt, _save
from palpate.systems.bezier import evaluate_grid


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
