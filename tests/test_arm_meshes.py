"""The arm's visual meshes (ROBOTIS's, Apache 2.0): Drake loads them in the link frames, they
line up with the joints of our kinematics, collision stays on boxes, the package ships them."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Box, Mesh, Role
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from palpate.models import arm as arm_mod
from palpate.models.surfaces import read_obj

MESH_DIR = arm_mod.MODELS_DIR / arm_mod.MESH_DIR
REPO = Path(__file__).resolve().parents[1]
# Decimation keeps every mesh within 2 mm of ROBOTIS's surface (tools/decimate_arm_meshes.py).
DECIMATION_MM = 2.0


def mesh_files() -> list[str]:
    return ([m for m, _, _ in arm_mod.LINK_MESHES.values()]
            + list(arm_mod.FINGER_MESHES.values()))


def bounds_m(name: str) -> tuple[np.ndarray, np.ndarray]:
    v, _ = read_obj(MESH_DIR / name)
    return v.min(axis=0), v.max(axis=0)


@pytest.fixture(scope="module")
def arm_scene():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    arm = arm_mod.add_arm(plant, Parser(plant))
    plant.Finalize()
    return plant, scene_graph, arm


def test_visuals_are_robotis_meshes_and_collision_stays_boxes(arm_scene):
    plant, scene_graph, arm = arm_scene
    inspector = scene_graph.model_inspector()
    bodies = list(arm_mod.LINK_MESHES) + ["gripper_left_finger", "gripper_right_finger"]
    for body_name in bodies:
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(body_name, arm).index())
        (visual,) = inspector.GetGeometries(frame, Role.kIllustration)
        shape = inspector.GetShape(visual)
        assert isinstance(shape, Mesh), body_name
        path = Path(shape.source().path())
        assert path.is_file() and path.parent == MESH_DIR and path.suffix == ".obj"
        np.testing.assert_allclose(shape.scale3(), 1.0)
        (collision,) = inspector.GetGeometries(frame, Role.kProximity)
        assert isinstance(inspector.GetShape(collision), Box), body_name
    # link2's mesh sits at ROBOTIS's visual origin 19 mm up its link; the others at identity.
    frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("link2", arm).index())
    (visual,) = inspector.GetGeometries(frame, Role.kIllustration)
    np.testing.assert_allclose(inspector.GetPoseInFrame(visual).translation(),
                               arm_mod.P_LINK2_MESH, atol=1e-12)


def test_mesh_frames_line_up_with_the_joints():
    """Each servo's horn is centred on its joint: a link's mesh ends one servo half-length
    (the XM430's output face, about 23.5 mm) beyond the joint it carries, and the next link's
    bracket wraps 20 mm behind its own origin. A mesh in the wrong frame (e.g. link2 without
    ROBOTIS's 0.019 m visual offset, or joint1 at the newer description's z = 0) fails."""
    tol = DECIMATION_MM * 1e-3
    horn = 0.0235
    lo2, hi2 = bounds_m("link2.obj")
    top2 = arm_mod.P_LINK2_MESH[2] + hi2[2]
    assert top2 - arm_mod.P_LINK2_JOINT2[2] == pytest.approx(horn, abs=tol)
    lo3, hi3 = bounds_m("link3.obj")
    assert hi3[2] - arm_mod.P_LINK3_JOINT3[2] == pytest.approx(horn, abs=tol)
    assert hi3[0] - arm_mod.P_LINK3_JOINT3[0] == pytest.approx(horn, abs=tol)
    lo4, hi4 = bounds_m("link4.obj")
    assert hi4[0] - arm_mod.P_LINK4_JOINT4[0] == pytest.approx(horn, abs=tol)
    lo5, _ = bounds_m("link5.obj")
    for lo, axis in ((lo3, 2), (lo4, 0), (lo5, 0)):
        assert lo[axis] == pytest.approx(-0.020, abs=tol)
    # link1 (the base) stands on the table and reaches the joint1 servo's horn above z = 0.017.
    lo1, hi1 = bounds_m("link1.obj")
    assert lo1[2] == pytest.approx(0.0, abs=tol)
    assert lo1[2] < arm_mod.P_BASE_JOINT1[2] < hi1[2]
    # Every link is symmetric about its x-z plane (link2's joint2 servo is not: skipped).
    for name in ("link1.obj", "link3.obj", "link4.obj", "link5.obj"):
        lo, hi = bounds_m(name)
        assert abs(lo[1] + hi[1]) < tol, name
    # The palms' inner faces close on the module mount: mesh y = 0 at the joint origin.
    for name, sign in (("gripper_left_palm.obj", 1.0), ("gripper_right_palm.obj", -1.0)):
        v, _ = read_obj(MESH_DIR / name)
        finger = v[v[:, 0] > 0.04]                 # the finger, beyond link5's body
        inner = finger[:, 1].min() if sign > 0 else -finger[:, 1].max()
        assert inner == pytest.approx(0.0, abs=tol), name


def test_meshes_are_small_and_attributed():
    total = sum((MESH_DIR / f).stat().st_size for f in mesh_files())
    assert total < 600_000, f"visual meshes take {total} bytes: decimate them"
    readme = (MESH_DIR / "README.md").read_text()
    assert "ROBOTIS-GIT/open_manipulator" in readme and "Apache License 2.0" in readme
    assert "3fd6fa94727f863deec52d4f461f39a5fe4d2b10" in readme
    assert "Apache License" in (MESH_DIR / "LICENSE").read_text()[:200]
    for f in mesh_files():
        head = (MESH_DIR / f).read_text().splitlines()[:5]
        assert any("Apache" in line for line in head), f


def test_package_data_ships_the_meshes():
    """An installed (non-editable) package holds every file the URDF names."""
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = cfg["tool"]["setuptools"]["package-data"]["palpate.models"]
    wanted = [f"{arm_mod.MESH_DIR}/{f}" for f in mesh_files() + ["LICENSE", "README.md"]]
    urdf = (arm_mod.MODELS_DIR / arm_mod.ARM_URDF_FILE).read_text()
    for f in mesh_files():
        assert f"package://{arm_mod.PACKAGE_NAME}/{arm_mod.MESH_DIR}/{f}" in urdf

    def shipped(rel: str) -> bool:
        # setuptools globs: "**/" matches zero or more folders.
        return any(fnmatch.fnmatch(rel, p) or fnmatch.fnmatch(rel, p.replace("**/", ""))
                   for p in patterns)

    missing = [w for w in wanted if not shipped(w)]
    assert not missing, f"pyproject package-data does not ship {missing}"
