"""Arm kinematics as a Drake LeafSystem, plus the probe IK and frame alignment it relies on.

Frames: W = ``base_link`` (the world), E = ``end_effector``, S = ``tactile_sensor`` and F =
``pad_face`` of the *untilted* pad (nominal, from the model), N = the Madgwick filter's earth
frame (NWU). Units: m, rad. Thesis 3.3.3 (forward kinematics, eq. 3.32), 3.3.4 (alignment,
eqs. 3.36-3.39).

The pure math lives in :mod:`palpate.systems.arm_ik` (re-exported here): ``fk_X_WE``,
``fk_X_WS``, ``fk_X_WF``, ``solve_probe_ik``, ``ik_solutions``, ``reachable_x_intervals``,
``align_world_from_filter``, ``apply_alignment``. :class:`ArmKinematics` is a thin shell over
a MultibodyPlant of the arm and module.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder, LeafSystem, ValueProducer

from palpate.errors import input_error
from palpate.models.arm import ARM_MODEL_NAME, BASE_FRAME, END_EFFECTOR_FRAME, JOINT_NAMES, add_arm
from palpate.models.arm_plant import make_arm_plant
from palpate.models.tactile_module import (FACE_FRAME, MODULE_MODEL_NAME, P_EF, SENSOR_FRAME,
                                           add_tactile_module)
from palpate.systems.arm_ik import (PITCH_DOWN, IkCandidate, align_world_from_filter,
                                    aligned_normal_W, apply_alignment, as_joint_vector, fk_p_WT,
                                    fk_X_WE, fk_X_WF, fk_X_WS, ik_candidates, ik_solutions,
                                    pitch_of, reachable_x_intervals, solve_probe_ik)

ALIGNMENT_POSE_Q = np.zeros(4)
"""The thesis's alignment pose (3.3.4): x_E along x_W, i.e. q = 0 [rad]."""

SURVEY_SAFE_BOX = ((0.06, 0.18), (-0.08, 0.08), (0.0, 0.08))
"""((x_min, x_max), (y_min, y_max), (z_min, z_max)) [m] in W: every point of this box is
reachable by the face centre F with x_E straight down, inside the joint limits and without
self-collision (tested on a 10 mm grid; the region's edges lie 5 mm or more outside it).
Keep contacts at z <= 0.06 m so that an approach 20 mm above them stays inside."""


