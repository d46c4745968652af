"""The follow-up probes in a survey's report (issue 33): metrics.json's ``follow_up`` block and
the figure ``follow_ups.png``, where each follow-up went and what it changed.

The survey before the follow-ups is the estimate of the contacts recorded when they were
planned (``record.follow_up_at``; the grid's, bit for bit what ``--follow-up 0`` records), each
classified as the survey's outputs classify (contact_quality.classify_contacts); after is the
survey's own estimate. Frames W, metres in the arrays, millimetres in the metrics' ``*_mm``.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from palpate.app import report
from palpate.systems.contact_quality import classify_contacts
from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays

FIGURE = "follow_ups.png"


def follow_up_targets(result) -> list:
    """The follow-up ProbeTargets of a survey (``origin`` "follow-up ..."), in order."""
    record = result.status.record
    return [tg for tg in getattr(record, "added", ()) if str(getattr(tg, "origin", ""))
            .startswith("follow-up")]


def estimate_before(result, *, method: str, plane: str = "mean"):
    """The estimate of the contacts recorded before the follow-ups, or None (too few)."""
    k = int(getattr(result.status.record, "follow_up_at", 0))
    contacts = tuple(result.contacts)[:k]
    if len(contacts) < 4:
        return None
    p, n, lines, idx = contacts_to_arrays(contacts)
    recorded = np.array([c.quality for c in contacts])
    q, _ = classify_contacts(p, n, tainted=recorded == "tainted")
    try:
        return estimate_from_arrays(p, n, lines, idx, method=method, quality=q, plane=plane)
    except ValueError:
        return None


def follow_up_metrics(result, *, method: str, surface, region, estimate_after, budget: int,
                      plane: str = "mean") -> dict | None:
    """metrics.json's ``follow_up`` (None when the survey planned none): planned, run (a
    contact recorded), missed, dropped (no pitch reaches; with the sentences), the RMSE
    before/after against the truth [mm] where it is known, and per follow-up its target,
    pitch, reason, contact and the estimate's change there [mm]."""
    record = result.status.record
    if not getattr(record, "follow_up_planned", False):
        return None
    targets = follow_up_targets(result)
    recorded = {(c.line, c.index): c for c in result.contacts}
    missed = {(m.line, m.index) for m in result.misses}
    before = estimate_before(result, method=method, plane=plane)
    rows = []
    for tg in targets:
        c = recorded.get((tg.line, tg.index))
        row = {"line": tg.line, "index": tg.index, "target_m": [tg.x, tg.y],
               "pitch_deg": math.degrees(tg.pitch), "reason": tg.origin,
               "contact": c is not None, "missed": (tg.line, tg.index) in missed}
        if c is not None:
            x, y = float(c.p_W[0]), float(c.p_W[1])
            row["contact_m"] = [float(v) for v in c.p_W]
            row["quality"] = c.quality
            if before is not None and estimate_after is not None:
                row["change_mm"] = 1e3 * float(np.asarray(estimate_after.height(x, y))
                                               - np.asarray(before.height(x, y)))
            if surface is not None:
                row["contact_height_error_mm"] = 1e3 * float(
                    c.p_W[2] - np.asarray(surface.height(x, y)))
        rows.append(row)
    out = {"budget": int(budget),
           "planned": len(targets), "run": sum(r["contact"] for r in rows),
           "missed": sum(r["missed"] for r in rows),
           "dropped": len(getattr(record, "follow_up_dropped", ())),
           "dropped_reasons": list(getattr(record, "follow_up_dropped", ())),
           "contacts_before": int(getattr(record, "follow_up_at", 0)),
           "rmse_before_mm": float("nan"), "rmse_after_mm": float("nan"),
           "follow_ups": rows}
    if surface is not None and region is not None:
        if before is not None:
            out["rmse_before_mm"] = report.surface_errors(before.height, surface.height,
                                                          region)["rmse_mm"]
        if estimate_after is not None:
            out["rmse_after_mm"] = report.surface_errors(estimate_after.height,
                                                         surface.height, region)["rmse_mm"]
    return out


def plot_follow_ups(rep: Path, result, metrics: dict, *, method: str, region,
                    estimate_after, plane: str = "mean") -> Path | None:
    """``follow_ups.png``: the estimate's change made by the follow-ups over the region (after
    minus before [mm], W) with the grid's contacts, and each follow-up's target (a triangle
    pointing its pitch's low edge when pitched), arrows from the contacts that caused it and
    its number; dropped ones are listed in the title. None when there is nothing to draw."""
    matplotlib.use("Agg")
    if metrics is None or region is None:
        return None
    targets = follow_up_targets(result)
    before = estimate_before(result, method=method, plane=plane)
    x0, y0, x1, y1 = region
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    if before is not None and estimate_after is not None:
        X, Y = np.meshgrid(np.linspace(x0, x1, 61), np.linspace(y0, y1, 61))
        d = 1e3 * (np.asarray(estimate_after.height(X, Y)) - np.asarray(before.height(X, Y)))
        lim = max(float(np.nanmax(np.abs(d))), 1e-3)
        im = ax.pcolormesh(1e3 * X, 1e3 * Y, d.reshape(X.shape), cmap="RdBu_r", vmin=-lim,
                           vmax=lim, shading="auto")
        fig.colorbar(im, ax=ax, label="estimate after - before the follow-ups [mm]")
    k = int(getattr(result.status.record, "follow_up_at", 0))
    contacts = tuple(result.contacts)
    grid = np.array([c.p_W for c in contacts[:k]], float).reshape(-1, 3)
    ax.plot(1e3 * grid[:, 0], 1e3 * grid[:, 1], "k.", ms=6, label="contacts before")
    plans = list(getattr(result.status.record, "follow_ups", ()))
    recorded = {(c.line, c.index): c for c in contacts}
    for j, tg in enumerate(targets):
        f = plans[j] if j < len(plans) else None
        for i in (f.sources if f is not None else ()):
            if i < len(grid):
                ax.annotate("", xy=(1e3 * tg.x, 1e3 * tg.y),
                            xytext=(1e3 * grid[i, 0], 1e3 * grid[i, 1]),
                            arrowprops={"arrowstyle": "->", "color": "0.35", "lw": 0.8})
        c = recorded.get((tg.line, tg.index))
        marker = "^" if tg.pitch else "o"
        ax.plot(1e3 * tg.x, 1e3 * tg.y, marker, ms=9, mfc="none" if c is None else "gold",
                mec="k")
        ax.annotate(str(j), (1e3 * tg.x, 1e3 * tg.y), textcoords="offset points",
                    xytext=(5, 5), fontsize=8)
    ax.plot([], [], "o", mfc="gold", mec="k", label="follow-up (recorded)")
    ax.plot([], [], "^", mfc="gold", mec="k", label="pitched follow-up")
    ax.set_xlim(1e3 * x0 - 5, 1e3 * x1 + 5)
    ax.set_ylim(1e3 * y0 - 5, 1e3 * y1 + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("x_W [mm]")
    ax.set_ylabel("y_W [mm]")
    rb, ra = metrics.get("rmse_before_mm"), metrics.get("rmse_after_mm")
    rmse = (f"; RMSE {rb:.2f} -> {ra:.2f} mm" if rb is not None and ra is not None
            and np.isfinite(rb) and np.isfinite(ra) else "")
    ax.set_title(f"follow-ups: {metrics['planned']} planned, {metrics['run']} recorded, "
                 f"{metrics['dropped']} dropped{rmse}", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    path = Path(rep) / FIGURE
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
