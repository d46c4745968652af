"""Unit-quaternion helpers, w-x-y-z (Hamilton product), vectorised over leading axes.

Convention (docs/ARCHITECTURE.md): a quaternion ``q_AB`` rotates vectors expressed in frame B into
frame A: ``v_A = q_AB (x) [0, v_B] (x) q_AB*``, and ``q_AC = q_AB (x) q_BC``. The product is the
thesis's eq. 3.8. Every function takes arrays of shape ``(..., 4)`` (and ``(..., 3)`` for
vectors) and returns arrays of the broadcast shape, so one call handles one sample or a whole
recording.
"""

from __future__ import annotations

import math

import numpy as np


def multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product ``q1 (x) q2`` (thesis eq. 3.8), w-x-y-z, shapes ``(..., 4)``."""
    q1 = np.asarray(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)


def conjugate(q: np.ndarray) -> np.ndarray:
    """``q*`` = (w, -x, -y, -z); the inverse of a unit quaternion (``q_BA`` from ``q_AB``)."""
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1.0
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` along the last axis. Raises ValueError on a zero or non-finite norm."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0.0):
        raise ValueError("cannot normalise a quaternion with zero or non-finite norm")
    return q / norm


def canonical(q: np.ndarray) -> np.ndarray:
    """The representative with w >= 0 of each quaternion (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def rotate(q_AB: np.ndarray, v_B: np.ndarray) -> np.ndarray:
    """``v_A = R(q_AB) v_B`` for a unit quaternion ``q_AB`` (shapes ``(..., 4)``, ``(..., 3)``)."""
    return np.einsum("...ij,...j->...i", to_rotation_matrix(q_AB), np.asarray(v_B, dtype=float))


def to_rotation_matrix(q_AB: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R_AB`` (shape ``(..., 3, 3)``) of the unit quaternion ``q_AB``.

    The quaternion is normalised first, so a slightly denormalised input gives a proper rotation.
    One quaternion (shape ``(4,)``, the controller's per-tick case) is done on Python floats:
    the same arithmetic in the same order, without the per-call cost of twelve small arrays.
    """
    q = np.asarray(q_AB, dtype=float)
    if q.shape == (4,):
        return _one_rotation_matrix(q)
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _one_rotation_matrix(q: np.ndarray) -> np.ndarray:
    """:func:`to_rotation_matrix` of one quaternion (4,), on Python floats."""
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm == 0.0:
        raise ValueError("cannot normalise a quaternion with zero or non-finite norm")
    w, x, y, z = (q / norm).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def from_rotation_matrix(R_AB: np.ndarray) -> np.ndarray:
    """Unit quaternion ``q_AB`` (w >= 0) of the rotation matrix ``R_AB`` (shape ``(..., 3, 3)``).

    Shepperd's method: the largest of |w|, |x|, |y|, |z| is taken from the diagonal, the other
    three from off-diagonal sums and differences, so no component is found by dividing by a
    small one.
    """
    R = np.asarray(R_AB, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    r00, r01, r02 = R[:, 0, 0], R[:, 0, 1], R[:, 0, 2]
    r10, r11, r12 = R[:, 1, 0], R[:, 1, 1], R[:, 1, 2]
    r20, r21, r22 = R[:, 2, 0], R[:, 2, 1], R[:, 2, 2]
    # Four times each candidate quaternion, scaled by 4 q_k for the pivot component k.
    candidates = np.stack([
        np.stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], axis=-1),
        np.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], axis=-1),
        np.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], axis=-1),
        np.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], axis=-1),
    ], axis=1)
    pivot = np.argmax(np.stack([r00 + r11 + r22, r00, r11, r22], axis=-1), axis=-1)
    q = candidates[np.arange(len(R)), pivot]
    return canonical(normalize(q)).reshape(shape + (4,))


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` [rad] about the unit ``axis`` (right-hand rule)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def angle_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation taking ``q2`` to ``q1``, in [0, pi] (sign of q ignored)."""
    d = np.abs(np.sum(normalize(q1) * normalize(q2), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
