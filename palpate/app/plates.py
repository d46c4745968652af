"""Printable test plates of the thesis's textures (thesis 5.3, figure 5.120) as binary STL.

Each plate is a flat base (``PlateSpec``: length along the slide x, width along the lines y,
base thickness) carrying one texture of palpate.systems.texture.TEXTURES (3D texture A; gratings
B, C, D with decreasing line spacing), its top the height field
``base + texture_height(texture, x, y)`` (palpate.systems.texture.texture_height: the same
parameters the simulated excitation uses, one source of truth). The mesh is closed (top height
field, four walls, a bottom fan) and outward-oriented. STL coordinates are in millimetres (what
slicers assume); the plate's corner is at the origin, the texture's lines run along y.

Print it flat, texture up; slide the pad across the lines (along x), e.g. with
``palpate texture record``. Slow the print for the 0.3 mm ridges (layer height <= 0.1 mm).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from palpate.fileio import atomic_write_bytes, atomic_write_text
from palpate.models.surfaces import get_surface
from palpate.systems.texture import TEXTURES, get_texture, texture_height


@dataclasses.dataclass(frozen=True)
class PlateSpec:
    """Plate size [m]: ``length_m`` along the slide (x, across the lines), ``width_m`` along the
    lines (y), ``base_m`` thickness under the texture; ``resolution_m`` the height field's grid
    step along x for gratings, ``resolution_3d_m`` both ways for 3D textures (a coarser grid
    keeps texture A's file near 10 MB; a printer's nozzle is 0.4 mm anyway)."""

    length_m: float = 0.060
    width_m: float = 0.040
    base_m: float = 0.003
    resolution_m: float = 0.1e-3
    resolution_3d_m: float = 0.15e-3


def height_field(texture, spec: PlateSpec = PlateSpec()):
    """(x (nx,), y (ny,), z (nx, ny)) [m] of the plate's top surface."""
    res = spec.resolution_m if texture.kind == "grating" else spec.resolution_3d_m
    x = np.linspace(0.0, spec.length_m, int(round(spec.length_m / res)) + 1)
    if texture.kind == "grating":                       # the lines are straight along y
        y = np.array([0.0, spec.width_m])
        z = np.repeat(texture_height(texture, x, 0.0)[:, None], 2, axis=1)
    else:
        y = np.linspace(0.0, spec.width_m, int(round(spec.width_m / res)) + 1)
        X, Y = np.meshgrid(x, y, indexing="ij")
        z = texture_height(texture, X, Y)
    return x, y, spec.base_m + z


def surface_field(texture, surface, spec: PlateSpec = PlateSpec(), *, y_step_m: float = 1e-3):
    """(x (nx,), y (ny,), z (nx, ny)) [m] of a named truth surface (palpate.models.surfaces,
    over its region in W, heights above the table z = 0) with ``texture`` printed on it, as the
    thesis printed its surface 5: the texture coordinate is the arc length of the profile at the
    region's middle y from the region's x0 (as palpate.systems.texture.TextureField), the texture
    height added vertically. Gratings use ``y_step_m`` across the lines (the surface's own
    variation), 3D textures ``spec.resolution_3d_m``; coordinates shifted so the region's corner
    is the origin."""
    x0, y0, x1, y1 = surface.region
    grating = texture.kind == "grating"
    res = spec.resolution_m if grating else spec.resolution_3d_m
    x = np.linspace(x0, x1, int(round((x1 - x0) / res)) + 1)
    y = np.linspace(y0, y1, int(round((y1 - y0) / (y_step_m if grating else res))) + 1)
    zx, _ = surface.gradient(x, np.full_like(x, 0.5 * (y0 + y1)))
    ds = np.sqrt(1.0 + np.asarray(zx, float) ** 2)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(x))])
    S, Y = np.meshgrid(s, y - y0, indexing="ij")
    X, YW = np.meshgrid(x, y, indexing="ij")
    z = np.asarray(surface.height(X.ravel(), YW.ravel()), float).reshape(X.shape)
    z = z + (np.repeat(texture_height(texture, s, 0.0)[:, None], y.size, axis=1) if grating
             else texture_height(texture, S, Y))
    return x - x0, y - y0, z