class ArmKinematics(LeafSystem):
    """Forward kinematics of the arm and the (untilted) tactile module.

    Input ``arm_position_measured`` (4,): joint1..joint4 [rad].
    Outputs (abstract ``RigidTransform``, in W = ``base_link``):
    ``X_WE`` (end effector), ``X_WS`` (sensor S, untilted pad), ``X_WF`` (face centre F,
    untilted pad, axes of S).

    ``plant``: a finalized MultibodyPlant holding model instances ``arm`` and
    ``tactile_module`` (e.g. :func:`palpate.models.arm_plant.make_arm_plant`, the default). Each
    Context of the system holds its own plant context (a cache entry that depends only on the
    input); the module's compliant joints stay at zero.
    """

    def __init__(self, plant=None):
        super().__init__()
        if plant is None:
            plant, _, _ = make_arm_plant()
        if not plant.is_finalized():
            raise input_error("the MultibodyPlant is not finalized", where="ArmKinematics(plant)",
                              fix="call plant.Finalize() first")
        if not (plant.HasModelInstanceNamed(ARM_MODEL_NAME)
                and plant.HasModelInstanceNamed(MODULE_MODEL_NAME)):
            raise input_error(
                f"the plant lacks model instance '{ARM_MODEL_NAME}' or '{MODULE_MODEL_NAME}'",
                where="ArmKinematics(plant)",
                fix="load both with palpate.models.add_arm and add_tactile_module")
        self._plant = plant
        arm = plant.GetModelInstanceByName(ARM_MODEL_NAME)
        module = plant.GetModelInstanceByName(MODULE_MODEL_NAME)
        self._arm = arm
        # For pose_at only (no Context there); the outputs never touch it.
        self._scratch_context = plant.CreateDefaultContext()
        self._q_index = [plant.GetJointByName(n, arm).position_start() for n in JOINT_NAMES]
        self._frame_B = plant.GetFrameByName(BASE_FRAME, arm)
        self._frame_E = plant.GetFrameByName(END_EFFECTOR_FRAME, arm)
        self._frame_S = plant.GetFrameByName(SENSOR_FRAME, module)
        self._frame_F = plant.GetFrameByName(FACE_FRAME, module)
        q_port = self.DeclareVectorInputPort("arm_position_measured", 4)
        # Each of this system's Contexts holds its own plant context (module joints at 0), as a
        # cache entry recomputed only when the measured joints change: two Contexts never share
        # it, a cloned Context carries its copy, and the three poses of one tick share one
        # kinematics pass (the plant context caches it).
        self._plant_context_entry = self.DeclareCacheEntry(
            "the plant's context at the measured joints",
            ValueProducer(allocate=lambda: AbstractValue.Make(plant.CreateDefaultContext()),
                          calc=self._calc_plant_context),
            {q_port.ticket()})
        for name, frame in (("X_WE", self._frame_E), ("X_WS", self._frame_S),
                            ("X_WF", self._frame_F)):
            self.DeclareAbstractOutputPort(
                name, lambda: AbstractValue.Make(RigidTransform()),
                lambda context, output, frame=frame: output.set_value(
                    self._pose(context, frame)),
                {self._plant_context_entry.ticket()})

    def _calc_plant_context(self, context, value) -> None:
        plant_context = value.get_mutable_value()
        positions = self._plant.GetPositions(plant_context)
        positions[self._q_index] = self.get_input_port(0).Eval(context)
        self._plant.SetPositions(plant_context, positions)

    def _pose(self, context, frame) -> RigidTransform:
        plant_context = self._plant_context_entry.Eval(context)
        return self._plant.CalcRelativeTransform(plant_context, self._frame_B, frame)

    def pose_at(self, q, frame_name: str = END_EFFECTOR_FRAME) -> RigidTransform:
        """Pose in W of ``end_effector``, ``tactile_sensor`` or ``pad_face`` at joint positions
        ``q`` [rad] (no Context needed: for calibration and scripts)."""
        frame = {END_EFFECTOR_FRAME: self._frame_E, SENSOR_FRAME: self._frame_S,
                 FACE_FRAME: self._frame_F}.get(frame_name)
        if frame is None:
            raise input_error(f"unknown frame '{frame_name}'", where="ArmKinematics.pose_at",
                              fix=f"use {END_EFFECTOR_FRAME}, {SENSOR_FRAME} or {FACE_FRAME}")
        positions = self._plant.GetPositions(self._scratch_context)
        positions[self._q_index] = as_joint_vector(q)
        self._plant.SetPositions(self._scratch_context, positions)
        return self._plant.CalcRelativeTransform(self._scratch_context, self._frame_B, frame)


def world_from_filter_at_pose(kinematics: ArmKinematics, q_align, R_NS) -> RotationMatrix:
    """Alignment of thesis 3.3.4 as a Drake ``RotationMatrix`` ``R_WN``: the sensor's R_WS by
    forward kinematics at the alignment pose ``q_align`` [rad] and the filter's ``R_NS`` there
    (``RotationMatrix`` or 3x3)."""
    R_WS = kinematics.pose_at(q_align, SENSOR_FRAME).rotation().matrix()
    R_NS = R_NS.matrix() if isinstance(R_NS, RotationMatrix) else R_NS
    return RotationMatrix(align_world_from_filter(R_WS, R_NS))


