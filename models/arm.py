"""OpenMANIPULATOR-X (ROBOTIS RM-X52-TNM): dimensions, joint limits, model file and loaders.

Frames (monogram notation, SI units: metres, radians, kilograms):
- ``W`` / ``base_link``: the arm's base frame, welded to the world at identity by :func:`add_arm`
  (x forward, z up; the table top is z = 0).
- ``linkN``: ROBOTIS's link frames; ``jointN`` rotates ``link(N+1)`` relative to ``linkN``.
- ``E`` / ``end_effector``: fixed 0.126 m along x of ``link5`` (ROBOTIS definition).

Kinematic facts (ROBOTIS's published ``open_manipulator_x_description``, all rpy = 0): joint
origins, axes and limits below; per-link masses, centres of mass and inertias are ROBOTIS's
figures (links 1-5: 0.592 kg together). Collision geometry is boxes of our own sized to the
Dynamixel XM430 servos and brackets; visual geometry is ROBOTIS's link meshes (Apache 2.0,
decimated, ``meshes/open_manipulator_x/``, see its README), each in its link frame at ROBOTIS's
visual origin (``LINK_MESHES``). The gripper has no degree of freedom here: its two fingers are
welded closed on the tactile module's mount (``GRIPPER_HOLD_HALF_WIDTH``).

Each of joint1..joint4 has a URDF transmission (a Drake ``JointActuator`` named ``jointN``)
with the XM430-W350-T's stall torque (4.1 N m at 12 V) as its effort limit, so a station can
use Drake's implicit PD controllers (``JointActuator.set_controller_gains``; kp 100 N m/rad,
kd 2 N m s/rad is known stable). Set the gains after ``Finalize()``'s actuator indices exist
(``GetJointActuatorIndices(model)`` is empty before ``Finalize``; check ``has_controller()``).

The model file ``openmanipulator_x.urdf`` is generated from the constants here by
:func:`arm_urdf` (``python -m palpate.models.arm --write``); a test fails if they disagree.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from palpate.fileio import atomic_write_text

MODELS_DIR = Path(__file__).resolve().parent
"""Folder holding ``package.xml`` (package ``palpate``) and the model files."""

PACKAGE_NAME = "palpate"
ARM_URDF_FILE = "openmanipulator_x.urdf"
ARM_URL = f"package://{PACKAGE_NAME}/{ARM_URDF_FILE}"
ARM_MODEL_NAME = "arm"
BASE_FRAME = "base_link"
END_EFFECTOR_FRAME = "end_effector"

JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4")
"""Arm joints in the order of every 4-vector ``q`` of the project [rad]."""

# ---- ROBOTIS kinematics [m] (each origin in its parent link's frame, rpy = 0) ------------------
P_BASE_JOINT1 = (0.012, 0.0, 0.017)
"""joint1 origin in ``link1`` (= ``base_link``); axis z."""
P_LINK2_JOINT2 = (0.0, 0.0, 0.0595)
"""joint2 origin in ``link2``; axis y."""
P_LINK3_JOINT3 = (0.024, 0.0, 0.128)
"""joint3 origin in ``link3``; axis y."""
P_LINK4_JOINT4 = (0.124, 0.0, 0.0)
"""joint4 origin in ``link4``; axis y."""
P_LINK5_E = (0.126, 0.0, 0.0)
"""end_effector origin in ``link5``."""
JOINT_AXES = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))

# ---- limits (ROBOTIS description; effort: XM430-W350-T stall torque at 12 V) -------------------
Q_LOWER = np.array([-math.pi, -1.5, -1.5, -1.7])
"""Lower position limits of joint1..joint4 [rad]."""
Q_UPPER = np.array([math.pi, 1.5, 1.4, 1.97])
"""Upper position limits of joint1..joint4 [rad]."""
V_LIMIT = np.full(4, 4.8)
"""Velocity limits [rad/s]."""
EFFORT_LIMIT = np.full(4, 4.1)
"""Actuator effort limits [N m] (XM430-W350-T stall torque, 12 V)."""
JOINT_DAMPING = 0.1
"""Viscous joint damping of ROBOTIS's description [N m s/rad]."""

