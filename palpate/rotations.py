"""Rotation matrices, once: the elementary rotations about x, y and z, fixed-axis roll-pitch-yaw
(Drake's RPY) and the smallest rotation taking one direction to another (Rodrigues).

Pure numpy (no pydrake). A matrix ``R_AB`` maps vectors expressed in B to A: ``v_A = R_AB v_B``.
Angles in radians. Quaternions (w, x, y, z) are :mod:`palpate.systems.quaternion`.
"""

from __future__ import annotations

import math

import numpy as np


def rot_x(a: float) -> np.ndarray:
    """RotX(a): the rotation by ``a`` [rad] about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """RotY(a): the rotation by ``a`` [rad] about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """RotZ(a): the rotation by ``a`` [rad] about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_matrix(rpy) -> np.ndarray:
    """R = RotZ(yaw) RotY(pitch) RotX(roll) for fixed-axis (extrinsic x-y-z) roll, pitch, yaw
    [rad], Drake's RollPitchYaw convention."""
    r, p, y = rpy
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking the direction ``a`` to the direction ``b`` (Rodrigues):
    ``R a / |a| = b / |b|``, shapes (3,) -> (3, 3) or (..., 3) -> (..., 3, 3) (broadcast).

    Where ``b`` is opposite ``a`` (cos < -1 + 1e-12) every half turn about an axis normal to
    ``a`` is smallest; it is the one about ``a x x_hat`` (``a x y_hat`` when ``a`` lies along x).
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    flip = c < -1.0 + 1e-12
    if not np.any(flip):
        return np.eye(3) + K + (K @ K) / (1.0 + c)[..., None, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        R = np.eye(3) + K + (K @ K) / (1.0 + c)[..., None, None]
    a = np.broadcast_to(a, v.shape)
    axis = np.cross(a, [1.0, 0.0, 0.0])
    along_x = np.linalg.norm(axis, axis=-1, keepdims=True) < 1e-6
    axis = np.where(along_x, np.cross(a, [0.0, 1.0, 0.0]), axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half_turn = 2.0 * axis[..., :, None] * axis[..., None, :] - np.eye(3)
    return np.where(flip[..., None, None], half_turn, R)


__all__ = ["rot_x", "rot_y", "rot_z", "rotation_between", "rpy_matrix"]
