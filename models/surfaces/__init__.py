"""Ground-truth surfaces to probe: analytic height fields and scanned meshes, all in W.

Every surface is the top of a solid resting on the table: a height field z(x, y) over a
rectangular probed region ``(x0, y0, x1, y1)`` of the arm's base frame W (x forward, z up, metres,
the table top at z = 0). It gives

- :meth:`Surface.height` z(x, y) [m], vectorised over arrays of any shape;
- :meth:`Surface.gradient` (dz/dx, dz/dy) [m/m];
- :meth:`Surface.normal` the outward unit normal n_W = (-z_x, -z_y, 1) / |(-z_x, -z_y, 1)|,
  the quantity the tactile module measures (thesis 3.3.4) and the estimator consumes (thesis 4.1);
- :meth:`Surface.mesh` a closed, outward-oriented triangle mesh of the solid: the top surface over
  the region, four vertical sides and a bottom at the table, for Drake rigid-hydroelastic contact
  (a non-convex rigid Mesh against the compliant pad, see ../shared/README.md);
- :meth:`Surface.write_obj` that mesh as an OBJ file in metres, frame W.

The analytic surfaces are analogues of the thesis's synthetic surfaces 1-5 (thesis 5.1: convex
peak, concave dip, waves, many bumps, a curved ramp), a lying cylinder (a bottle), a sphere cap,
two blended spheres (the peanut massage ball, thesis 5.2.2), a tilted plane and a flat block,
sized for the OpenMANIPULATOR-X workspace. :class:`MeshSurface` lays a scanned mesh (the YCB
objects in ``data/ycb/`` or any OBJ file) on the table and ray-casts its top surface.

Look a surface up by name with :func:`get_surface` (``SURFACES`` lists them); every analytic one
takes the placement keywords ``centre=(x, y)``, ``size=(sx, sy)``, ``base``, ``scale`` and
``bottom`` (see :class:`AnalyticSurface`).
"""

from palpate.models.surfaces.analytic import (AnalyticSurface, ConcaveDip, ConvexPeak,
                                              CornerBump, CornerStep,
                                              CurvedRamp, Cylinder, Flat, ManyBumps,
                                              MANY_BUMPS, Peanut, Ripple, SphereCap, Step,
                                              TiltedPlane, VGroove, Waves)
from palpate.models.surfaces.base import (DEFAULT_BASE, DEFAULT_CENTRE, DEFAULT_SIZE,
                                          MIN_THICKNESS, PAD_FIT_RADIUS, Region, Surface,
                                          normal_from_gradient, write_obj)
from palpate.models.surfaces.height_field import VerticalRayCaster
from palpate.models.surfaces.mesh import MeshSurface, mesh_surface, rotation_rpy
from palpate.models.surfaces.mesh_files import MESH_SUFFIXES, read_mesh, read_obj, write_mesh
from palpate.models.surfaces.registry import (ANALYTIC_SURFACES, SURFACES, THESIS_SURFACES,
                                              YCB_SURFACES, SurfaceEntry, accepted_keys,
                                              get_surface, summary_table)
from palpate.models.surfaces.ycb import YCB_CENTRE, YCB_PRESETS, YcbPreset, ycb_dir

__all__ = [
    "MESH_SUFFIXES", "read_mesh", "write_mesh",
    "DEFAULT_BASE", "DEFAULT_CENTRE", "DEFAULT_SIZE", "MIN_THICKNESS", "MANY_BUMPS",
    "Surface", "AnalyticSurface", "ConvexPeak", "ConcaveDip", "Waves", "ManyBumps",
    "CurvedRamp", "Cylinder", "SphereCap", "Peanut", "TiltedPlane", "Flat", "CornerBump",
    "CornerStep", "VGroove", "Step", "Ripple", "MeshSurface",
    "VerticalRayCaster", "SURFACES", "ANALYTIC_SURFACES", "THESIS_SURFACES", "YCB_SURFACES",
    "YCB_PRESETS", "YCB_CENTRE", "SurfaceEntry", "YcbPreset", "get_surface", "accepted_keys",
    "mesh_surface", "normal_from_gradient", "read_obj", "write_obj", "rotation_rpy", "ycb_dir",
    "summary_table", "Region", "PAD_FIT_RADIUS",
]
