"""A sweep's summary plot (``summary_errors.png``)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from palpate.fileio import atomic_write_bytes


# ---- plots ---------------------------------------------------------------------------------------
def plot_summary(out: Path, records: list[dict]) -> list[str]:
    """``summary_errors.png``: per surface (columns), the surface RMSE against probe count per
    method (top) and the contact normal error against probe count (bottom); points are the
    mean over seeds, bars the range. Returns the file names written."""
    ok = [r for r in records if r.get("status") == "ok"]
    if not ok:
        return []

    matplotlib.use("Agg")
    surfaces = list(dict.fromkeys(r["row"]["surface"] for r in ok))
    fig, axes = plt.subplots(2, len(surfaces), figsize=(4.2 * len(surfaces) + 0.6, 7.2),
                             squeeze=False)

    def series(rs, value, by):
        keys = list(dict.fromkeys(by(r) for r in rs))
        out = {}
        for k in keys:
            pts = {}
            for r in rs:
                if by(r) == k:
                    v = value(r)
                    if v is not None and np.isfinite(v):
                        row = r["row"]
                        n = row.get("adaptive_budget") or row["lines"] * row["points"]
                        pts.setdefault(n, []).append(v)
            if pts:
                x = sorted(pts)
                out[k] = (np.array(x), [np.array(pts[i]) for i in x])
        return out

    def vary_tag(r):
        v = r["row"].get("vary", {})
        return "".join(f", {k.split('.')[-1]}={json.dumps(x)}" for k, x in sorted(v.items()))

    for j, name in enumerate(surfaces):
        rs = [r for r in ok if r["row"]["surface"] == name]
        rmse = series(rs, lambda r: r["metrics"]["surface"]["rmse_mm"],
                      lambda r: r["row"]["method"] + vary_tag(r))
        normal = series([r for r in rs if r["row"]["method"] == rs[0]["row"]["method"]],
                        lambda r: r["metrics"]["contacts"]["normal_error_deg"]["median"],
                        vary_tag)
        for ax, data, ylabel in ((axes[0][j], rmse, "surface RMSE [mm]"),
                                 (axes[1][j], normal, "normal error, median [deg]")):
            for label, (x, vals) in data.items():
                mean = np.array([v.mean() for v in vals])
                lo = mean - np.array([v.min() for v in vals])
                hi = np.array([v.max() for v in vals]) - mean
                ax.errorbar(x, mean, yerr=[lo, hi], marker="o", capsize=3,
                            label=(label.lstrip(", ") or "all methods"))
            xs = sorted({int(v) for x, _ in data.values() for v in x})
            if xs:
                ax.set_xticks(xs)
                ax.set_xlim(xs[0] - 1, xs[-1] + 1)
            ax.set_xlabel("probes (grid lines x points, or adaptive budget)")
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if data:
                ax.legend(fontsize=7)
            else:
                ax.text(0.5, 0.5, "no finite values\n(no truth for this surface?)",
                        ha="center", va="center", transform=ax.transAxes, fontsize=9)
        axes[0][j].set_title(name, fontsize=10)
        n_seeds = len({r["row"]["seed"] for r in rs})
        axes[1][j].set_title(f"{name}: normals, {n_seeds} seed{'s' if n_seeds != 1 else ''} "
                             "(mean; bars: range)", fontsize=9)
    n_failed = sum(1 for r in records if r.get("status") != "ok")
    fig.suptitle("Sweep: error against probe count per method and surface"
                 + (f" ({n_failed} failed cases not shown)" if n_failed else ""), fontsize=11)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out / "summary_errors.png", buf.getvalue())
    return ["summary_errors.png"]
