"""Mesh files: reading OBJ (our reader), STL and PLY (trimesh) as vertices and triangles, units
as stored, with an InputError naming the file and line of anything unreadable; writing through
the one mesh writer (:mod:`palpate.mesh_io`); a per-process cache of what was read.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from palpate import mesh_io
from palpate.errors import input_error


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of a Wavefront OBJ file, units as stored.

    Reads ``v`` and ``f`` statements (``f 1/2/3 ...`` index forms, negative relative indices,
    polygons split into fans); everything else (normals, texture coordinates, materials, groups)
    is ignored. Raises :class:`InputError` naming the file and line for anything unreadable.
    """
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise input_error(f"cannot read the mesh file ({error.strerror or error})", where=where,
                          fix="give the path of a readable Wavefront .obj file") from None
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            try:
                xyz = [float(t) for t in fields[1:4]]
            except ValueError:
                xyz = []
            if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
                raise input_error(f"vertex {' '.join(fields[1:4])!r} is not three numbers",
                                  where=f"{where} line {number}",
                                  fix="write vertices as 'v x y z'")
            vertices.append(xyz)
        elif fields[0] == "f":
            ids = []
            for token in fields[1:]:
                head = token.split("/")[0]
                try:
                    k = int(head)
                except ValueError:
                    k = 0
                if k == 0:
                    raise input_error(f"face index {token!r} is not a vertex number",
                                      where=f"{where} line {number}",
                                      fix="write faces as 'f i j k' with 1-based vertex numbers")
                k = k - 1 if k > 0 else len(vertices) + k
                if not 0 <= k < len(vertices):
                    raise input_error(
                        f"face index {token!r} names no vertex defined so far "
                        f"({len(vertices)} vertices)", where=f"{where} line {number}",
                        fix="define vertices before the faces that use them")
                ids.append(k)
            if len(ids) < 3:
                raise input_error("a face has fewer than 3 vertices",
                                  where=f"{where} line {number}",
                                  fix="give each face at least 3 vertex numbers")
            faces.extend([ids[0], ids[i], ids[i + 1]] for i in range(1, len(ids) - 1))
    if not faces:
        raise input_error("the file has no faces", where=where,
                          fix="give a triangle mesh in Wavefront .obj format ('v' and 'f' lines)")
    return np.asarray(vertices, float), np.asarray(faces, np.int64)


MESH_SUFFIXES = (".obj", ".stl", ".ply")
"""File types a mesh surface is read from: Wavefront OBJ (our reader), STL and PLY (trimesh)."""


def _check_stl_layout(path: Path) -> None:
    """Refuse an STL that is neither binary (an 80-byte header, a uint32 triangle count N, then
    N 50-byte records: exactly 84 + 50 N bytes) nor ASCII text starting with ``solid``, with a
    sentence naming what the bytes say (trimesh would otherwise guess an encoding)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(84)
    except OSError:
        return                                  # read_mesh names the OSError itself
    if head.lstrip()[:5].lower() == b"solid":
        try:
            path.read_bytes().decode("ascii")
            return                              # ASCII STL: trimesh parses it
        except UnicodeDecodeError as error:
            if size >= 84 and size == 84 + 50 * int.from_bytes(head[80:84], "little"):
                return                          # a binary STL whose header says "solid"
            raise input_error(f"starts like an ASCII STL ('solid') but byte {error.start} is "
                              "not ASCII text, and its size fits no binary STL", where=str(path),
                              fix="export the mesh again as ASCII or binary STL") from None
    if size < 84:
        raise input_error(f"is {size} bytes: too short for a binary STL (84-byte header) and "
                          "not ASCII STL text", where=str(path),
                          fix="export the mesh again as a binary or ASCII STL")
    n = int.from_bytes(head[80:84], "little")
    if size != 84 + 50 * n:
        raise input_error(f"is not a whole binary STL: its header counts {n} triangles, i.e. "
                          f"{84 + 50 * n} bytes, but the file has {size} (truncated or corrupt), "
                          "and it is not ASCII STL text", where=str(path),
                          fix="export the mesh again as a binary or ASCII STL")


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of an OBJ, STL (ASCII or binary) or PLY file, units
    as stored. OBJ goes through :func:`read_obj`; STL and PLY through trimesh (vertices merged
    as stored, no repair). Raises :class:`InputError` naming the file for anything unreadable."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix not in MESH_SUFFIXES:
        raise input_error(f"{path.name!r} is not a mesh file this reader knows "
                          f"({suffix or 'no suffix'})", where=str(path),
                          fix="give a .obj, .stl or .ply triangle mesh")
    if suffix == ".stl":
        _check_stl_layout(path)
    try:
        # Optional weight: trimesh (with networkx, ~0.4 s CPU to import) only when a file is read.
        import trimesh

        mesh = trimesh.load(str(path), file_type=suffix[1:], force="mesh", process=False)
        vertices = np.asarray(mesh.vertices, float)
        faces = np.asarray(mesh.faces, np.int64)
    except OSError as error:
        raise input_error(f"cannot read the mesh file ({error.strerror or error})",
                          where=str(path),
                          fix=f"give the path of a readable {suffix} file") from None
    except Exception as error:   # trimesh raises plain exceptions on malformed files
        raise input_error(f"cannot parse the mesh ({type(error).__name__}: {error})",
                          where=str(path),
                          fix=f"give a valid {suffix[1:].upper()} triangle mesh") from None
    if faces.ndim != 2 or len(faces) == 0 or faces.shape[1] != 3:
        raise input_error("the file has no triangles", where=str(path),
                          fix=f"give a {suffix[1:].upper()} file with triangle faces")
    if not np.all(np.isfinite(vertices)):
        raise input_error("the file has non-finite vertex coordinates", where=str(path),
                          fix="remove NaN or infinite vertices")
    return vertices, faces


def write_mesh(path, vertices: np.ndarray, triangles: np.ndarray, comment: str = "") -> Path:
    """Write a triangle mesh as OBJ (coordinates round-trip exactly), STL (binary) or PLY
    (ASCII) by the path's suffix, atomically, through the one mesh writer
    (:mod:`palpate.mesh_io`); units as given."""
    path = Path(path)
    options = {"digits": 17} if path.suffix.lower() == ".obj" else {}
    return mesh_io.write_mesh(path, vertices, triangles, comment=comment, **options)


_OBJ_CACHE: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}


def read_mesh_cached(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_mesh`, remembered per (resolved path, size, mtime) for this process."""
    try:
        stat = path.stat()
        key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    except OSError:
        return read_mesh(path)  # raises the InputError naming the file
    if key not in _OBJ_CACHE:
        if len(_OBJ_CACHE) >= 8:
            _OBJ_CACHE.pop(next(iter(_OBJ_CACHE)))
        _OBJ_CACHE[key] = read_mesh(path)
    vertices, triangles = _OBJ_CACHE[key]
    return vertices.copy(), triangles.copy()
