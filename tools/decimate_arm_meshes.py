"""Make the arm's visual meshes (models/meshes/open_manipulator_x/*.obj) from ROBOTIS's STLs.

Run once by hand, not at install or run time (it needs ``pip install trimesh
fast-simplification``, the ``tools`` extra)::

    git --git-dir=<clone of ROBOTIS-GIT/open_manipulator>/.git show \
        <commit>:open_manipulator_description/meshes/open_manipulator_x/link1.stl > src/link1.stl
    ... (link1..link5, gripper_left_palm, gripper_right_palm)
    .venv/bin/python tools/decimate_arm_meshes.py --source src/

ROBOTIS's meshes are binary STL in millimetres, each in its URDF link frame (ROBOTIS places
link2's mesh 0.019 m above the link origin and the palms at the gripper joints; every other
visual origin is the identity). This tool keeps those frames, converts to metres and to
Wavefront OBJ (Drake's Meshcat draws OBJ, not STL), and decimates each mesh with quadric edge
collapse (trimesh / fast-simplification) to the fewest faces in ``FACE_LADDER`` whose two-sided
surface deviation from the original stays within ``MAX_DEVIATION_MM``. A mesh the quadric
collapse cannot reduce (link1: its fine detail blocks the collapses) is first vertex-clustered
on a ``CLUSTER_MM`` grid. It prints the table of docs/arm.md and the folder's README.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from palpate.mesh_io import obj_text

MESHES = ("link1", "link2", "link3", "link4", "link5", "gripper_left_palm",
          "gripper_right_palm")
FACE_LADDER = (1000, 1500, 2000, 2500, 3000, 4000, 5000)
MAX_DEVIATION_MM = 2.0
CLUSTER_MM = 0.5
OUT_DIR = Path(__file__).resolve().parents[1] / "models" / "meshes" / "open_manipulator_x"
HEADER = ("{name}.obj: OpenMANIPULATOR-X {name} visual mesh, frame = URDF link frame, metres.\n"
          "Derived from ROBOTIS-GIT/open_manipulator (Apache License 2.0, see LICENSE here),\n"
          "open_manipulator_description/meshes/open_manipulator_x/{name}.stl: converted from\n"
          "millimetres to metres and to OBJ, decimated from {n0} to {n1} triangles\n"
          "(tools/decimate_arm_meshes.py; max surface deviation {dev:.2f} mm).")


def _deviation_mm(a, b, n: int = 4000, dense: int = 150_000) -> float:
    """Two-sided surface deviation of meshes a, b [mm]: the largest distance from a sample of
    one surface to a dense sample of the other (seeded, deterministic)."""
    import trimesh
    from scipy.spatial import cKDTree

    worst = 0.0
    for x, y, seed in ((a, b, 0), (b, a, 2)):
        pts, _ = trimesh.sample.sample_surface(x, n, seed=seed)
        ref, _ = trimesh.sample.sample_surface(y, dense, seed=seed + 1)
        worst = max(worst, float(cKDTree(ref).query(pts)[0].max()))
    return worst


def _cluster(mesh, cell_mm: float):
    """Merge vertices on a ``cell_mm`` grid (their mean), dropping collapsed triangles."""
    import trimesh

    key = np.round(mesh.vertices / cell_mm)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    v = np.zeros((inv.max() + 1, 3))
    np.add.at(v, inv, mesh.vertices)
    v /= np.bincount(inv)[:, None]
    out = trimesh.Trimesh(v, inv[mesh.faces], process=True)
    out.update_faces(out.nondegenerate_faces())
    out.update_faces(out.unique_faces())
    out.remove_unreferenced_vertices()
    return out


def decimate(mesh):
    """(decimated mesh, deviation [mm]) for one ROBOTIS mesh in millimetres."""
    base = mesh
    for target in FACE_LADDER:
        if target >= len(mesh.faces):
            return mesh, 0.0
        d = base.simplify_quadric_decimation(face_count=target)
        if len(d.faces) > 1.2 * target and base is mesh:
            base = _cluster(mesh, CLUSTER_MM)
            d = base.simplify_quadric_decimation(face_count=target)
        dev = _deviation_mm(mesh, d)
        if dev <= MAX_DEVIATION_MM:
            return d, dev
    return mesh, 0.0


def main(argv=None) -> int:
    import trimesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, required=True,
                    help="folder holding ROBOTIS's link1..link5 and gripper palm STLs")
    ap.add_argument("--out", type=Path, default=OUT_DIR)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    print("| mesh | triangles (ROBOTIS -> ours) | max deviation [mm] | OBJ [kB] | "
          "bounds in the link frame [mm] |")
    print("|---|---|---|---|---|")
    for name in MESHES:
        src = trimesh.load(args.source / f"{name}.stl")
        d, dev = decimate(src)
        v_m = np.asarray(d.vertices) * 1e-3
        # The one OBJ writer: vertices to the micrometre (6 decimals of a metre).
        text = obj_text(v_m, np.asarray(d.faces), decimals=6, comment=HEADER.format(
            name=name, n0=len(src.faces), n1=len(d.faces), dev=dev))
        (args.out / f"{name}.obj").write_text(text, encoding="ascii")
        lo, hi = v_m.min(axis=0) * 1e3, v_m.max(axis=0) * 1e3
        box = " .. ".join("(" + ", ".join(f"{c:.1f}" for c in p) + ")" for p in (lo, hi))
        print(f"| {name} | {len(src.faces)} -> {len(d.faces)} | {dev:.2f} | "
              f"{len(text.encode()) / 1e3:.0f} | {box} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
