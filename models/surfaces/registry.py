"""The registry of truth surfaces by name: :data:`SURFACES`, :func:`get_surface`, the table.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Callable

import numpy as np

from palpate.errors import input_error
from palpate.models.surfaces.analytic import (ConcaveDip, ConvexPeak, CornerBump, CornerStep,
                                              CurvedRamp, Cylinder, Flat, ManyBumps, Peanut,
                                              Ripple, SphereCap, Step, TiltedPlane,
                                              VGroove, Waves)
from palpate.models.surfaces.base import Surface
from palpate.models.surfaces.mesh import MeshSurface, mesh_surface
from palpate.models.surfaces.ycb import YCB_PRESETS, _ycb_factory


@dataclass(frozen=True)
class SurfaceEntry:
    """A registry entry: a factory taking keyword placement overrides, and a one-line summary."""

    factory: Callable[..., Surface]
    summary: str


SURFACES: dict[str, SurfaceEntry] = {
    cls.name: SurfaceEntry(cls, (cls.__doc__ or "").strip().splitlines()[0])
    for cls in (ConvexPeak, ConcaveDip, Waves, ManyBumps, CurvedRamp, Cylinder, SphereCap,
                Peanut, TiltedPlane, Flat, CornerBump, CornerStep, VGroove, Step, Ripple)
}

#: Registry names of the closed-form surfaces.
ANALYTIC_SURFACES = tuple(SURFACES)
#: The analytic analogues of the thesis's synthetic surfaces 1-5, in order.
THESIS_SURFACES = ("convex_peak", "concave_dip", "waves", "many_bumps", "curved_ramp")


def _accepted_keys(factory) -> list[str]:
    keys = []
    for klass in (factory.__mro__ if inspect.isclass(factory) else ()):
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.kind is p.KEYWORD_ONLY and p.name not in keys:
                keys.append(p.name)
    if not inspect.isclass(factory):
        keys = [p.name for p in inspect.signature(factory).parameters.values()
                if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return keys


def accepted_keys(name: str) -> list[str]:
    """The keywords :func:`get_surface` accepts for ``name`` (placement and shape)."""
    entry = SURFACES.get(name)
    if entry is None:
        raise input_error(f"unknown surface {name!r}", where="surface name",
                          fix="choose one of: " + ", ".join(sorted(SURFACES)))
    return _accepted_keys(entry.factory)


def get_surface(name: str, **placement) -> Surface:
    """The surface registered as ``name``, built with the given placement and shape overrides.

    Example: ``get_surface("convex_peak", centre=(0.16, 0.01), base=0.03, scale=0.5)``.
    Raises :class:`palpate.errors.InputError` for an unknown name (listing the valid ones) or an
    unknown or bad keyword (naming it and listing the accepted ones).
    """
    entry = SURFACES.get(name)
    if entry is None:
        raise input_error(f"unknown surface {name!r}", where="surface name",
                          fix="choose one of: " + ", ".join(sorted(SURFACES)))
    accepted = _accepted_keys(entry.factory)
    unknown = [k for k in placement if k not in accepted]
    if unknown:
        raise input_error(f"unknown key {unknown[0]!r}", where=f"surface {name!r}",
                          fix="use only: " + ", ".join(accepted))
    missing = [p.name for p in inspect.signature(entry.factory).parameters.values()
               if p.kind is p.KEYWORD_ONLY and p.default is p.empty and p.name not in placement]
    if missing:
        raise input_error(f"missing key {missing[0]!r}", where=f"surface {name!r}",
                          fix=f"give {missing[0]} (for a mesh: the path of its .obj file)")
    return entry.factory(**placement)





for _key, _preset in YCB_PRESETS.items():
    SURFACES[_key] = SurfaceEntry(_ycb_factory(_key), _preset.summary)
SURFACES["mesh"] = SurfaceEntry(
    mesh_surface, "Any OBJ file laid on the table: get_surface('mesh', path=..., rpy_deg=..., "
                  "scale=..., centre=...)")

#: Registry names of the bundled scanned objects.
YCB_SURFACES = tuple(YCB_PRESETS)



def summary_table() -> list[dict]:
    """One row per registered surface at its defaults (not ``mesh``, which needs a path):
    region, lowest and highest height, steepest face slope and steepest pad-sized slope."""
    rows = []
    for name in SURFACES:
        if name == "mesh":
            continue
        surface = get_surface(name)
        lo, hi = surface.height_range(81)
        X, Y = surface.grid(81, 81)
        if isinstance(surface, MeshSurface):
            pad = surface.pad_normal(X, Y)
            pad_slope = float(np.degrees(np.arccos(np.min(pad[..., 2]))))
        else:
            pad_slope = surface.max_slope_deg(81)
        rows.append({"name": name, "region": surface.region, "size": surface.size,
                     "z_min": lo, "z_max": hi, "max_slope_deg": surface.max_slope_deg(81),
                     "pad_slope_deg": pad_slope})
    return rows


def _main() -> None:
    print("| name | region x0, y0 .. x1, y1 [mm] | size [mm] | z min .. max [mm] "
          "| steepest face [deg] | steepest, 6 mm pad fit [deg] |")
    print("|---|---|---|---|---|---|")
    for r in summary_table():
        x0, y0, x1, y1 = (1e3 * v for v in r["region"])
        sx, sy = (1e3 * v for v in r["size"])
        print(f"| {r['name']} | {x0:.0f}, {y0:.0f} .. {x1:.0f}, {y1:.0f} | {sx:.0f} x {sy:.0f} "
              f"| {1e3 * r['z_min']:.1f} .. {1e3 * r['z_max']:.1f} | {r['max_slope_deg']:.1f} "
              f"| {r['pad_slope_deg']:.1f} |")

