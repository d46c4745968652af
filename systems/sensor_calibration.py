"""Sensor calibration of the tactile module: the estimators, the correction, and its LeafSystem.

A :class:`Calibration` has one section per concern (each a dataclass; the YAML file of
:mod:`palpate.app.calibration` has the same sections; a later section, e.g. the pad's, is added by
registering it in :data:`SECTIONS`):

- ``gyro``: the gyroscope bias b_g [rad/s] in the chip frame C, the mean reading at rest.
- ``magnetometer``: hard iron h [uT] and soft iron W (3x3, symmetric positive definite) from an
  ellipsoid fit of readings taken in many orientations (the arm turns the pad in the air):
  the corrected field W (m - h) lies on a sphere.
- ``barometer``: the baseline [kPa] at the start of the rest period and its drift [kPa/s]
  (least-squares line), and the noise left around that line [kPa].
- ``alignment``: the rotation R_SC from the chip frame C to the pad frame S that forward
  kinematics predicts (thesis 3.3.4 relates the module to the base link through R_WS; a chip
  not square in the pad breaks that relation): Wahba's problem (SVD) between the measured
  specific force directions and the up direction R_WS^T z_W predicted by forward kinematics at
  each pose of the sequence.

The correction of one sample (frame C in, S out): ``a_S = R_SC a_C``, ``w_S = R_SC (w_C - b_g)``,
``m_S = R_SC W (m_C - h)``; the pressure is passed through (the contact detector tracks its own
baseline; the barometer section documents the module). :class:`SensorCorrection` applies it
between the station's sensor ports and their consumers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from palpate.systems.quaternion import from_rotation_matrix, to_rotation_matrix


@dataclasses.dataclass
class GyroCalibration:
    # Gyroscope bias in the chip frame [rad/s], subtracted before the rotation.
    bias_rad_s: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Spread of the rest readings per axis [rad/s] (noise; informative).
    noise_rad_s: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclasses.dataclass
class MagnetometerCalibration:
    # Hard-iron offset in the chip frame [uT].
    hard_iron_uT: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Soft-iron correction W (row-major 3x3, symmetric positive definite): m = W (raw - h).
    soft_iron: list[list[float]] = dataclasses.field(
        default_factory=lambda: np.eye(3).tolist())
    # Radius of the corrected sphere [uT] (the local field's magnitude) and the fit's rms
    # distance from it [uT].
    field_uT: float = 0.0
    residual_uT: float = 0.0


@dataclasses.dataclass
class BarometerCalibration:
    # Pressure at the start of the rest period [kPa] and its linear drift [kPa/s].
    baseline_kPa: float = 0.0
    drift_kPa_per_s: float = 0.0
    # Standard deviation around the line [kPa].
    noise_kPa: float = 0.0


@dataclasses.dataclass
class AlignmentCalibration:
    # R_SC, the chip frame C in the pad frame S, as a quaternion (w, x, y, z).
    q_SC: list[float] = dataclasses.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    # Angle between predicted and corrected gravity directions over the poses, rms [deg].
    residual_deg: float = 0.0


@dataclasses.dataclass
class Calibration:
    """The module's calibration, one section per concern (module docstring)."""

    gyro: GyroCalibration = dataclasses.field(default_factory=GyroCalibration)
    magnetometer: MagnetometerCalibration = dataclasses.field(
        default_factory=MagnetometerCalibration)
    barometer: BarometerCalibration = dataclasses.field(default_factory=BarometerCalibration)
    alignment: AlignmentCalibration = dataclasses.field(default_factory=AlignmentCalibration)


SECTIONS = {"gyro": GyroCalibration, "magnetometer": MagnetometerCalibration,
            "barometer": BarometerCalibration, "alignment": AlignmentCalibration}


# -- estimators (pure) -------------------------------------------------------------------------

def gyro_bias(gyro_C) -> GyroCalibration:
    """Bias = mean of readings taken at rest (N, 3) [rad/s]."""
    g = np.asarray(gyro_C, dtype=float)
    return GyroCalibration(bias_rad_s=g.mean(axis=0).tolist(), noise_rad_s=g.std(axis=0).tolist())


