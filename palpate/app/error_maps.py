"""Error and uncertainty maps of an estimate (frame W, seen from above): the height error against
the truth [mm], the normal error [deg] and the GP's 1-sigma height error [mm], on shared colour
scales (``report/error_maps.png``, and the colours of the meshes in the replay and the MCAP)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.axes_grid1 import make_axes_locatable

from palpate.app.estimate import file_quality, mesh_std_support
from palpate.app.report import _plt, _save, angle_between_deg
from palpate.io.contacts import QUALITY_COLUMN, has_column, read_contacts
from palpate.systems.surface_estimator import estimate_from_arrays

# ---- error and uncertainty maps (frame W, seen from above) -------------------------------------
HEIGHT_ERROR_CMAP = "RdBu_r"
"""Height error colours: blue where the estimate lies below the truth, red above, white 0."""
NORMAL_ERROR_CMAP = "viridis"
STD_CMAP = "magma"


def error_fields(estimate, region, *, surface=None, n: int = 61, std=None) -> dict:
    """The maps of an estimate over ``region`` (x0, y0, x1, y1) in W [m] on an n x n grid.

    Returns ``xs``, ``ys`` (n,) [m] and, indexed [i_x, i_y] (NaN where the estimate is not
    defined): ``height_error_m`` (estimate minus truth along z_W) and ``normal_error_deg``
    (angle between the estimate's and the truth's outward normals) when ``surface`` (the truth:
    ``height(x, y)``, ``normal(x, y)``) is given, else None; ``std_m`` (the estimate's posterior
    standard deviation of z_W, for estimates with ``std``, i.e. the GP) else None; ``method``.
    ``std``: the std to map, ``std(X, Y)`` [m] (the survey's one honest std, the same as
    surface.ply's ``std_m`` and metrics.json's; default the estimate's posterior std).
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
    if std is not None or hasattr(estimate, "std"):
        s = np.asarray((std or estimate.std)(X, Y), float).reshape(X.shape)
        out["std_label"] = ("estimate std (GP posterior) [mm]" if std is None
                            else "estimate std (as surface.ply's std_m) [mm]")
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
                           fields.get("std_label", "estimate std (GP posterior) [mm]"))
    return scales


def colors_for(values, scale) -> np.ndarray:
    """sRGB colours (n, 3) in [0, 1] of ``values`` (SI units) on a scale of :func:`map_scales`;
    NaN values are grey."""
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


def write_std_map(*, contacts, out, method: str) -> Path:
    """``out/report/std_map.png``: the estimate's std over the contacts' x-y bounding box in W
    with the probe points (:func:`plot_error_maps` without a truth, as on the real arm; written
    by ``palpate deploy``); for a method without std the figure says so. Returns the path."""
    p, n, lines, idx, _, recorded = read_contacts(contacts, quality=True)
    quality, _ = file_quality(recorded, has_column(contacts, QUALITY_COLUMN))
    estimate = estimate_from_arrays(p, n, lines, idx, method=method,
                                    quality=None if np.all(quality == "ok") else quality)
    region = (*p[:, :2].min(axis=0), *p[:, :2].max(axis=0))
    folder = Path(out) / "report"
    folder.mkdir(parents=True, exist_ok=True)

    def std(X, Y):       # the one std: surface.ply's std_m (the honest std with its support)
        X, Y = np.broadcast_arrays(np.asarray(X, float), np.asarray(Y, float))
        v = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        return mesh_std_support(estimate, v, p, quality, None, n_W=n)[0].reshape(X.shape)

    fields = error_fields(estimate, region, std=std)
    return plot_error_maps(folder, estimate, region, p, fields=fields)
