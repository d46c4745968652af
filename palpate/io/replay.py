"""A self-contained Meshcat replay of a survey (``DIR/replay.html``).

The survey diagram draws the station in a :class:`pydrake.geometry.Meshcat` while it runs and
records the animation; this module adds the survey's results on top (frame W, metres):

- ``/survey/contacts``: a sphere at each contact p_W (red);
- ``/survey/normals``: the recorded outward normals n_W as line segments (blue);
- ``/survey/control_points``: the patches' edge and middle control points (green);
- ``/survey/patches``: the estimated surface as a triangle mesh (translucent orange), or, with
  per-vertex colours (in simulation: the height error on the report's colour scale), a glTF
  mesh with vertex colours (:func:`add_colored_mesh`);

then :meth:`Meshcat.StaticHtml` writes one HTML file holding the scene and the animation, which
any browser opens offline.  Meshcat serves on localhost only (:func:`make_meshcat`).
"""

from __future__ import annotations

import base64
import json
import logging
import socket
import tempfile
from pathlib import Path

import numpy as np
from pydrake.geometry import Mesh, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform

from palpate.fileio import atomic_write_text

CONTACT_RGBA = Rgba(0.85, 0.15, 0.1, 1.0)
#: Contact colour per quality class (systems/contact_quality.py), as fig 5.8 draws them.
QUALITY_RGBA = {"ok": Rgba(0.84, 0.15, 0.16, 1.0), "edge": Rgba(1.0, 0.5, 0.05, 1.0),
                "bridged": Rgba(0.58, 0.40, 0.74, 1.0), "tainted": Rgba(0.1, 0.1, 0.1, 1.0)}
NORMAL_RGBA = Rgba(0.1, 0.3, 0.9, 1.0)
CONTROL_RGBA = Rgba(0.1, 0.7, 0.2, 1.0)
PATCH_RGBA = Rgba(0.95, 0.6, 0.2, 0.75)


def free_localhost_port() -> int:
    """A TCP port free on localhost now (the kernel's pick)."""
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
                        normal_length_m: float = 0.015, contact_radius_m: float = 0.0015,
                        mesh_rgb: np.ndarray | None = None, quality=None) -> None:
    """Draw contacts, normals, control points and the estimated surface mesh (all W, metres);
    ``mesh_rgb`` (V, 3) sRGB in [0, 1]: colour the mesh per vertex instead of orange;
    ``quality`` (one class per contact): each contact under ``/survey/contacts/<class>/`` in
    its class's colour (:data:`QUALITY_RGBA`), so the replay's tree shows or hides a class."""
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    meshcat.Delete("/survey")
    for k, p in enumerate(p_W):
        cls = None if quality is None else str(np.asarray(quality).reshape(-1)[k])
        path = f"/survey/contacts/{k}" if cls is None else f"/survey/contacts/{cls}/{k}"
        meshcat.SetObject(path, Sphere(contact_radius_m),
                          CONTACT_RGBA if cls is None else QUALITY_RGBA.get(cls, CONTACT_RGBA))
        meshcat.SetTransform(path, RigidTransform(p))
    if len(p_W):
        meshcat.SetLineSegments("/survey/normals", p_W.T, (p_W + normal_length_m * n_W).T,
                                3.0, NORMAL_RGBA)
    if control_points is not None and len(control_points):
        for k, c in enumerate(np.asarray(control_points, float).reshape(-1, 3)):
            path = f"/survey/control_points/{k}"
            meshcat.SetObject(path, Sphere(0.6 * contact_radius_m), CONTROL_RGBA)
            meshcat.SetTransform(path, RigidTransform(c))
    if mesh is not None and mesh_rgb is not None:
        add_colored_mesh(meshcat, "/survey/patches", *mesh, mesh_rgb)
    elif mesh is not None:
        vertices, triangles = mesh
        meshcat.SetTriangleMesh("/survey/patches", np.asarray(vertices, float).T,
                                np.asarray(triangles, np.int32).T, PATCH_RGBA)


def gltf_text(vertices: np.ndarray, triangles: np.ndarray, rgb: np.ndarray) -> str:
    """A self-contained glTF 2.0 document (JSON, buffer embedded as base64) of a triangle mesh
    with per-vertex colours: vertices (V, 3) in W [m] (z up), triangles (T, 3), rgb (V, 3) sRGB
    in [0, 1]. glTF is y-up, so positions are stored as (x, z, -y): a z-up reader (Drake,
    Meshcat) gets W back. Colours are stored linear (glTF's COLOR_0), i.e. sRGB decoded, so a
    viewer shows the sRGB colours given; both sides are drawn (double-sided material)."""
    v = np.asarray(vertices, float).reshape(-1, 3)
    pos = np.ascontiguousarray(np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1), np.float32)
    c = np.clip(np.asarray(rgb, float).reshape(-1, 3), 0.0, 1.0)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)
    idx = np.ascontiguousarray(np.asarray(triangles, np.uint32).reshape(-1))
    if len(lin) != len(pos):
        raise ValueError(f"gltf: {len(lin)} colours for {len(pos)} vertices")
    parts = [pos.tobytes(), np.ascontiguousarray(lin).tobytes(), idx.tobytes()]
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in parts])]).astype(int)
    data = b"".join(parts)
    doc = {
        "asset": {"version": "2.0", "generator": "palpate"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1},
                                    "indices": 2, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                                "metallicFactor": 0.0,
                                                "roughnessFactor": 1.0},
                       "doubleSided": True}],
        "buffers": [{"byteLength": len(data), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(data).decode("ascii")}],
        "bufferViews": [{"buffer": 0, "byteOffset": int(offsets[k]),
                         "byteLength": int(offsets[k + 1] - offsets[k]),
                         "target": 34963 if k == 2 else 34962} for k in range(3)],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(lin), "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": int(idx.size), "type": "SCALAR"}],
    }
    return json.dumps(doc)


