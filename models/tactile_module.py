"""The soft tactile module held by the gripper: every dimension, its model file and loader.

Frames (monogram notation; SI units: metres, radians, kilograms):
- ``E``: the arm's ``end_effector``. The module's root body ``module_mount`` (frame M) is welded
  to E at identity by :func:`add_tactile_module`, so M = E. The approach axis is ``x_E``.
- ``P``: the pivot of the pad's compliance, on the approach axis at ``P_EP``, a height
  ``H_PIVOT`` above the contact face (tilt error grows with that height, so it is small).
- ``S``: ``tactile_sensor``, where the MARG sits, at the pad's centre. Untilted:
  ``p_ES = (0.020, 0, 0)`` (thesis eq. 3.36, t_s = t_e + 0.02 m along x_E) and
  ``R_ES = RotY(-pi/2)``, so ``z_S = -x_E`` points out of the pad face back toward the arm and
  ``x_S = z_E``, ``y_S = y_E``.
- ``F``: ``pad_face``, the centre of the contact face, ``p_SF_S = (0, 0, -H_FACE)``; same axes
  as S (``z_S`` is the face's outward normal when the pad lies flat).

Compliance: the real module is a Shore 20A polyurethane pyramid around the sensors. Here the
pad is a rigid ``Box`` (``PAD_SIZE``, the collision geometry ``PAD_COLLISION`` that a station
makes compliant-hydroelastic) on three joints between M and the pad, all at P:
``pad_compression`` (prismatic along ``-x_E``: positive = pad pushed back toward the arm),
``pad_tilt_x`` (revolute about ``x_S = z_E``), ``pad_tilt_y`` (revolute about ``y_S = y_E``).
Each joint has an actuator of the same name (effort limit ``MODULE_EFFORT_LIMIT``), so a station
makes it an implicit spring-damper with PD gains and target 0. At zero joint positions the pad
is untilted and uncompressed.

The model file ``tactile_module.urdf`` is generated from these constants by
:func:`module_urdf` (``python -m palpate.models.tactile_module --write``); a test fails if they
disagree.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet
from pydrake.math import RigidTransform

from palpate.models.arm import (ARM_MODEL_NAME, END_EFFECTOR_FRAME, MODELS_DIR, PACKAGE_NAME,
                                _box_xml, _f, _inertial_xml, _v, box_inertia, package_map,
                                write_or_check_model_file)
from palpate.rotations import rot_y

MODULE_URDF_FILE = "tactile_module.urdf"
MODULE_URL = f"package://{PACKAGE_NAME}/{MODULE_URDF_FILE}"
MODULE_MODEL_NAME = "tactile_module"

MOUNT_BODY = "module_mount"
PAD_BODY = "pad"
SENSOR_FRAME = "tactile_sensor"
FACE_FRAME = "pad_face"
PAD_COLLISION = "pad_collision"
"""Name of the pad's collision geometry (to make it compliant-hydroelastic)."""
JOINT_COMPRESSION = "pad_compression"
JOINT_TILT_X = "pad_tilt_x"
JOINT_TILT_Y = "pad_tilt_y"
MODULE_JOINTS = (JOINT_COMPRESSION, JOINT_TILT_X, JOINT_TILT_Y)
"""The module's compliant joints (and actuators), in the order of its position vector."""

# ---- geometry [m] ------------------------------------------------------------------------------
P_ES = (0.020, 0.0, 0.0)
"""Sensor origin S in E, untilted (thesis eq. 3.36)."""
PAD_SIZE = (0.024, 0.024, 0.008)
"""Pad box edge lengths along (x_S, y_S, z_S): 24 x 24 mm face, 8 mm thick."""
H_FACE = 0.004
"""Height of S above the contact face along z_S (S at the pad's centre): p_SF_S = (0, 0, -H_FACE).
"""
H_PIVOT = 0.002
"""Height of the pivot P above the contact face along z_S."""
P_EP = (P_ES[0] + H_FACE - H_PIVOT, 0.0, 0.0)
"""Pivot P in E (on the approach axis)."""
P_EF = (P_ES[0] + H_FACE, 0.0, 0.0)
"""Face centre F in E, untilted."""
MOUNT_SIZE = (0.054, 0.020, 0.024)
"""Rigid mount box along (x_E, y_E, z_E); its y width is what the gripper clamps."""
MOUNT_CENTER_E = (-0.013, 0.0, 0.0)
"""Mount box centre in E: the mount spans x_E from -0.040 to 0.014 (the pad's back is 0.016)."""