# ---- inertial properties (ROBOTIS description): mass [kg], CoM [m], inertia about CoM [kg m^2]
# inertia tuple: (ixx, iyy, izz, ixy, ixz, iyz), in the link frame.
LINK_INERTIA = {
    "link1": (0.079119962, (3.0876154e-04, 0.0, -1.2176461e-04),
              (1.2505234e-05, 2.1898364e-05, 1.9267361e-05, 0.0, -1.7855208e-07, 0.0)),
    "link2": (0.098406837, (-3.0184870e-04, 5.4043684e-04, 0.018 + 2.9433464e-02),
              (3.4543422e-05, 3.2689329e-05, 1.8850320e-05, -1.6031095e-08, -3.8375155e-07,
               2.8511935e-08)),
    "link3": (0.13850917, (1.0308393e-02, 3.7743363e-04, 1.0170197e-01),
              (3.3055381e-04, 3.4290447e-04, 6.0346498e-05, -9.7940978e-08, -3.8505711e-05,
               -1.5717516e-06)),
    "link4": (0.13274562, (9.0909590e-02, 3.8929816e-04, 2.2413279e-04),
              (3.0654178e-05, 2.4230292e-04, 2.5155057e-04, -1.2764155e-06, -2.6874417e-07,
               1.1559550e-08)),
    "link5": (0.14327573, (4.4206755e-02, 3.6839985e-07, 8.9142216e-03),
              (8.0870749e-05, 7.5980465e-05, 9.3127351e-05, 0.0, -1.0157896e-06, 0.0)),
}
FINGER_MASS = 0.001
"""Each welded gripper finger [kg] (the figure in ROBOTIS's description, not a measurement)."""

# ---- gripper, welded closed on the tactile module's mount [m] ---------------------------------
P_LINK5_FINGERS_X = 0.0817
"""Where the fingers start along x of ``link5`` (ROBOTIS's gripper joint origin)."""
FINGER_SIZE = (0.0443, 0.006, 0.020)
"""Finger box (x along the approach, y thickness, z height) [m]; it ends at E."""
GRIPPER_HOLD_HALF_WIDTH = 0.010
"""Half the gap between the closed fingers' inner faces [m]: the module mount's half width."""

