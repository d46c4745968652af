"""palpate/rotations.py against known answers and Drake's RollPitchYaw."""

import math

import numpy as np
import pytest

from palpate.rotations import rot_x, rot_y, rot_z, rotation_between, rpy_matrix


def test_elementary_rotations_turn_the_axes_by_the_right_hand_rule():
    np.testing.assert_allclose(rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_rpy_matrix_is_drakes_roll_pitch_yaw():
    from pydrake.math import RollPitchYaw

    rng = np.random.default_rng(5)
    for rpy in rng.uniform(-3, 3, (20, 3)):
        np.testing.assert_allclose(rpy_matrix(rpy), RollPitchYaw(rpy).ToRotationMatrix().matrix(),
                                   atol=1e-14)


def test_rotation_between_takes_a_to_b_without_twist_and_batches():
    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    R = rotation_between(a, b)
    ua = a / np.linalg.norm(a, axis=1, keepdims=True)
    ub = b / np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, ua), ub, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    axis = np.cross(ua, ub)     # the smallest rotation turns about a x b: it keeps that axis
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, axis), axis, atol=1e-12)
    np.testing.assert_allclose(R[7], rotation_between(a[7], b[7]), atol=0)


@pytest.mark.parametrize("a", [(0, 0, 1.0), (1.0, 0, 0), (0.3, -0.2, 0.9)])
def test_rotation_between_opposite_directions_is_a_half_turn(a):
    a = np.asarray(a) / np.linalg.norm(a)
    R = rotation_between(a, -a)
    np.testing.assert_allclose(R @ a, -a, atol=1e-12)
    np.testing.assert_allclose(R @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    both = rotation_between(np.stack([a, a]), np.stack([-a, a]))
    np.testing.assert_allclose(both[0], R, atol=0)
    np.testing.assert_allclose(both[1], np.eye(3), atol=1e-15)
