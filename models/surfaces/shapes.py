"""Procedural test objects as triangle meshes in the arm's base frame W (metres, table top z = 0).

Ordinary objects a user would put in front of the arm, built from closed-form shapes so their
true top surface is known: a bowl (concave top), a saddle, a can standing upright with a raised
rim and a pull tab, a mushroom whose cap overhangs its stem, an open wavy sheet (not a closed
solid). Each function returns ``(vertices (N, 3) [m], triangles (M, 3))`` already placed in W:
give them to :class:`palpate.models.surfaces.MeshSurface` (or write them with
:func:`palpate.models.surfaces.mesh_files.write_mesh`) at ``xyz = (0, 0, 0)``.

Every relief here changes over more than the pad's 24 mm, except the can's rim (3 mm wide)
and tab, which are there to be smaller than the pad.
"""

from __future__ import annotations

import numpy as np


def heightfield_mesh(z_fn, x0: float, y0: float, x1: float, y1: float, cell: float, *,
                     bottom: float | None = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The height field z = z_fn(X, Y) [m] over the rectangle (x0, y0)-(x1, y1) of W, sampled
    every ``cell`` metres (two triangles per cell, counter-clockwise from above). With
    ``bottom`` a number, four vertical sides and a flat bottom at z = bottom close it into a
    watertight, outward-oriented solid; ``bottom=None`` leaves the open sheet."""
    nx = max(1, int(round((x1 - x0) / cell)))
    ny = max(1, int(round((y1 - y0) / cell)))
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = np.asarray(z_fn(X, Y), float)
    top = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    vid = np.arange(top.shape[0]).reshape(nx + 1, ny + 1)
    a, b = vid[:-1, :-1].ravel(), vid[1:, :-1].ravel()
    c, d = vid[1:, 1:].ravel(), vid[:-1, 1:].ravel()
    tris = [np.column_stack([a, b, c]), np.column_stack([a, c, d])]
    if bottom is None:
        return top, np.concatenate(tris)
    # The boundary loop counter-clockwise seen from above, its copy at the bottom.
    ring = np.concatenate([vid[:, 0], vid[-1, 1:], vid[-2::-1, -1], vid[0, -2:0:-1]])
    base = top[ring].copy()
    base[:, 2] = bottom
    n = top.shape[0]
    low = n + np.arange(len(ring))
    nxt = np.roll(np.arange(len(ring)), -1)
    tris.append(np.column_stack([ring, low, low[nxt]]))
    tris.append(np.column_stack([ring, low[nxt], ring[nxt]]))
    centre = n + len(ring)
    tris.append(np.column_stack([np.full(len(ring), centre), low[nxt], low]))
    vertices = np.vstack([top, base, [[0.5 * (x0 + x1), 0.5 * (y0 + y1), bottom]]])
    return vertices, np.concatenate(tris).astype(np.int64)


def bowl(centre=(0.15, 0.0), *, half=0.05, rim_z=0.035, depth=0.010, cell=0.002):
    """A block whose top is a paraboloid bowl: z = rim_z - depth (1 - r^2 / half^2), r from
    ``centre`` (x, y) [m], over a square of half side ``half`` (the corners rise above the rim
    height). Concave: its convex hull is a flat roof at the corners' height."""
    cx, cy = centre

    def z(X, Y):
        return rim_z - depth * (1.0 - ((X - cx) ** 2 + (Y - cy) ** 2) / half ** 2)

    return heightfield_mesh(z, cx - half, cy - half, cx + half, cy + half, cell)


def bowl_height(x, y, centre=(0.15, 0.0), *, half=0.05, rim_z=0.035, depth=0.010):
    """The bowl's true top z(x, y) [m] (see :func:`bowl`)."""
    cx, cy = centre
    return rim_z - depth * (1.0 - ((x - cx) ** 2 + (y - cy) ** 2) / half ** 2)


def saddle(centre=(0.15, 0.0), *, half=0.045, z0=0.035, radius=0.12, cell=0.002):
    """A block whose top is the saddle z = z0 + ((x - cx)^2 - (y - cy)^2) / (2 radius)."""
    cx, cy = centre

    def z(X, Y):
        return z0 + ((X - cx) ** 2 - (Y - cy) ** 2) / (2.0 * radius)

    return heightfield_mesh(z, cx - half, cy - half, cx + half, cy + half, cell)


def can(centre=(0.14, 0.0), *, radius=0.04, height=0.06, rim_width=0.003, recess=0.003,
        tab=(0.022, 0.012, 0.0015), cell=0.001):
    """A can standing upright: a cylinder of ``radius`` whose top is a lid ``recess`` below a
    raised rim ``rim_width`` wide at z = ``height``, with a pull tab (length along x, width,
    thickness) lying on the lid from its centre toward +x. Outside the can the field sits on a
    0.5 mm plinth (the sides are vertical to within one ``cell``)."""
    cx, cy = centre
    tl, tw, tt = tab

    def z(X, Y):
        r = np.hypot(X - cx, Y - cy)
        lid = height - recess
        Z = np.where(r <= radius, np.where(r >= radius - rim_width, height, lid), 0.0005)
        on_tab = (X - cx >= -0.002) & (X - cx <= tl - 0.002) & (np.abs(Y - cy) <= tw / 2)
        return np.where(on_tab & (r < radius - rim_width), lid + tt, Z)

    h = radius + 2 * cell
    return heightfield_mesh(z, cx - h, cy - h, cx + h, cy + h, cell)


def mushroom(centre=(0.15, 0.0), *, cap_half=0.045, cap_z=0.030, cap_thickness=0.006,
             dome=0.006, stem_half=0.015, cell=0.002):
    """A cap that overhangs its stem: a square stem (half side ``stem_half``) from the table
    to ``cap_z``, and on it a cap of half side ``cap_half`` and ``cap_thickness`` whose top
    is the dome z = cap_z + cap_thickness + dome (1 - (u^2 + v^2) / (2 cap_half^2)). Two
    closed solids in one mesh (as a scan of a real object might come)."""
    cx, cy = centre
    top = cap_z + cap_thickness

    def z(X, Y):
        return top + dome * (1.0 - ((X - cx) ** 2 + (Y - cy) ** 2) / (2.0 * cap_half ** 2))

    Vc, Tc = heightfield_mesh(z, cx - cap_half, cy - cap_half, cx + cap_half, cy + cap_half,
                              cell, bottom=cap_z)
    Vs, Ts = heightfield_mesh(lambda X, Y: np.full_like(X, cap_z), cx - stem_half,
                              cy - stem_half, cx + stem_half, cy + stem_half, stem_half,
                              bottom=0.0)
    return np.vstack([Vc, Vs]), np.vstack([Tc, Ts + len(Vc)])


def open_sheet(centre=(0.15, 0.0), *, half=0.05, z0=0.03, amplitude=0.004, wavelength=0.1,
               cell=0.002):
    """An open (non-closed) wavy sheet z = z0 + amplitude cos(2 pi (x - cx) / wavelength)
    cos(2 pi (y - cy) / wavelength): a surface with no sides and no bottom."""
    cx, cy = centre
    k = 2.0 * np.pi / wavelength

    def z(X, Y):
        return z0 + amplitude * np.cos(k * (X - cx)) * np.cos(k * (Y - cy))

    return heightfield_mesh(z, cx - half, cy - half, cx + half, cy + half, cell, bottom=None)




def slot(centre=(0.145, 0.0), *, half_length=0.05, half_width=0.0155, rim_z=0.055,
         floor_z=0.015, outer_half=0.045, cell=0.001):
    """A block with a slot along x: floor at ``floor_z``, walls up to ``rim_z``, ``2 half_width``
    wide in y. The pad (24 mm) fits in it; the gripper's fingers (32 mm across, 24 mm above the
    pad face) do not: probing the floor, they land on the rim first (a blocked probe)."""
    cx, cy = centre

    def z(X, Y):
        inside = (np.abs(Y - cy) < half_width) & (np.abs(X - cx) < half_length)
        return np.where(inside, floor_z, rim_z)

    return heightfield_mesh(z, cx - half_length - 0.01, cy - outer_half,
                            cx + half_length + 0.01, cy + outer_half, cell)


SHAPES = {"bowl": bowl, "saddle": saddle, "can": can, "mushroom": mushroom,
          "open_sheet": open_sheet, "slot": slot}
"""Name -> builder of every procedural object."""

__all__ = ["SHAPES", "bowl", "bowl_height", "can", "heightfield_mesh", "mushroom", "open_sheet",
           "saddle", "slot"]