def plate_mesh(x, y, z):
    """Closed triangle mesh (vertices (V, 3), triangles (T, 3), counter-clockwise seen from
    outside) of the solid between z = 0 and the height field z (nx, ny) over the grid x, y."""
    nx, ny = z.shape
    X, Y = np.meshgrid(x, y, indexing="ij")
    top = np.column_stack([X.ravel(), Y.ravel(), z.ravel()])
    tid = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = tid[:-1, :-1], tid[1:, :-1], tid[1:, 1:], tid[:-1, 1:]
    tris = [np.column_stack([a.ravel(), b.ravel(), c.ravel()]),
            np.column_stack([a.ravel(), c.ravel(), d.ravel()])]
    # Boundary of the top grid, counter-clockwise seen from above.
    ring = np.concatenate([tid[:, 0], tid[-1, 1:], tid[-2::-1, -1], tid[0, -2:0:-1]])
    m = ring.size
    bottom = top[ring].copy()
    bottom[:, 2] = 0.0
    b0 = nx * ny
    centre = b0 + m
    verts = np.vstack([top, bottom, [[0.5 * (x[0] + x[-1]), 0.5 * (y[0] + y[-1]), 0.0]]])
    i = np.arange(m)
    j = (i + 1) % m
    # Walls: quad (top i, top j, bottom j, bottom i) facing outward.
    tris.append(np.column_stack([ring[i], b0 + i, b0 + j]))
    tris.append(np.column_stack([ring[i], b0 + j, ring[j]]))
    # Bottom: a fan facing down (clockwise seen from above).
    tris.append(np.column_stack([np.full(m, centre), b0 + j, b0 + i]))
    return verts, np.vstack(tris).astype(np.int64)


def stl_bytes(verts, tris, *, scale: float = 1e3, name: str = "palpate plate") -> bytes:
    """Binary STL of the mesh, coordinates times ``scale`` (metres -> millimetres)."""
    v = np.asarray(verts, float) * scale
    t = np.asarray(tris, np.int64)
    p0, p1, p2 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = n, np.stack([p0, p1, p2], axis=1)
    header = name.encode("ascii", "replace")[:80].ljust(80, b" ")
    return header + np.uint32(len(t)).tobytes() + rec.tobytes()


def read_stl(data: bytes):
    """(triangles (T, 3, 3) [file units], normals (T, 3)) of a binary STL."""
    count = int(np.frombuffer(data[80:84], "<u4")[0])
    rec = np.frombuffer(data[84:84 + 50 * count],
                        dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    return rec["v"].astype(float), rec["n"].astype(float)


def write_plates(out, *, names: Sequence[str] = ("A", "B", "C", "D"),
                 spec: PlateSpec = PlateSpec(), surface: str | None = None) -> list[Path]:
    """``out/plate_<T>.stl`` for each texture and ``out/plates.json`` (the parameters of every
    texture and plate, for the print log). ``surface``: print the textures on that named truth
    surface instead of a flat plate (``<surface>_<T>.stl``; thesis: the curved ramp). Each
    file is written atomically."""

    surf = None if surface is None else get_surface(surface)
    textures = [get_texture(name) for name in names]        # every name checked first
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files, meta = [], {"units": "STL in millimetres; parameters below in metres",
                       "plate": dataclasses.asdict(spec), "textures": {},
                       "surface": None if surf is None else surf.parameters()}
    for tex in textures:
        field = height_field(tex, spec) if surf is None else surface_field(tex, surf, spec)
        verts, tris = plate_mesh(*field)
        path = out / f"{'plate' if surf is None else surf.name}_{tex.name}.stl"
        atomic_write_bytes(path, stl_bytes(verts, tris, name=f"palpate texture {tex.name}"))
        files.append(path)
        meta["textures"][tex.name] = {**dataclasses.asdict(TEXTURES[tex.name]),
                                      "triangles": int(len(tris)), "file": path.name}
    atomic_write_text(out / "plates.json", json.dumps(meta, indent=2) + "\n")
    return files


__all__ = ["PlateSpec", "height_field", "plate_mesh", "read_stl", "stl_bytes", "surface_field",
           "write_plates"]