class ArmSelfCollision:
    """Self-collision check of the arm with the (untilted) module: its own plant and SceneGraph.

    ``pairs(q)`` lists the colliding geometry pairs (names) at joint positions ``q`` [rad];
    the gripper-mount and mount-pad pairs are filtered by design (see ``models/``).
    """

    def __init__(self):

        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        parser = Parser(plant)
        self._arm = add_arm(plant, parser)
        add_tactile_module(plant, parser)
        plant.Finalize()
        self._diagram = builder.Build()
        context = self._diagram.CreateDefaultContext()
        self._plant, self._scene_graph = plant, scene_graph
        self._plant_context = plant.GetMyMutableContextFromRoot(context)
        self._sg_context = scene_graph.GetMyContextFromRoot(context)
        self._context = context

    def pairs(self, q) -> list[tuple[str, str]]:
        """Names of the geometry pairs in penetration at ``q`` [rad] (empty: collision-free)."""
        self._plant.SetPositions(self._plant_context, self._arm, as_joint_vector(q))
        query = self._scene_graph.get_query_output_port().Eval(self._sg_context)
        inspector = query.inspector()
        return [(inspector.GetName(p.id_A), inspector.GetName(p.id_B))
                for p in query.ComputePointPairPenetration()]


def _far_edge_reason(x: float, y: float, z: float) -> str:
    cands = ik_candidates((x, y, z), p_ET=P_EF)
    if all(c.q is None for c in cands):
        return "reach"
    best = min((c for c in cands if c.q is not None), key=lambda c: c.violation)
    return best.reason.split(" = ")[0] + (" upper" if "upper" in best.reason else " lower")


def reach_table(ys=(0.0, 0.04, 0.08), zs=(0.0, 0.02, 0.04, 0.06, 0.08, 0.10), *,
                step: float = 0.001) -> list[dict]:
    """Where the face centre F reaches with x_E straight down, in front of the base (x >= 0).

    For each ``y`` and ``z`` [m] in W: the kinematic x range (joint limits and reach, edges to
    1e-6 m) of the front interval, what bounds its far edge, and the collision-free part of it
    (checked every ``step`` metres with :class:`ArmSelfCollision`: the contiguous collision-free
    run that ends at the far edge). Rows: dicts with keys y, z, x_min, x_max, far_bound,
    x_min_free, x_max_free (None where nothing is reachable). Symmetric in y.
    """
    checker = ArmSelfCollision()
    rows = []
    for y in ys:
        for z in zs:
            front = [iv for iv in reachable_x_intervals(y, z, p_ET=P_EF) if iv[1] > 0.0]
            row = dict(y=float(y), z=float(z), x_min=None, x_max=None, far_bound=None,
                       x_min_free=None, x_max_free=None)
            if front:
                a, b = front[-1]
                a = max(a, 0.0)
                row.update(x_min=a, x_max=b, far_bound=_far_edge_reason(b + 1e-4, y, z))
                xs = np.append(np.arange(b, a, -step), a)
                free = None
                for x in xs:
                    if checker.pairs(solve_probe_ik((x, y, z), p_ET=P_EF)):
                        break
                    free = float(x)
                if free is not None:
                    row.update(x_min_free=free, x_max_free=b)
            rows.append(row)
    return rows


def reach_table_markdown(rows) -> str:
    """``reach_table`` rows as a Markdown table (millimetres)."""
    def mm(v):
        return "-" if v is None else f"{1000 * v:.1f}"

    lines = ["| y [mm] | z [mm] | x range, limits [mm] | far edge bound by "
             "| x range, collision-free [mm] |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {mm(r['y'])} | {mm(r['z'])} | {mm(r['x_min'])} .. {mm(r['x_max'])} "
                     f"| {r['far_bound'] or '-'} | {mm(r['x_min_free'])} .. "
                     f"{mm(r['x_max_free'])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(reach_table_markdown(reach_table()))


__all__ = [
    "ALIGNMENT_POSE_Q", "SURVEY_SAFE_BOX", "ArmKinematics", "ArmSelfCollision", "reach_table",
    "reach_table_markdown", "world_from_filter_at_pose", "PITCH_DOWN",
    "IkCandidate", "align_world_from_filter", "aligned_normal_W", "apply_alignment", "fk_p_WT",
    "fk_X_WE", "fk_X_WF", "fk_X_WS", "ik_candidates", "ik_solutions", "pitch_of",
    "reachable_x_intervals", "solve_probe_ik",
]
