"""Arm and tactile-module models: files agree with their constants, Drake loads them, frames,
limits, actuators and forward kinematics match ROBOTIS's published figures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (AddMultibodyPlant, AddMultibodyPlantSceneGraph,
                                     MultibodyPlant, MultibodyPlantConfig)
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from palpate.models import arm as arm_mod
from palpate.models import tactile_module as tm
from palpate.rotations import rot_y
from palpate.models import add_arm, add_tactile_module, make_arm_plant

# ROBOTIS reference poses of end_effector in base_link [m] (see docs/arm.md for the source).
FK_REFERENCE = [
    ((0.0, 0.0, 0.0, 0.0), (0.286, 0.0, 0.2045)),
    ((0.0, -1.05, 0.35, 0.70), (0.133752, 0.0, 0.240890)),
    ((0.0, -1.0, 1.0, 0.0), (0.167259, 0.0, 0.165854)),
]


@pytest.fixture(scope="module")
def station_like():
    """Discrete plant + scene graph with arm and module, as a station builds it."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.002)
    parser = Parser(plant)
    arm = add_arm(plant, parser)
    module = add_tactile_module(plant, parser)
    plant.Finalize()
    diagram = builder.Build()
    return diagram, plant, scene_graph, arm, module


@pytest.fixture(scope="module")
def kin_plant():
    return make_arm_plant()


def test_model_files_match_their_constants():
    assert (arm_mod.MODELS_DIR / arm_mod.ARM_URDF_FILE).read_text() == arm_mod.arm_urdf(), (
        "models/openmanipulator_x.urdf is stale: run python -m palpate.models.arm --write")
    assert (tm.MODELS_DIR / tm.MODULE_URDF_FILE).read_text() == tm.module_urdf(), (
        "models/tactile_module.urdf is stale: run python -m palpate.models.tactile_module --write")
    assert arm_mod._main([]) == 0 and tm._main([]) == 0


def test_generated_file_changes_when_a_constant_changes(monkeypatch):
    monkeypatch.setattr(tm, "H_PIVOT", 0.003)
    monkeypatch.setattr(tm, "P_EP", (tm.P_ES[0] + tm.H_FACE - 0.003, 0.0, 0.0))
    assert (tm.MODELS_DIR / tm.MODULE_URDF_FILE).read_text() != tm.module_urdf()


@pytest.mark.parametrize("q, p_ref", FK_REFERENCE)
def test_fk_end_effector_matches_robotis_reference(kin_plant, q, p_ref):
    plant, arm, _ = kin_plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, arm, np.array(q))
    X_WE = plant.CalcRelativeTransform(ctx, plant.GetFrameByName("base_link", arm),
                                       plant.GetFrameByName("end_effector", arm))
    np.testing.assert_allclose(X_WE.translation(), p_ref, atol=1e-6, rtol=0)
    # The pitch of E is the sum of the three y joints (all axes parallel).
    theta = sum(q[1:])
    np.testing.assert_allclose(X_WE.rotation().matrix(), rot_y(theta), atol=1e-12)


def test_instances_joints_limits_and_actuators(station_like):
    _, plant, _, arm, module = station_like
    assert plant.GetModelInstanceName(arm) == "arm"
    assert plant.GetModelInstanceName(module) == "tactile_module"
    for i, name in enumerate(arm_mod.JOINT_NAMES):
        j = plant.GetJointByName(name, arm)
        assert j.position_lower_limits()[0] == arm_mod.Q_LOWER[i]
        assert j.position_upper_limits()[0] == arm_mod.Q_UPPER[i]
        assert j.velocity_upper_limits()[0] == pytest.approx(4.8)
        assert j.velocity_lower_limits()[0] == pytest.approx(-4.8)
        act = plant.GetJointActuatorByName(name, arm)
        assert act.joint().name() == name
        assert act.effort_limit() == pytest.approx(4.1)
    # Arm joints are the first four positions, in order joint1..joint4.
    starts = [plant.GetJointByName(n, arm).position_start() for n in arm_mod.JOINT_NAMES]
    assert starts == [0, 1, 2, 3]
    assert plant.num_positions(arm) == 4 and plant.num_positions(module) == 3
    for name in tm.MODULE_JOINTS:
        act = plant.GetJointActuatorByName(name, module)
        assert act.joint().name() == name
    tilt = plant.GetJointByName(tm.JOINT_TILT_X, module)
    assert tilt.position_upper_limits()[0] == tm.TILT_LIMIT
    comp = plant.GetJointByName(tm.JOINT_COMPRESSION, module)
    assert comp.position_lower_limits()[0] == tm.COMPRESSION_LOWER
    assert comp.position_upper_limits()[0] == tm.COMPRESSION_UPPER


