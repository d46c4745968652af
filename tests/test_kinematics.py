"""Kinematics: numpy FK against ROBOTIS's reference poses and Drake, probe IK round trips and
errors, the thesis 3.3.4 alignment with synthetic poses, the LeafSystem through a Context."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from scipy.spatial.transform import Rotation

from palpate.errors import InputError, UnreachableError
from palpate.models.arm import P_BASE_JOINT1, P_LINK3_JOINT3, P_LINK4_JOINT4, Q_LOWER, Q_UPPER
from palpate.models.tactile_module import H_FACE, P_EF, P_ES
from palpate.systems import arm_ik
from palpate.systems.kinematics import (ALIGNMENT_POSE_Q, PITCH_DOWN, ArmKinematics,
                                        align_world_from_filter, aligned_normal_W,
                                        apply_alignment, fk_p_WT, fk_X_WE, fk_X_WF, fk_X_WS,
                                        ik_candidates, ik_solutions, pitch_of,
                                        reachable_x_intervals, solve_probe_ik,
                                        world_from_filter_at_pose)

# ROBOTIS reference poses of end_effector in base_link [m] (copied from the team's facts sheet,
# which took them from ROBOTIS's published description).
FK_REFERENCE = [
    ((0.0, 0.0, 0.0, 0.0), (0.286, 0.0, 0.2045)),
    ((0.0, -1.05, 0.35, 0.70), (0.133752, 0.0, 0.240890)),
    ((0.0, -1.0, 1.0, 0.0), (0.167259, 0.0, 0.165854)),
]
ROUND_TRIP_TOL = 1e-9  # m: analytic IK, only rounding error remains


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics()


def random_q(rng, n):
    return rng.uniform(Q_LOWER, Q_UPPER, size=(n, 4))


# ---- forward kinematics ------------------------------------------------------------------------
@pytest.mark.parametrize("q, p_ref", FK_REFERENCE)
def test_numpy_fk_matches_reference(q, p_ref):
    np.testing.assert_allclose(fk_X_WE(q)[:3, 3], p_ref, atol=1e-6, rtol=0)


def test_numpy_fk_equals_drake_fk(kin):
    rng = np.random.default_rng(7)
    for q in random_q(rng, 50):
        for frame, fk in (("end_effector", fk_X_WE), ("tactile_sensor", fk_X_WS),
                          ("pad_face", fk_X_WF)):
            np.testing.assert_allclose(fk(q), kin.pose_at(q, frame).GetAsMatrix4(), atol=1e-12)


def test_sensor_and_face_follow_end_effector():
    q = np.array([0.4, -0.3, 0.5, 0.9])
    X_WE = fk_X_WE(q)
    # thesis eq. 3.36: t_s = t_e + 0.02 m along x_E.
    np.testing.assert_allclose(fk_X_WS(q)[:3, 3], X_WE[:3, 3] + 0.02 * X_WE[:3, 0], atol=1e-15)
    np.testing.assert_allclose(fk_X_WF(q)[:3, 3], fk_X_WS(q)[:3, 3] - H_FACE * fk_X_WS(q)[:3, 2],
                               atol=1e-15)
    np.testing.assert_allclose(fk_p_WT(q, P_EF), fk_X_WF(q)[:3, 3], atol=1e-15)


def test_pitch_down_points_x_E_down_and_z_S_up():
    q = solve_probe_ik((0.18, 0.05, 0.03))
    assert pitch_of(q) == pytest.approx(PITCH_DOWN, abs=1e-12)
    np.testing.assert_allclose(fk_X_WE(q)[:3, 0], (0, 0, -1), atol=1e-12)
    np.testing.assert_allclose(fk_X_WS(q)[:3, 2], (0, 0, 1), atol=1e-12)


def test_bad_joint_vector_is_an_input_error():
    with pytest.raises(InputError, match="q"):
        fk_X_WE([0.0, 0.1, 0.2])
    with pytest.raises(InputError, match="p_WT"):
        solve_probe_ik((0.2, float("nan"), 0.1))


# ---- inverse kinematics ------------------------------------------------------------------------
def test_ik_recovers_random_configurations_both_branches():
    """Every in-limit q is among the IK solutions for its own FK point and pitch."""
    rng = np.random.default_rng(11)
    seen = set()
    for q in random_q(rng, 400):
        for p_ET in (P_ES, P_EF, (0.01, 0.004, -0.003)):
            p = fk_p_WT(q, p_ET)
            cands = ik_candidates(p, p_ET=p_ET, pitch=pitch_of(q))
            match = [c for c in cands if c.valid and np.allclose(c.q, q, atol=1e-8)]
            assert match, (q, p_ET, [(c.shoulder, c.elbow, c.reason) for c in cands])
            seen.add((match[0].shoulder, match[0].elbow))
            for c in cands:
                if c.valid:
                    np.testing.assert_allclose(fk_p_WT(c.q, p_ET), p, atol=ROUND_TRIP_TOL)
                    assert pitch_of(c.q) == pytest.approx(pitch_of(q), abs=1e-9)
    assert seen == {("front", "up"), ("front", "down"), ("back", "up"), ("back", "down")}


@pytest.mark.parametrize("p_ET", [P_ES, P_EF], ids=["sensor", "face"])
def test_ik_fk_round_trip_over_dense_pitch_down_workspace(p_ET):
    """A 15 mm grid over the whole box the arm can reach: every solution lands on its target
    with x_E straight down and inside the joint limits; no solution means UnreachableError."""
    grid = np.stack(np.meshgrid(np.arange(-0.25, 0.30, 0.015), np.arange(-0.25, 0.26, 0.015),
                                np.arange(-0.05, 0.26, 0.015), indexing="ij"), -1).reshape(-1, 3)
    worst_p = worst_x = worst_limit = 0.0
    n_ok = 0
    for i, target in enumerate(grid):
        sols = ik_solutions(target, p_ET=p_ET)
        for q in sols:
            worst_limit = max(worst_limit, float(np.max(Q_LOWER - q)), float(np.max(q - Q_UPPER)))
            X = fk_X_WE(q)
            worst_p = max(worst_p, float(np.abs(X[:3, :3] @ p_ET + X[:3, 3] - target).max()))
            worst_x = max(worst_x, float(np.abs(X[:3, 0] - (0, 0, -1)).max()))
        n_ok += bool(sols)
        if i % 7 == 0:  # the raising entry point on a subsample
            if sols:
                np.testing.assert_array_equal(solve_probe_ik(target, p_ET=p_ET), sols[0])
            else:
                with pytest.raises(UnreachableError):
                    solve_probe_ik(target, p_ET=p_ET)
    assert worst_p < ROUND_TRIP_TOL and worst_x < 1e-9 and worst_limit <= 1e-9
    # A good part of the sampled box is reachable, and not all of it.
    assert 0.05 * len(grid) < n_ok < 0.8 * len(grid)


def test_base_yaw_is_atan2_about_joint1():
    for x, y in ((0.2, 0.1), (0.05, -0.12), (0.15, 0.0)):
        q = solve_probe_ik((x, y, 0.05))
        assert q[0] == pytest.approx(math.atan2(y, x - P_BASE_JOINT1[0]), abs=1e-12)


def test_nearest_branch_to_current_configuration():
    q_true = np.array([-0.95, 0.77, -1.31, -1.09])  # a pose with three valid branches
    p = fk_p_WT(q_true)
    sols = ik_solutions(p, pitch=pitch_of(q_true))
    assert len(sols) == 3
    for q_ref in sols:
        q = solve_probe_ik(p, pitch=pitch_of(q_true), q_current=q_ref + 0.01)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)


def test_unreachable_out_of_reach_names_target_and_reach():
    with pytest.raises(UnreachableError) as e:
        solve_probe_ik((0.40, 0.0, 0.05))
    msg = str(e.value)
    assert "(0.4000, 0.0000, 0.0500)" in msg and "out of reach" in msg
    # The reach limit quoted is the sum of the two link lengths joint2->joint3->joint4.
    l1 = math.hypot(P_LINK3_JOINT3[0], P_LINK3_JOINT3[2])
    assert f"{l1 + P_LINK4_JOINT4[0]:.4f}" in msg
    # And the wrist distance stated is the chain's (tests/reach_truth.py), beyond that sum.
    from tests.reach_truth import check_ik_claims

    assert check_ik_claims(msg) == 1


def test_unreachable_by_joint_limit_names_the_joint():
    # Just beyond the pitch-down x-range at z = 0.10, y = 0: joint4's upper limit binds.
    (x0, x1), = [iv for iv in reachable_x_intervals(0.0, 0.10) if iv[0] > 0.012]
    assert solve_probe_ik((x1 - 1e-5, 0.0, 0.10), p_ET=P_EF) is not None
    with pytest.raises(UnreachableError) as e:
        solve_probe_ik((x1 + 1e-4, 0.0, 0.10), p_ET=P_EF)
    msg = str(e.value)
    assert "joint limit" in msg and "joint4" in msg and "upper limit 1.9700" in msg


def test_reach_edge_matches_closed_form():
    """At z = 0 the far edge is where the wrist is L1 + L2 from joint2 (full stretch)."""
    l1 = math.hypot(P_LINK3_JOINT3[0], P_LINK3_JOINT3[2])
    reach = l1 + P_LINK4_JOINT4[0]
    z = 0.0
    wrist_height = z + P_EF[0] + 0.126 - (P_BASE_JOINT1[2] + 0.0595)
    x_max = P_BASE_JOINT1[0] + math.sqrt(reach ** 2 - wrist_height ** 2)
    intervals = reachable_x_intervals(0.0, z)
    assert max(b for _, b in intervals) == pytest.approx(x_max, abs=2e-6)


def test_reachable_intervals_edges_are_tight():
    for y, z in ((0.0, 0.05), (0.08, 0.02), (-0.04, 0.10)):
        for a, b in reachable_x_intervals(y, z):
            for x in (a, 0.5 * (a + b), b):
                assert ik_solutions((x, y, z), p_ET=P_EF)
            for x in (a - 1e-5, b + 1e-5):
                if -0.45 < x < 0.45:
                    assert not ik_solutions((x, y, z), p_ET=P_EF)


# ---- alignment (thesis 3.3.4) ------------------------------------------------------------------
def test_alignment_recovers_world_from_filter_and_later_poses():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R_WN_true = Rotation.random(random_state=rng).as_matrix()
        q_align = random_q(rng, 1)[0]
        R_WS_align = fk_X_WS(q_align)[:3, :3]
        R_NS_align = R_WN_true.T @ R_WS_align  # what a perfect filter reports there
        R_WN = align_world_from_filter(R_WS_align, R_NS_align)
        np.testing.assert_allclose(R_WN, R_WN_true, atol=1e-12)
        for q in random_q(rng, 5):
            R_WS = fk_X_WS(q)[:3, :3]
            R_NS = R_WN_true.T @ R_WS
            np.testing.assert_allclose(apply_alignment(R_WN, R_NS), R_WS, atol=1e-12)
            np.testing.assert_allclose(aligned_normal_W(R_WN, R_NS), R_WS[:, 2], atol=1e-12)


def test_alignment_error_propagates_as_a_fixed_rotation():
    """A filter error of d at the alignment pose tilts every later normal by the same d."""
    R_WN_true = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    R_WS_align = fk_X_WS(ALIGNMENT_POSE_Q)[:3, :3]
    err = Rotation.from_rotvec([0.0, math.radians(2.0), 0.0]).as_matrix()
    R_WN = align_world_from_filter(R_WS_align, err @ R_WN_true.T @ R_WS_align)
    q = solve_probe_ik((0.2, 0.0, 0.05))
    R_WS = fk_X_WS(q)[:3, :3]
    n = aligned_normal_W(R_WN, R_WN_true.T @ R_WS)
    assert math.degrees(math.acos(np.clip(n @ R_WS[:, 2], -1, 1))) == pytest.approx(2.0, abs=1e-9)


def test_alignment_with_drake_pose(kin):
    R_WN_true = Rotation.from_euler("xyz", [5, -3, 100], degrees=True).as_matrix()
    R_WS = kin.pose_at(ALIGNMENT_POSE_Q, "tactile_sensor").rotation().matrix()
    R_WN = world_from_filter_at_pose(kin, ALIGNMENT_POSE_Q, RotationMatrix(R_WN_true.T @ R_WS))
    assert isinstance(R_WN, RotationMatrix)
    np.testing.assert_allclose(R_WN.matrix(), R_WN_true, atol=1e-12)
    # At the thesis's alignment pose x_E is along x_W (thesis 3.3.4).
    np.testing.assert_allclose(kin.pose_at(ALIGNMENT_POSE_Q).rotation().matrix()[:, 0], (1, 0, 0),
                               atol=1e-15)


def test_alignment_rejects_non_rotations():
    with pytest.raises(InputError, match="R_NS"):
        align_world_from_filter(np.eye(3), 2.0 * np.eye(3))
    with pytest.raises(InputError, match="R_WS_fk"):
        align_world_from_filter(np.diag([1.0, 1.0, -1.0]), np.eye(3))


# ---- LeafSystem --------------------------------------------------------------------------------
def test_leaf_system_outputs_through_context(kin):
    ctx = kin.CreateDefaultContext()
    assert kin.get_input_port(0).get_name() == "arm_position_measured"
    for q, p_ref in FK_REFERENCE:
        kin.GetInputPort("arm_position_measured").FixValue(ctx, np.array(q))
        X_WE = kin.GetOutputPort("X_WE").Eval(ctx)
        X_WS = kin.GetOutputPort("X_WS").Eval(ctx)
        X_WF = kin.GetOutputPort("X_WF").Eval(ctx)
        assert isinstance(X_WE, RigidTransform) and isinstance(X_WS, RigidTransform)
        np.testing.assert_allclose(X_WE.translation(), p_ref, atol=1e-6)
        np.testing.assert_allclose(X_WS.GetAsMatrix4(), fk_X_WS(q), atol=1e-12)
        np.testing.assert_allclose(X_WF.GetAsMatrix4(), fk_X_WF(q), atol=1e-12)
        np.testing.assert_allclose(X_WS.translation(), p_ref + fk_X_WE(q)[:3, 0] * P_ES[0],
                                   atol=1e-6)


def test_two_contexts_of_one_kinematics_system_are_independent_and_a_clone_keeps_its_pose(kin):
    """The plant context lives in each system Context (a cache entry of the input), so two
    Contexts evaluated in turn, and a clone whose source then moves, each give the forward
    kinematics of their own joints (the numpy FK, to rounding)."""
    q1, q2 = np.array(FK_REFERENCE[1][0]), np.array(FK_REFERENCE[2][0])
    c1, c2 = kin.CreateDefaultContext(), kin.CreateDefaultContext()
    attributes = {k: id(v) for k, v in vars(kin).items()}
    port = kin.GetInputPort("arm_position_measured")
    port.FixValue(c1, q1)
    port.FixValue(c2, q2)
    for name, fk in (("X_WE", fk_X_WE), ("X_WS", fk_X_WS), ("X_WF", fk_X_WF)):
        out = kin.GetOutputPort(name)
        for _ in range(2):          # interleaved: neither Context sees the other's joints
            np.testing.assert_allclose(out.Eval(c1).GetAsMatrix4(), fk(q1), atol=1e-12)
            np.testing.assert_allclose(out.Eval(c2).GetAsMatrix4(), fk(q2), atol=1e-12)
    clone = c1.Clone()
    port.FixValue(c1, q2)
    np.testing.assert_allclose(kin.GetOutputPort("X_WF").Eval(clone).GetAsMatrix4(), fk_X_WF(q1),
                               atol=1e-12)
    np.testing.assert_allclose(kin.GetOutputPort("X_WF").Eval(c1).GetAsMatrix4(), fk_X_WF(q2),
                               atol=1e-12)
    assert {k: id(v) for k, v in vars(kin).items()} == attributes   # nothing written on self
    # pose_at (no Context) leaves the Contexts' poses alone.
    kin.pose_at(np.zeros(4))
    np.testing.assert_allclose(kin.GetOutputPort("X_WE").Eval(clone).GetAsMatrix4(), fk_X_WE(q1),
                               atol=1e-12)


def test_leaf_system_rejects_unfinalized_plant():
    from pydrake.multibody.plant import MultibodyPlant

    with pytest.raises(InputError, match="finalized"):
        ArmKinematics(MultibodyPlant(0.0))
    plant = MultibodyPlant(0.0)
    plant.Finalize()
    with pytest.raises(InputError, match="arm"):
        ArmKinematics(plant)


def test_ik_module_exports_are_the_kinematics_ones():
    assert arm_ik.solve_probe_ik is solve_probe_ik


# ---- reachable region for the survey -----------------------------------------------------------
def test_reach_table_rows_are_consistent():
    from palpate.systems.kinematics import ArmSelfCollision, reach_table, reach_table_markdown

    rows = reach_table(ys=(0.0,), zs=(0.0, 0.06), step=0.002)
    checker = ArmSelfCollision()
    for r in rows:
        assert r["x_min"] <= r["x_min_free"] < r["x_max_free"] == r["x_max"]
        # Inside the free range: solvable and collision-free; the far edge is tight.
        for x in np.linspace(r["x_min_free"], r["x_max_free"], 9):
            assert checker.pairs(solve_probe_ik((x, r["y"], r["z"]), p_ET=P_EF)) == []
        with pytest.raises(UnreachableError):
            solve_probe_ik((r["x_max"] + 1e-4, r["y"], r["z"]), p_ET=P_EF)
        # Close to the base the arm runs into itself (the base or the link2 servo).
        if r["x_min_free"] > r["x_min"] + 0.002:
            x_bad = r["x_min_free"] - 0.002
            assert checker.pairs(solve_probe_ik((x_bad, r["y"], r["z"]), p_ET=P_EF))
    assert rows[0]["far_bound"] == "reach" and rows[1]["far_bound"] == "joint4 upper"
    table = reach_table_markdown(rows)
    assert table.count("\n") == 3 and "joint4 upper" in table


def test_survey_safe_box_is_reachable_and_collision_free():
    from palpate.systems.kinematics import SURVEY_SAFE_BOX, ArmSelfCollision

    (x0, x1), (y0, y1), (z0, z1) = SURVEY_SAFE_BOX
    checker = ArmSelfCollision()
    for x in np.linspace(x0, x1, 13):
        for y in np.linspace(y0, y1, 17):
            for z in np.linspace(z0, z1, 9):
                q = solve_probe_ik((x, y, z), p_ET=P_EF)
                assert checker.pairs(q) == [], (x, y, z)
    # ... and it is not the whole table: the reach ends within 0.1 m beyond it.
    with pytest.raises(UnreachableError):
        solve_probe_ik((x1 + 0.1, 0.0, z0), p_ET=P_EF)