# ---- inertia [kg] ------------------------------------------------------------------------------
MOUNT_MASS = 0.015
"""Printed holder with the electronics' cable strain relief."""
PAD_MASS = 0.008
"""Polyurethane pad (about 5 g) with the MARG and barometer boards."""
GIMBAL_MASS = 0.0005
"""Each massless-in-spirit intermediate body of the compliant joint chain (kept positive)."""
GIMBAL_INERTIA = 1e-9
"""Principal moments of each intermediate body [kg m^2]."""

# ---- joint limits ------------------------------------------------------------------------------
TILT_LIMIT = 0.6
"""|pad_tilt_x|, |pad_tilt_y| limits [rad] (about 34 deg)."""
COMPRESSION_LOWER = -0.002
COMPRESSION_UPPER = 0.004
"""pad_compression limits [m] (positive = toward the arm; up to half the pad thickness)."""
MODULE_EFFORT_LIMIT = 100.0
"""Actuator effort limit of each compliant joint [N m or N]: far above any spring force."""
MODULE_VELOCITY_LIMIT = 100.0
"""Velocity limit of each compliant joint [rad/s or m/s] (not a physical limit)."""


R_ES = rot_y(-math.pi / 2.0)
"""Orientation of S in E, untilted: RotY(-pi/2) (z_S = -x_E)."""


def X_ES_nominal() -> np.ndarray:
    """Pose of S in E with the pad untilted, as a 4x4 homogeneous matrix [m]."""
    X = np.eye(4)
    X[:3, :3] = R_ES
    X[:3, 3] = P_ES
    return X


def X_EF_nominal() -> np.ndarray:
    """Pose of F in E with the pad untilted (axes of S), as a 4x4 homogeneous matrix [m]."""
    X = np.eye(4)
    X[:3, :3] = R_ES
    X[:3, 3] = P_EF
    return X


