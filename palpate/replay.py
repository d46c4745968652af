"""A self-contained Meshcat replay of a survey (``DIR/replay.html``).

The survey diagram draws the station in a :class:`pydrake.geometry.Meshcat` while it runs and
records the animation; this module adds the survey's results on top (frame W, metres):

- ``/survey/contacts``: a sphere at each contact p_W (red);
- ``/survey/normals``: the recorded outward normals n_W as line segments (blue);
- ``/survey/control_points``: the patches' edge and middle control points (green);
- ``/survey/patches``: the estimated surface as a triangle mesh (translucent orange);

then :meth:`Meshcat.StaticHtml` writes one HTML file holding the scene and the animation, which
any browser opens offline.  Meshcat serves on localhost only (:func:`make_meshcat`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform

from palpate.fileio import atomic_write_text

CONTACT_RGBA = Rgba(0.85, 0.15, 0.1, 1.0)
NORMAL_RGBA = Rgba(0.1, 0.3, 0.9, 1.0)
CONTROL_RGBA = Rgba(0.1, 0.7, 0.2, 1.0)
PATCH_RGBA = Rgba(0.95, 0.6, 0.2, 0.75)


def free_localhost_port() -> int:
    """A TCP port free on localhost now (the kernel's pick)."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return int(s.getsockname()[1])


def make_meshcat(serve: bool = True) -> Meshcat:
    """A Meshcat bound to localhost (never to other interfaces), without the stats plot.

    ``serve=True``: Drake's default port range (7000-7099) and its INFO line with the URL, for
    a person to open. ``serve=False``: only to record a replay (``write_replay``): on a free
    port the kernel picks, Drake's INFO line silenced (Drake's Meshcat always listens; nothing
    is announced and nobody is told to connect)."""
    if serve:
        return Meshcat(MeshcatParams(host="localhost", show_stats_plot=False))
    import logging

    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost", port=free_localhost_port(),
                                     show_stats_plot=False))
    finally:
        drake_log.setLevel(level)


def add_survey_overlays(meshcat: Meshcat, *, p_W: np.ndarray, n_W: np.ndarray,
                        control_points: np.ndarray | None = None,
                        mesh: tuple[np.ndarray, np.ndarray] | None = None,
                        normal_length_m: float = 0.015, contact_radius_m: float = 0.0015) -> None:
    """Draw contacts, normals, control points and the estimated surface mesh (all W, metres)."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    meshcat.Delete("/survey")
    for k, p in enumerate(p_W):
        path = f"/survey/contacts/{k}"
        meshcat.SetObject(path, Sphere(contact_radius_m), CONTACT_RGBA)
        meshcat.SetTransform(path, RigidTransform(p))
    if len(p_W):
        meshcat.SetLineSegments("/survey/normals", p_W.T, (p_W + normal_length_m * n_W).T,
                                3.0, NORMAL_RGBA)
    if control_points is not None and len(control_points):
        for k, c in enumerate(np.asarray(control_points, float).reshape(-1, 3)):
            path = f"/survey/control_points/{k}"
            meshcat.SetObject(path, Sphere(0.6 * contact_radius_m), CONTROL_RGBA)
            meshcat.SetTransform(path, RigidTransform(c))
    if mesh is not None:
        vertices, triangles = mesh
        meshcat.SetTriangleMesh("/survey/patches", np.asarray(vertices, float).T,
                                np.asarray(triangles, np.int32).T, PATCH_RGBA)


def control_points_of(nets: np.ndarray) -> np.ndarray:
    """The non-contact control points of 3x3 control nets (P, 3, 3, 3), duplicates merged."""
    nets = np.asarray(nets, float)
    if nets.size == 0:
        return np.zeros((0, 3))
    pts = np.concatenate([nets[:, 1, :, :].reshape(-1, 3), nets[:, [0, 2], 1, :].reshape(-1, 3)])
    return np.unique(np.round(pts, 9), axis=0)


def frame_region(meshcat: Meshcat, region, z: float = 0.03, distance_m: float = 0.4) -> None:
    """Point the default camera at the probed region (x0, y0, x1, y1) in W, from the front
    right and above, ``distance_m`` away (0.4 m shows the arm and the contacts)."""
    x0, y0, x1, y1 = region
    target = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), z])
    direction = np.array([0.6, -0.6, 0.53])
    meshcat.SetCameraPose(target + distance_m * direction / np.linalg.norm(direction), target)


def write_replay(meshcat: Meshcat, path) -> Path:
    """Write the scene and its recorded animation as one self-contained HTML file."""
    path = Path(path)
    atomic_write_text(path, meshcat.StaticHtml())
    return path