def add_colored_mesh(meshcat: Meshcat, path: str, vertices, triangles, rgb) -> None:
    """Draw a triangle mesh (W, metres) with per-vertex sRGB colours at ``path`` (Meshcat's own
    triangle meshes take one colour, so this goes through a glTF file; the scene, hence the
    replay, embeds its contents)."""

    with tempfile.TemporaryDirectory(prefix="palpate-gltf-") as tmp:
        file = Path(tmp) / "surface.gltf"
        file.write_text(gltf_text(vertices, triangles, rgb), encoding="ascii")
        meshcat.SetObject(path, Mesh(str(file)), Rgba(1.0, 1.0, 1.0, 1.0))


TRUTH_SURFACE_PATH = "/drake/visualizer/surface_visual"
"""Where the simulated station's truth surface is drawn (``diagrams/station.py``)."""


def show_through(meshcat: Meshcat, path: str, opacity: float = 0.35) -> None:
    """Draw the object at ``path`` translucent (e.g. the truth surface, so the estimate's
    error colours under it show)."""
    meshcat.SetProperty(path, "modulated_opacity", float(opacity))


def control_points_of(nets: np.ndarray) -> np.ndarray:
    """The non-contact control points of 3x3 control nets (P, 3, 3, 3), duplicates merged."""
    nets = np.asarray(nets, float)
    if nets.size == 0:
        return np.zeros((0, 3))
    pts = np.concatenate([nets[:, 1, :, :].reshape(-1, 3), nets[:, [0, 2], 1, :].reshape(-1, 3)])
    return np.unique(np.round(pts, 9), axis=0)


CAMERA_FOV_DEG = 75.0
"""Vertical field of view of Meshcat's default perspective camera (three.js) [deg]."""
CAMERA_DIRECTION = (0.6, -0.5, 0.62)
"""From the target towards the camera (W): in front of the region (away from the arm's base),
to its right (-y) and above (about 40 deg): the arm reaches towards the camera from behind the
region, so the module over a probe stands above the region in the picture, not in front of it."""
VIEW_MARGIN = 1.25
"""The framed sphere's radius over the view's half-width: a little room around the region."""
PAD_TRAVEL_IN_VIEW_M = 0.04
"""Height above the region kept in view [m]: the pad's approach to the surface."""


def frame_region(meshcat: Meshcat, region, z: float = 0.03, distance_m: float | None = None,
                 aspect: float = 4.0 / 3.0) -> None:
    """Point the default camera at the probed region (x0, y0, x1, y1) in W at height ``z`` [m],
    from the front right and above (``CAMERA_DIRECTION``): the region's centre in the middle of
    the picture, the sphere around its corners and the pad's approach above it
    (``PAD_TRAVEL_IN_VIEW_M``) filling the view with a margin (``VIEW_MARGIN``;
    ``CAMERA_FOV_DEG`` vertical, ``aspect`` width/height). ``distance_m`` overrides it."""
    target, distance = region_view(region, z, aspect=aspect)
    if distance_m is not None:
        distance = float(distance_m)
    direction = np.asarray(CAMERA_DIRECTION, float)
    meshcat.SetCameraPose(target + distance * direction / np.linalg.norm(direction), target)


def region_view(region, z: float, aspect: float = 4.0 / 3.0) -> tuple[np.ndarray, float]:
    """(target (3,) in W [m], distance [m]) of :func:`frame_region`'s default camera: the
    region's centre at ``z``, and the distance at which the sphere about it through the
    region's corners and the point ``PAD_TRAVEL_IN_VIEW_M`` above it fits the narrower field
    of view with ``VIEW_MARGIN``."""
    x0, y0, x1, y1 = (float(v) for v in region)
    c = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), z])
    pts = np.array([[x0, y0, z], [x1, y0, z], [x0, y1, z], [x1, y1, z],
                    c + [0, 0, PAD_TRAVEL_IN_VIEW_M]], float)
    radius = float(np.max(np.linalg.norm(pts - c, axis=1)))
    half_v = np.radians(CAMERA_FOV_DEG) / 2
    half = min(half_v, np.arctan(np.tan(half_v) * aspect))
    return c, max(VIEW_MARGIN * radius / np.sin(half), 0.05)


def write_replay(meshcat: Meshcat, path) -> Path:
    """Write the scene and its recorded animation as one self-contained HTML file."""
    path = Path(path)
    atomic_write_text(path, meshcat.StaticHtml())
    return path
