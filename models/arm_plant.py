"""The arm and its tactile module assembled into one kinematic plant (frames W = ``base_link``,
E = ``end_effector``, the module's S and F; see :mod:`palpate.models.arm` and
:mod:`palpate.models.tactile_module`). Here, above both, so that neither model imports the
other's loader: the module's URDF builds on the arm's helpers, the plant on both.
"""

from __future__ import annotations

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from palpate.models.arm import add_arm
from palpate.models.tactile_module import add_tactile_module


def make_arm_plant(*, with_module: bool = True):
    """A finalized continuous-time ``MultibodyPlant`` of the arm (and, by default, the tactile
    module welded to ``end_effector``), without a SceneGraph: for kinematics only.

    Returns ``(plant, arm_instance, module_instance_or_None)``. The module's compliant joints
    stay at their default (zero) positions, i.e. the untilted pad.
    """
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    arm = add_arm(plant, parser)
    module = add_tactile_module(plant, parser) if with_module else None
    plant.Finalize()
    return plant, arm, module