# ---- our own box geometry per link: (size xyz, centre xyz, rpy) in the link frame [m, rad] ------
_LINK3_PITCH = math.atan2(P_LINK3_JOINT3[0], P_LINK3_JOINT3[2])
LINK_BOXES = {
    "link1": ((0.060, 0.050, 0.016), (0.006, 0.0, 0.009), (0.0, 0.0, 0.0)),
    "link2": ((0.030, 0.046, 0.048), (0.0, 0.0, 0.033), (0.0, 0.0, 0.0)),
    "link3": ((0.028, 0.030, 0.118), (0.012, 0.0, 0.064), (0.0, _LINK3_PITCH, 0.0)),
    "link4": ((0.100, 0.030, 0.028), (0.062, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "link5": ((0.060, 0.046, 0.034), (0.042, 0.0, 0.0), (0.0, 0.0, 0.0)),
}
"""Collision boxes. Adjacent links may overlap (Drake filters adjacent bodies); links two apart
are kept clear of each other at q = 0."""

# ---- visual meshes: ROBOTIS's link meshes (Apache 2.0), OBJ in metres, in the link frame -------
MESH_DIR = "meshes/open_manipulator_x"
"""Folder of the visual meshes inside package ``palpate`` (``models/``)."""
P_LINK2_MESH = (0.0, 0.0, 0.019)
"""ROBOTIS's visual origin of link2's mesh in ``link2`` (every other link mesh: the identity)."""
LINK_MESHES = {
    "link1": ("link1.obj", (0.0, 0.0, 0.0), "bracket"),
    "link2": ("link2.obj", P_LINK2_MESH, "servo"),
    "link3": ("link3.obj", (0.0, 0.0, 0.0), "bracket"),
    "link4": ("link4.obj", (0.0, 0.0, 0.0), "bracket"),
    "link5": ("link5.obj", (0.0, 0.0, 0.0), "servo"),
}
"""Visual mesh of each link: (file in ``MESH_DIR``, origin xyz in the link [m], material)."""
FINGER_MESHES = {"left": "gripper_left_palm.obj", "right": "gripper_right_palm.obj"}
"""ROBOTIS's palm meshes: origin on the finger's inner face at the gripper joint's x along
``link5`` (``P_LINK5_FINGERS_X``); drawn closed at ``GRIPPER_HOLD_HALF_WIDTH``."""


# ------------------------------------------------------------------------------------------------
def _f(x: float) -> str:
    return repr(float(x))


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def _box_xml(kind: str, name: str, size, xyz, rpy, material: str | None = None) -> str:
    mat = f'\n      <material name="{material}"/>' if material else ""
    return (f'    <{kind} name="{name}">\n'
            f'      <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
            f'      <geometry><box size="{_v(size)}"/></geometry>{mat}\n'
            f'    </{kind}>\n')


def _mesh_visual_xml(name: str, filename: str, xyz, material: str) -> str:
    url = f"package://{PACKAGE_NAME}/{MESH_DIR}/{filename}"
    return (f'    <visual name="{name}">\n'
            f'      <origin xyz="{_v(xyz)}" rpy="0.0 0.0 0.0"/>\n'
            f'      <geometry><mesh filename="{url}"/></geometry>\n'
            f'      <material name="{material}"/>\n'
            f'    </visual>\n')


def _inertial_xml(mass, com, inertia) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return ('    <inertial>\n'
            f'      <origin xyz="{_v(com)}" rpy="0.0 0.0 0.0"/>\n'
            f'      <mass value="{_f(mass)}"/>\n'
            f'      <inertia ixx="{_f(ixx)}" ixy="{_f(ixy)}" ixz="{_f(ixz)}" iyy="{_f(iyy)}"'
            f' iyz="{_f(iyz)}" izz="{_f(izz)}"/>\n'
            '    </inertial>\n')


def box_inertia(mass: float, size) -> tuple[float, float, float, float, float, float]:
    """Inertia of a solid box of ``mass`` [kg] and edge lengths ``size`` [m] about its centre,
    in its own axes, as (ixx, iyy, izz, ixy, ixz, iyz) [kg m^2]."""
    a, b, c = size
    return (mass * (b * b + c * c) / 12.0, mass * (a * a + c * c) / 12.0,
            mass * (a * a + b * b) / 12.0, 0.0, 0.0, 0.0)


def arm_urdf() -> str:
    """The OpenMANIPULATOR-X URDF text, generated from this module's constants."""
    out = ['<?xml version="1.0"?>\n',
           "<!-- OpenMANIPULATOR-X RM-X52-TNM for palpate. GENERATED by\n"
           "     `python -m palpate.models.arm --write` from models/arm.py; edit that file.\n"
           "     Kinematics, limits and inertias: ROBOTIS open_manipulator_x_description\n"
           "     (published facts); collision: boxes of our own; visual: ROBOTIS's link meshes\n"
           "     (Apache 2.0, meshes/open_manipulator_x/README.md); gripper welded closed. -->\n",
           f'<robot name="{ARM_MODEL_NAME}" xmlns:drake="http://drake.mit.edu">\n',
           '  <material name="servo"><color rgba="0.15 0.15 0.15 1.0"/></material>\n',
           '  <material name="bracket"><color rgba="0.75 0.75 0.78 1.0"/></material>\n',
           f'  <link name="{BASE_FRAME}"/>\n',
           f'  <joint name="base_fixed" type="fixed">\n'
           f'    <parent link="{BASE_FRAME}"/><child link="link1"/>\n'
           f'    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>\n'
           f'  </joint>\n']
    for name, (mass, com, inertia) in LINK_INERTIA.items():
        size, xyz, rpy = LINK_BOXES[name]
        out.append(f'  <link name="{name}">\n')
        out.append(_inertial_xml(mass, com, inertia))
        mesh, mesh_xyz, material = LINK_MESHES[name]
        out.append(_mesh_visual_xml(f"{name}_visual", mesh, mesh_xyz, material))
        out.append(_box_xml("collision", f"{name}_collision", size, xyz, rpy))
        out.append("  </link>\n")
    origins = (P_BASE_JOINT1, P_LINK2_JOINT2, P_LINK3_JOINT3, P_LINK4_JOINT4)
    for i, joint in enumerate(JOINT_NAMES):
        out.append(
            f'  <joint name="{joint}" type="revolute">\n'
            f'    <parent link="link{i + 1}"/><child link="link{i + 2}"/>\n'
            f'    <origin xyz="{_v(origins[i])}" rpy="0.0 0.0 0.0"/>\n'
            f'    <axis xyz="{_v(JOINT_AXES[i])}"/>\n'
            f'    <limit lower="{_f(Q_LOWER[i])}" upper="{_f(Q_UPPER[i])}"'
            f' velocity="{_f(V_LIMIT[i])}" effort="{_f(EFFORT_LIMIT[i])}"/>\n'
            f'    <dynamics damping="{_f(JOINT_DAMPING)}"/>\n'
            f'  </joint>\n'
            f'  <transmission name="{joint}_transmission">\n'
            f'    <type>transmission_interface/SimpleTransmission</type>\n'
            f'    <joint name="{joint}"/>\n'
            f'    <actuator name="{joint}"/>\n'
            f'  </transmission>\n')
    finger_x = P_LINK5_FINGERS_X + FINGER_SIZE[0] / 2.0
    finger_y = GRIPPER_HOLD_HALF_WIDTH + FINGER_SIZE[1] / 2.0
    for side, sign in (("left", 1.0), ("right", -1.0)):
        link = f"gripper_{side}_finger"
        out.append(f'  <link name="{link}">\n')
        out.append(_inertial_xml(FINGER_MASS, (0.0, 0.0, 0.0), box_inertia(FINGER_MASS,
                                                                            FINGER_SIZE)))
        # The palm mesh's origin (inner face, gripper joint x) in this finger's frame.
        palm_xyz = (P_LINK5_FINGERS_X - finger_x, sign * (GRIPPER_HOLD_HALF_WIDTH - finger_y),
                    0.0)
        out.append(_mesh_visual_xml(f"{link}_visual", FINGER_MESHES[side], palm_xyz,
                                    "bracket"))
        out.append(_box_xml("collision", f"{link}_collision", FINGER_SIZE, (0, 0, 0),
                            (0, 0, 0)))
        out.append("  </link>\n")
        out.append(f'  <joint name="gripper_{side}_weld" type="fixed">\n'
                   f'    <parent link="link5"/><child link="{link}"/>\n'
                   f'    <origin xyz="{_v((finger_x, sign * finger_y, 0.0))}"'
                   f' rpy="0.0 0.0 0.0"/>\n'
                   f'  </joint>\n')
    out.append(f'  <link name="{END_EFFECTOR_FRAME}"/>\n'
               f'  <joint name="end_effector_fixed" type="fixed">\n'
               f'    <parent link="link5"/><child link="{END_EFFECTOR_FRAME}"/>\n'
               f'    <origin xyz="{_v(P_LINK5_E)}" rpy="0.0 0.0 0.0"/>\n'
               f'  </joint>\n')
    # The welded wrist group never touches itself; the fingers clamp the module mount.
    out.append('  <drake:collision_filter_group name="wrist">\n'
               '    <drake:member link="link5"/>\n'
               '    <drake:member link="gripper_left_finger"/>\n'
               '    <drake:member link="gripper_right_finger"/>\n'
               '    <drake:ignored_collision_filter_group name="wrist"/>\n'
               '  </drake:collision_filter_group>\n')
    out.append("</robot>\n")
    return "".join(out)


# ------------------------------------------------------------------------------------------------
def package_map(parser):
    """Register package ``palpate`` (``models/package.xml``) with ``parser``'s package map, so
    ``package://palpate/<file>`` URLs resolve; harmless if already registered. Returns the
    parser's ``PackageMap``."""
    pm = parser.package_map()
    if not pm.Contains(PACKAGE_NAME):
        pm.AddPackageXml(str(MODELS_DIR / "package.xml"))
    return pm


def add_arm(plant, parser):
    """Add the arm (model instance ``arm``) to ``plant`` and weld ``base_link`` to the world at
    identity (so W = ``base_link``). ``plant`` must not be finalized. Returns the instance."""
    package_map(parser)
    (arm,) = parser.AddModels(url=ARM_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(BASE_FRAME, arm),
                     RigidTransform())
    return arm


def arm_positions_in_limits(q, *, tol: float = 0.0) -> bool:
    """True if each joint of the 4-vector ``q`` [rad] is in ``[Q_LOWER - tol, Q_UPPER + tol]``."""
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= Q_LOWER - tol) and np.all(q <= Q_UPPER + tol))


def write_or_check_model_file(path: Path, text: str, argv=None) -> int:
    """``--write``: write ``text`` to the model file ``path``; otherwise check it is up to date.

    The URDFs are generated from the named constants of models/arm.py and
    models/tactile_module.py; exit status 1 when the file on disk differs.
    """
    ap = argparse.ArgumentParser(description=f"Write or check models/{path.name}.")
    ap.add_argument("--write", action="store_true", help="rewrite the model file")
    args = ap.parse_args(argv)
    if args.write:
        atomic_write_text(path, text)
        print(f"wrote {path}")
        return 0
    same = path.exists() and path.read_text() == text
    print(f"{path}: {'up to date' if same else 'OUT OF DATE (run with --write)'}")
    return 0 if same else 1


def _main(argv=None) -> int:
    return write_or_check_model_file(MODELS_DIR / ARM_URDF_FILE, arm_urdf(), argv)


if __name__ == "__main__":
    raise SystemExit(_main())
