"""Robot models of palpate (package ``palpate``, see ``package.xml``) and their loaders.

- :mod:`palpate.models.arm`: OpenMANIPULATOR-X dimensions, joint limits, ``add_arm``.
- :mod:`palpate.models.tactile_module`: the soft tactile module's dimensions and frames (E, P,
  S, F), ``add_tactile_module``.
- :mod:`palpate.models.arm_plant`: ``make_arm_plant``, the two assembled for kinematics.

Typical station use (a plant that is not yet finalized)::

    parser = Parser(plant)
    arm = add_arm(plant, parser)              # base_link welded to the world
    module = add_tactile_module(plant, parser)  # module_mount welded to end_effector
    plant.Finalize()
"""

from palpate.models.arm import (ARM_MODEL_NAME, BASE_FRAME, EFFORT_LIMIT, END_EFFECTOR_FRAME,
                                JOINT_NAMES, Q_LOWER, Q_UPPER, V_LIMIT, add_arm,
                                package_map)
from palpate.models.arm_plant import make_arm_plant
from palpate.models.tactile_module import (FACE_FRAME, MODULE_JOINTS, MODULE_MODEL_NAME,
                                           PAD_BODY, PAD_COLLISION, SENSOR_FRAME,
                                           add_tactile_module)

__all__ = [
    "ARM_MODEL_NAME", "BASE_FRAME", "EFFORT_LIMIT", "END_EFFECTOR_FRAME", "JOINT_NAMES",
    "Q_LOWER", "Q_UPPER", "V_LIMIT", "add_arm", "make_arm_plant", "package_map",
    "FACE_FRAME", "MODULE_JOINTS", "MODULE_MODEL_NAME", "PAD_BODY", "PAD_COLLISION",
    "SENSOR_FRAME", "add_tactile_module",
]
