"""The one triangle-mesh writer: Wavefront OBJ, PLY (ASCII, with per-vertex float
properties) and binary STL, written atomically.

A base module (it imports only :mod:`palpate.fileio`), so every layer writes meshes through it:
the surface estimates (``surface.obj`` and ``surface.ply`` with ``std_m`` and ``support``), the
truth surfaces (``models/surfaces``), the station's in-memory collision mesh. Vertices are in
W (the arm's ``base_link`` frame) in metres unless a caller says otherwise; triangles are
counter-clockwise seen from outside (right-hand normal = outward normal).
:func:`write_mesh` goes through :func:`palpate.fileio.atomic_write_bytes`, so a crash leaves
either the old file or the whole new one.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from palpate.fileio import atomic_write_bytes


def _check(vertices, triangles):
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise ValueError("mesh: a vertex is not finite (NaN or inf); evaluate the surface only "
                         "where it is defined")
    if len(t) and (t.min() < 0 or t.max() >= len(v)):
        raise ValueError(f"mesh: a triangle refers to vertex {int(t.max())} of {len(v)}")
    return v, t


def obj_text(vertices, triangles, *, comment: str = "", digits: int = 9,
             decimals: int | None = None) -> str:
    """Wavefront OBJ text (1-based indices) with ``digits`` significant digits (17: the
    coordinates round-trip exactly), or with ``decimals`` digits after the point (fixed point,
    e.g. 6: micrometres of a mesh in metres); ``comment`` lines go in a header."""
    v, t = _check(vertices, triangles)
    head = "".join(f"# {line}\n" for line in comment.splitlines() if line)
    f = f".{digits}g" if decimals is None else f".{decimals}f"
    body_v = "".join(f"v {x:{f}} {y:{f}} {z:{f}}\n" for x, y, z in v)
    body_f = "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t)
    return head + body_v + body_f


def obj_bytes(vertices, triangles, *, comment: str = "", digits: int = 9) -> bytes:
    """:func:`obj_text` as ASCII bytes."""
    return obj_text(vertices, triangles, comment=comment, digits=digits).encode("ascii")


def ply_bytes(vertices, triangles, *, comment: str = "", properties=None) -> bytes:
    """ASCII PLY 1.0: float vertices, then one float property per entry of ``properties``
    (name -> (V,) values, e.g. ``std_m`` and ``support``, in that order), and uchar-count int
    faces. Readable by trimesh (``mesh.metadata["_ply_raw"]``), Open3D and CloudCompare."""
    v, t = _check(vertices, triangles)
    props = {} if properties is None else dict(properties)
    cols = [v]
    for name, values in props.items():
        if not str(name).isidentifier() or name in ("x", "y", "z"):
            raise ValueError(f"ply: vertex property name {name!r}; use an identifier other "
                             "than x, y, z")
        a = np.asarray(values, float).reshape(-1)
        if len(a) != len(v) or not np.all(np.isfinite(a)):
            raise ValueError(f"ply: vertex property {name!r} has {len(a)} values (finite "
                             f"ones needed, one per vertex: {len(v)})")
        cols.append(a[:, None])
    data = np.hstack(cols) if len(v) else np.zeros((0, 3 + len(props)))
    lines = ["ply", "format ascii 1.0"]
    lines += [f"comment {c}" for c in comment.splitlines() if c]
    lines += [f"element vertex {len(v)}", "property float x", "property float y",
              "property float z"]
    lines += [f"property float {name}" for name in props]
    lines += [f"element face {len(t)}", "property list uchar int vertex_indices", "end_header"]
    text = "\n".join(lines) + "\n"
    text += "".join(" ".join(f"{x:.9g}" for x in row) + "\n" for row in data)
    text += "".join(f"3 {a} {b} {c}\n" for a, b, c in t)
    return text.encode("ascii")


def stl_bytes(vertices, triangles, *, comment: str = "") -> bytes:
    """Binary STL: 80-byte header, count, then per facet normal + 3 vertices (float32)."""
    v, t = _check(vertices, triangles)
    header = (comment or "palpate surface estimate, W frame, metres").encode("ascii", "replace")
    header = header[:80].ljust(80, b" ")
    tri = v[t]                                            # (T, 3, 3)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"] = nrm
    rec["v"] = tri
    return header + struct.pack("<I", len(t)) + rec.tobytes()


WRITERS = {".obj": obj_bytes, ".ply": ply_bytes, ".stl": stl_bytes}


def write_mesh(path: str | os.PathLike, vertices, triangles, *, comment: str = "",
               **options) -> Path:
    """Write a mesh atomically; the format follows the suffix (.obj, .ply, .stl); ``options``
    go to the format's writer (``digits`` for OBJ, ``properties`` for PLY). Returns the path."""
    path = Path(path)
    writer = WRITERS.get(path.suffix.lower())
    if writer is None:
        raise ValueError(f"write_mesh: {path.name} has suffix {path.suffix!r}; use one of "
                         f"{sorted(WRITERS)}")
    atomic_write_bytes(path, writer(vertices, triangles, comment=comment, **options))
    return path


def read_stl(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a binary STL written by :func:`stl_bytes`: (facet normals (T, 3), facets (T, 3, 3))."""
    data = Path(path).read_bytes()
    (count,) = struct.unpack_from("<I", data, 80)
    rec = np.frombuffer(data, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")],
                        count=count, offset=84)
    return rec["n"].astype(float), rec["v"].astype(float)