def module_urdf() -> str:
    """The tactile module's URDF text, generated from this module's constants.

    Link frames: ``module_mount`` = E; ``pad_slider``, ``pad_gimbal``, ``pad`` sit at P with E's
    axes (at zero joint positions); ``tactile_sensor`` and ``pad_face`` are welded to ``pad``.
    """
    p_PS = tuple(np.subtract(P_ES, P_EP))
    p_PF = tuple(np.subtract(P_EF, P_EP))
    rpy_ES = (0.0, -math.pi / 2.0, 0.0)
    pad_size_E = (PAD_SIZE[2], PAD_SIZE[1], PAD_SIZE[0])  # thickness along x_E = -z_S
    gi = (GIMBAL_INERTIA,) * 3 + (0.0,) * 3
    out = ['<?xml version="1.0"?>\n',
           "<!-- palpate soft tactile module. GENERATED by\n"
           "     `python -m palpate.models.tactile_module --write` from\n"
           "     models/tactile_module.py; edit that file. -->\n",
           f'<robot name="{MODULE_MODEL_NAME}" xmlns:drake="http://drake.mit.edu">\n',
           '  <material name="holder"><color rgba="0.9 0.45 0.1 1.0"/></material>\n',
           '  <material name="polyurethane"><color rgba="0.85 0.85 0.6 0.9"/></material>\n',
           f'  <link name="{MOUNT_BODY}">\n',
           _inertial_xml(MOUNT_MASS, MOUNT_CENTER_E, box_inertia(MOUNT_MASS, MOUNT_SIZE)),
           _box_xml("visual", "mount_visual", MOUNT_SIZE, MOUNT_CENTER_E, (0, 0, 0), "holder"),
           _box_xml("collision", "mount_collision", MOUNT_SIZE, MOUNT_CENTER_E, (0, 0, 0)),
           "  </link>\n"]
    for link in ("pad_slider", "pad_gimbal"):
        out.append(f'  <link name="{link}">\n'
                   + _inertial_xml(GIMBAL_MASS, (0.0, 0.0, 0.0), gi) + "  </link>\n")
    out += [f'  <link name="{PAD_BODY}">\n',
            _inertial_xml(PAD_MASS, p_PS, box_inertia(PAD_MASS, pad_size_E)),
            _box_xml("visual", "pad_visual", PAD_SIZE, p_PS, rpy_ES, "polyurethane"),
            _box_xml("collision", PAD_COLLISION, PAD_SIZE, p_PS, rpy_ES),
            "  </link>\n",
            f'  <link name="{SENSOR_FRAME}"/>\n',
            f'  <link name="{FACE_FRAME}"/>\n']

    def joint(name, kind, parent, child, xyz, axis, lower, upper):
        return (f'  <joint name="{name}" type="{kind}">\n'
                f'    <parent link="{parent}"/><child link="{child}"/>\n'
                f'    <origin xyz="{_v(xyz)}" rpy="0.0 0.0 0.0"/>\n'
                f'    <axis xyz="{_v(axis)}"/>\n'
                f'    <limit lower="{_f(lower)}" upper="{_f(upper)}"'
                f' velocity="{_f(MODULE_VELOCITY_LIMIT)}" effort="{_f(MODULE_EFFORT_LIMIT)}"/>\n'
                f'  </joint>\n'
                f'  <transmission name="{name}_transmission">\n'
                f'    <type>transmission_interface/SimpleTransmission</type>\n'
                f'    <joint name="{name}"/>\n'
                f'    <actuator name="{name}"/>\n'
                f'  </transmission>\n')

    out.append(joint(JOINT_COMPRESSION, "prismatic", MOUNT_BODY, "pad_slider", P_EP,
                     (-1.0, 0.0, 0.0), COMPRESSION_LOWER, COMPRESSION_UPPER))
    out.append(joint(JOINT_TILT_X, "revolute", "pad_slider", "pad_gimbal", (0.0, 0.0, 0.0),
                     (0.0, 0.0, 1.0), -TILT_LIMIT, TILT_LIMIT))
    out.append(joint(JOINT_TILT_Y, "revolute", "pad_gimbal", PAD_BODY, (0.0, 0.0, 0.0),
                     (0.0, 1.0, 0.0), -TILT_LIMIT, TILT_LIMIT))
    for frame, xyz in ((SENSOR_FRAME, p_PS), (FACE_FRAME, p_PF)):
        out.append(f'  <joint name="{frame}_fixed" type="fixed">\n'
                   f'    <parent link="{PAD_BODY}"/><child link="{frame}"/>\n'
                   f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy_ES)}"/>\n'
                   f'  </joint>\n')
    out.append('  <drake:collision_filter_group name="module">\n'
               f'    <drake:member link="{MOUNT_BODY}"/>\n'
               f'    <drake:member link="{PAD_BODY}"/>\n'
               '    <drake:ignored_collision_filter_group name="module"/>\n'
               '  </drake:collision_filter_group>\n')
    out.append("</robot>\n")
    return "".join(out)


def add_tactile_module(plant, parser, *, arm=None):
    """Add the module (model instance ``tactile_module``) to ``plant`` and weld its mount to the
    arm's ``end_effector`` at identity (M = E). ``arm`` defaults to the instance named ``arm``;
    ``plant`` must not be finalized. Returns the module's model instance.

    Collisions between the mount and the gripper that clamps it are filtered here (they touch
    by design).
    """
    package_map(parser)
    if arm is None:
        arm = plant.GetModelInstanceByName(ARM_MODEL_NAME)
    (module,) = parser.AddModels(url=MODULE_URL)
    mount = plant.GetBodyByName(MOUNT_BODY, module)
    plant.WeldFrames(plant.GetFrameByName(END_EFFECTOR_FRAME, arm), mount.body_frame(),
                     RigidTransform())
    scene_graph = parser.scene_graph()
    if scene_graph is not None and plant.geometry_source_is_registered():
        wrist = [plant.GetBodyByName(n, arm) for n in
                 ("link5", "gripper_left_finger", "gripper_right_finger")]
        ids_wrist = [g for b in wrist for g in plant.GetCollisionGeometriesForBody(b)]
        ids_mount = list(plant.GetCollisionGeometriesForBody(mount))
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ids_wrist),
                                                        GeometrySet(ids_mount)))
    return module


def _main(argv=None) -> int:
    return write_or_check_model_file(MODELS_DIR / MODULE_URDF_FILE, module_urdf(), argv)


if __name__ == "__main__":
    raise SystemExit(_main())