def test_masses_follow_robotis_and_module_constants(kin_plant):
    plant, arm, module = kin_plant
    links = sum(plant.GetBodyByName(f"link{i}", arm).default_mass() for i in range(1, 6))
    assert links == pytest.approx(0.592, abs=5e-4)  # ROBOTIS: links 1-5 weigh 0.592 kg
    assert plant.GetBodyByName(tm.PAD_BODY, module).default_mass() == tm.PAD_MASS
    assert plant.GetBodyByName(tm.MOUNT_BODY, module).default_mass() == tm.MOUNT_MASS
    for body_index in plant.GetBodyIndices(arm) + plant.GetBodyIndices(module):
        body = plant.get_body(body_index)
        if body.default_mass() > 0:
            M = body.default_spatial_inertia()
            assert M.IsPhysicallyValid(), body.name()


def test_sensor_and_face_frames(kin_plant):
    plant, arm, module = kin_plant
    ctx = plant.CreateDefaultContext()
    E = plant.GetFrameByName("end_effector", arm)
    S = plant.GetFrameByName("tactile_sensor", module)
    F = plant.GetFrameByName("pad_face", module)
    X_ES = plant.CalcRelativeTransform(ctx, E, S)
    np.testing.assert_allclose(X_ES.translation(), (0.020, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(X_ES.rotation().matrix(), rot_y(-math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(X_ES.GetAsMatrix4(), tm.X_ES_nominal(), atol=1e-12)
    # z_S = -x_E: out of the face, back toward the arm.
    np.testing.assert_allclose(X_ES.rotation().matrix()[:, 2], (-1.0, 0.0, 0.0), atol=1e-12)
    X_SF = plant.CalcRelativeTransform(ctx, S, F)
    np.testing.assert_allclose(X_SF.translation(), (0.0, 0.0, -tm.H_FACE), atol=1e-12)
    np.testing.assert_allclose(X_SF.rotation().matrix(), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(plant.CalcRelativeTransform(ctx, E, F).GetAsMatrix4(),
                               tm.X_EF_nominal(), atol=1e-12)


@pytest.mark.parametrize("joint, axis_E", [(tm.JOINT_TILT_X, 2), (tm.JOINT_TILT_Y, 1)])
def test_pad_tilts_about_the_pivot_above_the_face(kin_plant, joint, axis_E):
    """Tilting by a moves the face centre sideways by H_PIVOT sin(a) (rotation about P)."""
    plant, arm, module = kin_plant
    ctx = plant.CreateDefaultContext()
    a = 0.3
    plant.GetJointByName(joint, module).set_angle(ctx, a)
    E = plant.GetFrameByName("end_effector", arm)
    p_EF = plant.CalcRelativeTransform(ctx, E, plant.GetFrameByName("pad_face", module)
                                       ).translation()
    p_EP = np.array(tm.P_EP)
    assert np.linalg.norm(p_EF - p_EP) == pytest.approx(tm.H_PIVOT, abs=1e-12)
    lateral = np.delete(p_EF - p_EP, [0])  # components along y_E, z_E
    assert np.linalg.norm(lateral) == pytest.approx(tm.H_PIVOT * math.sin(a), abs=1e-12)
    # The face normal z_S tilts by exactly a away from -x_E.
    z_S = plant.CalcRelativeTransform(ctx, E, plant.GetFrameByName("tactile_sensor", module)
                                      ).rotation().matrix()[:, 2]
    assert math.acos(np.clip(-z_S[0], -1, 1)) == pytest.approx(a, abs=1e-12)
    assert abs(z_S[axis_E]) < 1e-12  # rotation about that E axis leaves it untouched


def test_compression_moves_the_pad_toward_the_arm(kin_plant):
    plant, arm, module = kin_plant
    ctx = plant.CreateDefaultContext()
    plant.GetJointByName(tm.JOINT_COMPRESSION, module).set_translation(ctx, 0.003)
    p_EF = plant.CalcRelativeTransform(ctx, plant.GetFrameByName("end_effector", arm),
                                       plant.GetFrameByName("pad_face", module)).translation()
    np.testing.assert_allclose(p_EF, (tm.P_EF[0] - 0.003, 0.0, 0.0), atol=1e-12)


def test_pad_geometry_matches_constants(station_like):
    diagram, plant, scene_graph, arm, module = station_like
    inspector = scene_graph.model_inspector()
    pad = plant.GetBodyByName(tm.PAD_BODY, module)
    (gid,) = plant.GetCollisionGeometriesForBody(pad)
    assert inspector.GetName(gid) == f"tactile_module::{tm.PAD_COLLISION}"
    shape = inspector.GetShape(gid)
    assert isinstance(shape, Box)
    np.testing.assert_allclose(shape.size(), tm.PAD_SIZE, atol=1e-15)
    # The box's face -z_S lies at F: the box centre is S, half its thickness is H_FACE.
    ctx = plant.CreateDefaultContext()
    X_PadS = plant.CalcRelativeTransform(ctx, pad.body_frame(),
                                         plant.GetFrameByName("tactile_sensor", module))
    X_PadG = inspector.GetPoseInFrame(gid)
    X_SG = X_PadS.inverse() @ X_PadG
    np.testing.assert_allclose(X_SG.GetAsMatrix4(), np.eye(4), atol=1e-12)
    assert tm.PAD_SIZE[2] / 2 == pytest.approx(tm.H_FACE)
    # The gripper's closed fingers clamp the mount exactly.
    assert tm.MOUNT_SIZE[1] == pytest.approx(2 * arm_mod.GRIPPER_HOLD_HALF_WIDTH)
    # The pad's back clears the mount's tip along x_E.
    mount_tip = tm.MOUNT_CENTER_E[0] + tm.MOUNT_SIZE[0] / 2
    assert mount_tip < tm.P_ES[0] - tm.PAD_SIZE[2] / 2


def test_no_self_contact_at_home_and_wrist_mount_filtered(station_like):
    diagram, plant, scene_graph, arm, module = station_like
    ctx = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(ctx))
    assert query.ComputePointPairPenetration() == []
    inspector = query.inspector()
    names = {frozenset((inspector.GetName(a), inspector.GetName(b)))
             for a, b in inspector.GetCollisionCandidates()}
    for wrist in ("link5", "gripper_left_finger", "gripper_right_finger"):
        assert frozenset((f"arm::{wrist}_collision",
                          "tactile_module::mount_collision")) not in names
    assert frozenset(("tactile_module::mount_collision",
                      "tactile_module::pad_collision")) not in names
    # The pad can still touch the rest of the arm (a real hazard).
    assert frozenset(("arm::link3_collision", "tactile_module::pad_collision")) in names


def test_package_map_is_idempotent():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    arm_mod.package_map(parser)
    arm_mod.package_map(parser)
    assert parser.package_map().GetPath("palpate") == str(arm_mod.MODELS_DIR)


def test_implicit_pd_holds_the_arm_under_gravity():
    """With Drake's implicit PD (kp 100, kd 2) the arm holds its pose under gravity and the
    pad springs stay near zero: the model's inertias and actuators make a stable plant."""
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="lagged")
    plant, scene_graph = AddMultibodyPlant(config, builder)
    parser = Parser(plant)
    arm = add_arm(plant, parser)
    module = add_tactile_module(plant, parser)
    plant.Finalize()
    for index in plant.GetJointActuatorIndices(arm):
        plant.get_joint_actuator(index).set_controller_gains(PdControllerGains(p=100.0, d=2.0))
    for name, kp in ((tm.JOINT_COMPRESSION, 2000.0), (tm.JOINT_TILT_X, 0.05),
                     (tm.JOINT_TILT_Y, 0.05)):
        plant.GetJointActuatorByName(name, module).set_controller_gains(
            PdControllerGains(p=kp, d=kp * 0.02))
    assert all(plant.get_joint_actuator(i).has_controller()
               for i in plant.GetJointActuatorIndices())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    q0 = np.array([0.3, -0.5, 0.4, 1.2])
    plant.SetPositions(pc, arm, q0)
    plant.get_desired_state_input_port(arm).FixValue(pc, np.concatenate([q0, np.zeros(4)]))
    plant.get_desired_state_input_port(module).FixValue(pc, np.zeros(6))
    plant.get_actuation_input_port().FixValue(pc, np.zeros(plant.num_actuated_dofs()))
    Simulator(diagram, ctx).AdvanceTo(0.5)
    q = plant.GetPositions(pc, arm)
    # Gravity torque at joint2 is below 1 N m, so the sag is below 1 / kp = 0.01 rad.
    assert np.max(np.abs(q - q0)) < 0.01
    assert np.all(np.isfinite(plant.GetPositions(pc)))
    assert np.max(np.abs(plant.GetVelocities(pc))) < 0.05