def barometer_drift(t_s, pressure_kPa) -> BarometerCalibration:
    """Least-squares line through the rest pressures: baseline at t[0] [kPa], drift [kPa/s]."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pressure_kPa, dtype=float)
    A = np.column_stack([np.ones_like(t), t - t[0]])
    (p0, slope), *_ = np.linalg.lstsq(A, p, rcond=None)
    resid = p - A @ [p0, slope]
    return BarometerCalibration(baseline_kPa=float(p0), drift_kPa_per_s=float(slope),
                                noise_kPa=float(resid.std()))


def fit_ellipsoid(mag_C) -> MagnetometerCalibration:
    """Hard and soft iron from readings (N >= 9, (N, 3)) [uT] in varied orientations.

    Algebraic least squares of the quadric x'Ax + b'x = 1, centre h = -A^-1 b / 2, then
    W = r sqrt(A / k) with k = 1 + h'Ah, so that |W (m - h)| = r; r is chosen so that W has
    determinant 1 (the corrected sphere keeps the ellipsoid's volume: the field magnitude).
    """
    m = np.asarray(mag_C, dtype=float)
    if len(m) < 9:
        raise ValueError(f"an ellipsoid fit needs at least 9 readings, got {len(m)}")
    x, y, z = m.T
    D = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y,
                         2 * z])
    v, *_ = np.linalg.lstsq(D, np.ones(len(m)), rcond=None)
    A = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    b = v[6:9]
    h = -np.linalg.solve(A, b)
    k = 1.0 + h @ A @ h
    An = A / k
    eigval, eigvec = np.linalg.eigh(An)
    if np.any(eigval <= 0):
        raise ValueError("the readings do not lie on an ellipsoid (too few orientations?)")
    sqrt_An = eigvec @ np.diag(np.sqrt(eigval)) @ eigvec.T
    r = float(np.prod(eigval) ** (-1.0 / 6.0))  # det(r sqrt(An)) = 1
    W = r * sqrt_An
    corrected = (m - h) @ W.T
    norms = np.linalg.norm(corrected, axis=1)
    return MagnetometerCalibration(hard_iron_uT=h.tolist(), soft_iron=W.tolist(), field_uT=r,
                                   residual_uT=float(np.sqrt(np.mean((norms - r) ** 2))))


def rotation_to_quaternion(R) -> list[float]:
    """(w, x, y, z) of a rotation matrix (w >= 0): :func:`palpate.systems.quaternion.
    from_rotation_matrix` as a list (the YAML file's form)."""
    return from_rotation_matrix(np.asarray(R, dtype=float)).tolist()


#: R (3x3) of a quaternion (w, x, y, z), normalised first: the one conversion, re-exported.
quaternion_to_rotation = to_rotation_matrix


def chip_alignment(up_S_predicted, accel_C) -> AlignmentCalibration:
    """R_SC from pairs: the up direction in S predicted by forward kinematics (R_WS^T z_W) and
    the specific force measured in C at rest, one pair per pose (N >= 2 non-parallel). Wahba's
    problem by SVD (Markley): maximise sum u_i' R_SC a_i / |a_i|."""
    u = np.asarray(up_S_predicted, dtype=float)
    a = np.asarray(accel_C, dtype=float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    B = u.T @ a
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt))
    R = U @ np.diag([1.0, 1.0, d]) @ Vt
    angles = np.degrees(np.arccos(np.clip(np.sum((a @ R.T) * u, axis=1), -1.0, 1.0)))
    return AlignmentCalibration(q_SC=rotation_to_quaternion(R),
                                residual_deg=float(np.sqrt(np.mean(angles ** 2))))


# -- the correction ----------------------------------------------------------------------------

def correction(cal: Calibration):
    """(R_SC, b_g, h, W) as arrays."""
    return (quaternion_to_rotation(cal.alignment.q_SC),
            np.asarray(cal.gyro.bias_rad_s, dtype=float),
            np.asarray(cal.magnetometer.hard_iron_uT, dtype=float),
            np.asarray(cal.magnetometer.soft_iron, dtype=float))


def correct(cal: Calibration, accel_C, gyro_C, mag_C):
    """One sample from the chip frame C to S, calibrated (module docstring)."""
    R, b, h, W = correction(cal)
    return (R @ np.asarray(accel_C, float), R @ (np.asarray(gyro_C, float) - b),
            R @ (W @ (np.asarray(mag_C, float) - h)))


class SensorCorrection(LeafSystem):
    """Inputs ``imu_accel_C`` [m/s^2], ``imu_gyro_C`` [rad/s], ``imu_mag_C`` [uT] (the
    station's raw readings, chip frame); outputs ``imu_accel_S``, ``imu_gyro_S``, ``imu_mag_S``
    corrected by a :class:`Calibration` (direct feedthrough, no state)."""

    def __init__(self, cal: Calibration):
        super().__init__()
        R, b, h, W = correction(cal)
        self._R, self._b, self._h, self._RW = R, b, h, R @ W
        ins = {n: self.DeclareVectorInputPort(f"imu_{n}_C", 3) for n in ("accel", "gyro", "mag")}
        self.DeclareVectorOutputPort("imu_accel_S", BasicVector(3), lambda c, o: o.SetFromVector(
            self._R @ ins["accel"].Eval(c)))
        self.DeclareVectorOutputPort("imu_gyro_S", BasicVector(3), lambda c, o: o.SetFromVector(
            self._R @ (ins["gyro"].Eval(c) - self._b)))
        self.DeclareVectorOutputPort("imu_mag_S", BasicVector(3), lambda c, o: o.SetFromVector(
            self._RW @ (ins["mag"].Eval(c) - self._h)))
