"""Madgwick's gradient-descent orientation filter: the pure core (no Drake).

Implements S. Madgwick, "An efficient orientation filter for inertial and inertial/magnetic
sensor arrays" (report, 2010) / Madgwick, Harrison, Vaidyanathan, ICORR 2011, as used by the
thesis (Thrikawala 2020, section 3.2.4, eqs. 3.9-3.23):

- gyroscope integration ``q_dot_w = 1/2 q (x) [0, w_S]`` (eqs. 3.10-3.12);
- one normalised gradient-descent step on ``f(q) = q* (x) d_N (x) q - s_S`` (eqs. 3.16-3.18) for
  gravity (IMU, 6-axis) or gravity and the magnetic field (MARG, 9-axis), fused with the gyroscope
  rate by the gain ``beta`` [rad/s] (eq. 3.20, in Madgwick's form
  ``q_dot = q_dot_w - beta grad/|grad|``);
- magnetic distortion compensation: the earth-frame field ``h_N = q (x) m_S (x) q*`` is projected
  onto the reference ``b_N = [sqrt(hx^2 + hy^2), 0, hz]`` every step (Madgwick, eqs. 45-46), so
  only the horizontal direction of the field sets the heading (the inclination comes from gravity);
- gyroscope bias drift compensation with the gain ``zeta`` [rad/s^2] (eqs. 3.21-3.23):
  ``w_eps = 2 q* (x) grad/|grad|``, ``w_b += zeta w_eps dt``, ``w_c = w - w_b``;
- initialisation from one accelerometer (and magnetometer) sample, and the thesis's still-period
  gyroscope bias calibration ("keep the sensor still for 10 seconds", section 3.2.4).

Frames: S is the sensor (MARG) frame; N is the filter's earth frame, NWU: x toward magnetic north
(horizontal component of the field), y west, z up. The estimate ``q_NS`` (w-x-y-z) rotates
S-frame vectors into N: ``v_N = q_NS (x) v_S (x) q_NS*``. At rest the accelerometer reads +g
along up, so ``R_NS a_S`` points along +z_N. Units: rad/s, m/s^2 (any scale: only directions are
used), uT (any scale), seconds.

Bad samples (never a NaN out):
- gyroscope not finite: the rate term of that step is skipped (the estimate is held and only
  corrected by the accelerometer/magnetometer step), the bias is not updated;
- accelerometer not finite or of zero norm: the whole correction (gravity and field) is skipped,
  the step is gyroscope integration only, the bias is not updated;
- magnetometer not finite or of zero norm (or 6-axis use): the IMU (gravity only) correction;
- a zero gradient (the estimate already fits the measurement exactly): no correction;
- if a step would still produce a non-finite or zero quaternion (e.g. overflowing input), the
  previous estimate is kept.

Speed: a sequential filter cannot be vectorised over time, so the step is one scalar function
(:func:`_run`, plain Python with ``math`` only) compiled once by numba (ahead of time into the
user's cache, else LLVM JIT; :func:`kernel`).
CPython alone manages about 150k MARG updates/s at best, below the issue's targets (>= 20x
``ahrs`` and >= 1/4 of x-io's C ``imufusion``); compiled, the same source runs millions per second,
and :func:`_run` stays readable (and testable uncompiled) as the single reference of the math.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from palpate import compiled
from palpate.systems import quaternion


def _run(state, samples, out, dt, beta, zeta):
    """Run the filter over ``samples`` in order: the only implementation of a step.

    Plain Python on scalars (compiled by numba through :func:`kernel`).

    Args:
        state: (7,) ``[w, x, y, z, bwx, bwy, bwz]``: the unit ``q_NS`` and the gyroscope bias
            [rad/s] before the first sample; overwritten with the state after the last one.
        samples: (N, 9) rows ``[gx, gy, gz, ax, ay, az, mx, my, mz]`` in S: gyroscope [rad/s],
            accelerometer and magnetometer (any unit; ``m = 0`` for a 6-axis step).
        out: (N, 7), written with the state after each sample.
        dt: sample period [s]; beta: gain [rad/s]; zeta: bias gain [rad/s^2].
    """
    w = state[0]
    x = state[1]
    y = state[2]
    z = state[3]
    bwx = state[4]
    bwy = state[5]
    bwz = state[6]
    hdt = 0.5 * dt
    bdt = beta * dt
    zdt2 = 2.0 * zeta * dt
    inf = math.inf
    for k in range(samples.shape[0]):
        gx = samples[k, 0]
        gy = samples[k, 1]
        gz = samples[k, 2]
        ax = samples[k, 3]
        ay = samples[k, 4]
        az = samples[k, 5]
        mx = samples[k, 6]
        my = samples[k, 7]
        mz = samples[k, 8]
        # Gradient s = J^T f of the objective (eqs. 3.17-3.18; Madgwick eqs. 25-34), r = 1/|s|;
        # both stay zero when the correction is skipped.
        sw = 0.0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        r = 0.0
        an = ax * ax + ay * ay + az * az
        if 0.0 < an < inf:  # False for NaN, inf and zero norm: no correction at all
            r = 1.0 / math.sqrt(an)
            _2w = w + w
            _2x = x + x
            _2y = y + y
            _2z = z + z
            # Gravity residual f_g = R_NS^T e_z - a/|a| (Madgwick eq. 25).
            f1 = _2x * z - _2w * y - ax * r
            f2 = _2w * x + _2y * z - ay * r
            f3 = 1.0 - _2x * x - _2y * y - az * r
            sw = _2x * f2 - _2y * f1
            sx = _2z * f1 + _2w * f2 - (_2x + _2x) * f3
            sy = _2z * f2 - _2w * f1 - (_2y + _2y) * f3
            sz = _2x * f1 + _2y * f2
            mn = mx * mx + my * my + mz * mz
            if 0.0 < mn < inf:  # else the IMU (gravity only) correction
                r = 1.0 / math.sqrt(mn)
                mx *= r
                my *= r
                mz *= r
                xx = x * x
                yy = y * y
                zz = z * z
                wx = w * x
                wy = w * y
                wz = w * z
                xy = x * y
                xz = x * z
                yz = y * z
                # Distortion compensation (Madgwick eqs. 45-46): the earth-frame field
                # h_N = R_NS m_S is projected onto b_N = [sqrt(hx^2 + hy^2), 0, hz].
                hx = mx * (1.0 - 2.0 * (yy + zz)) + 2.0 * (my * (xy - wz) + mz * (xz + wy))
                hy = my * (1.0 - 2.0 * (xx + zz)) + 2.0 * (mx * (xy + wz) + mz * (yz - wx))
                hz = mz * (1.0 - 2.0 * (xx + yy)) + 2.0 * (mx * (xz - wy) + my * (yz + wx))
                _2bx = 2.0 * math.sqrt(hx * hx + hy * hy)
                _2bz = hz + hz
                # Field residual f_b = R_NS^T b_N - m/|m| (Madgwick eq. 29) and its gradient.
                f4 = _2bx * (0.5 - yy - zz) + _2bz * (xz - wy) - mx
                f5 = _2bx * (xy - wz) + _2bz * (wx + yz) - my
                f6 = _2bx * (wy + xz) + _2bz * (0.5 - xx - yy) - mz
                bzf4 = _2bz * f4
                bxf5 = _2bx * f5
                bzf5 = _2bz * f5
                bxf6 = _2bx * f6
                bzf6 = _2bz * f6
                sw += x * bzf5 - y * bzf4 - z * bxf5 + y * bxf6
                sx += z * bzf4 + y * bxf5 + w * bzf5 + z * bxf6 - 2.0 * x * bzf6
                sy += x * bxf5 + z * bzf5 + w * bxf6 - w * bzf4 - 2.0 * (y * _2bx * f4 + y * bzf6)
                sz += x * bzf4 + y * bzf5 - w * bxf5 + x * bxf6 - 2.0 * z * _2bx * f4
            sn = sw * sw + sx * sx + sy * sy + sz * sz
            if 0.0 < sn < inf:
                r = 1.0 / math.sqrt(sn)
            else:  # the estimate fits exactly (or overflow): no correction
                sw = 0.0
                sx = 0.0
                sy = 0.0
                sz = 0.0
                r = 0.0
        gs = gx + gy + gz
        if gs - gs == 0.0:  # all three gyroscope axes finite
            if zdt2 != 0.0 and r != 0.0:
                # Bias drift (eqs. 3.21-3.23): w_b += zeta dt w_eps, w_eps = 2 vec(q* (x) s/|s|).
                c = zdt2 * r
                bwx += c * (w * sx - sw * x - y * sz + z * sy)
                bwy += c * (w * sy - sw * y - z * sx + x * sz)
                bwz += c * (w * sz - sw * z - x * sy + y * sx)
            gx -= bwx
            gy -= bwy
            gz -= bwz
            # q + dt (1/2 q (x) [0, w_c] - beta s/|s|) (eqs. 3.11-3.12, 3.20).
            r *= bdt
            nw = w - hdt * (x * gx + y * gy + z * gz) - r * sw
            nx = x + hdt * (w * gx + y * gz - z * gy) - r * sx
            ny = y + hdt * (w * gy - x * gz + z * gx) - r * sy
            nz = z + hdt * (w * gz + x * gy - y * gx) - r * sz
        else:  # no usable rate: the correction alone
            r *= bdt
            nw = w - r * sw
            nx = x - r * sx
            ny = y - r * sy
            nz = z - r * sz
        n = nw * nw + nx * nx + ny * ny + nz * nz
        if 0.0 < n < inf:  # else keep the previous estimate
            n = 1.0 / math.sqrt(n)
            w = nw * n
            x = nx * n
            y = ny * n
            z = nz * n
        out[k, 0] = w
        out[k, 1] = x
        out[k, 2] = y
        out[k, 3] = z
        out[k, 4] = bwx
        out[k, 5] = bwy
        out[k, 6] = bwz
    state[0] = w
    state[1] = x
    state[2] = y
    state[3] = z
    state[4] = bwx
    state[5] = bwy
    state[6] = bwz


#: numba signature of :func:`_run` for the ahead-of-time module (palpate.compiled).
_RUN_SIGNATURE = "void(f8[:], f8[:, :], f8[:, :], f8, f8, f8)"


@functools.cache
def kernel():
    """:func:`_run` compiled: the ahead-of-time module when it can be had, else numba's JIT.

    First choice: numba's ahead-of-time build of :func:`_run` (:mod:`palpate.compiled`), made
    once per machine in the user's cache (a read-only install works) and loaded in milliseconds
    without importing numba (which alone costs about 0.4 s of CPU, and its JIT 1-2 s per
    process): what a short ``palpate fuse`` needs. Without it (no C compiler, no cache folder,
    ``PALPATE_NO_AOT=1``) numba's JIT: ``cache=True`` keeps the machine code beside the source
    or in numba's user cache; without a writable cache folder numba refuses ``cache=True`` with
    a RuntimeError and the kernel is compiled in memory for this process. Both compile the same
    source with the same LLVM, so their results agree (tests/test_imu_fusion.py).
    """
    module = compiled.load(__name__, {"run": (_run, _RUN_SIGNATURE)},
                           announce="palpate: compiling the Madgwick kernel")
    if module is not None:
        return module.run
    # The JIT fallback, only when the ahead-of-time module cannot be built or loaded.
    import numba

    try:
        return numba.njit(cache=True, nogil=True)(_run)
    except (RuntimeError, OSError):  # "cannot cache function '_run': no locator available"
        return numba.njit(cache=False, nogil=True)(_run)


def _samples(w_S, a_S, m_S) -> np.ndarray:
    """(N, 9) float64 rows ``[w_S, a_S, m_S]`` (zeros for a missing magnetometer)."""
    g = np.asarray(w_S, dtype=float).reshape(-1, 3)
    a = np.asarray(a_S, dtype=float).reshape(-1, 3)
    n = len(g)
    if len(a) != n:
        raise ValueError(f"the gyroscope has {n} samples but the accelerometer has {len(a)}")
    rows = np.zeros((n, 9))
    rows[:, 0:3] = g
    rows[:, 3:6] = a
    if m_S is not None:
        m = np.asarray(m_S, dtype=float).reshape(-1, 3)
        if len(m) != n:
            raise ValueError(f"the gyroscope has {n} samples but the magnetometer has {len(m)}")
        rows[:, 6:9] = m
    return rows


def update(q_NS, w_S, a_S, m_S=None, *, dt: float, beta: float, zeta: float = 0.0,
           w_bias_S=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """One filter step: MARG (9-axis) when ``m_S`` is given and valid, else IMU (6-axis).

    Args:
        q_NS: unit quaternion (w, x, y, z) before the step, S to N (NWU).
        w_S: gyroscope w_NS_S [rad/s], (3,).
        a_S: accelerometer specific force in S, (3,) (any unit).
        m_S: magnetometer field in S, (3,) (any unit), or None for a 6-axis step.
        dt: sample period [s]. beta: gain [rad/s]. zeta: bias gain [rad/s^2].
        w_bias_S: gyroscope bias estimate before the step [rad/s], (3,).

    Returns:
        ``(q_NS, w_bias_S)`` after the step, arrays (4,) and (3,).
    """
    state = np.empty(7)
    state[:4] = np.asarray(q_NS, dtype=float).reshape(4)
    state[4:] = np.asarray(w_bias_S, dtype=float).reshape(3)
    out = np.empty((1, 7))
    kernel()(state, _samples(w_S, a_S, m_S), out, float(dt), float(beta), float(zeta))
    return state[:4].copy(), state[4:].copy()


def initial_orientation(a_S, m_S=None) -> np.ndarray:
    """``q_NS`` (w >= 0) from one accelerometer (and magnetometer) sample at rest.

    z_N is along ``a_S`` (the specific force points up at rest); with a magnetometer, x_N is the
    component of ``m_S`` perpendicular to z_N (magnetic north), y_N = z_N x x_N (west). Without one
    (or with a field parallel to gravity) the heading is chosen by the shortest rotation taking
    ``a_S`` to +z_N. Raises ValueError when ``a_S`` is not finite or zero.
    """
    a = np.asarray(a_S, dtype=float).reshape(3)
    na = np.linalg.norm(a)
    if not np.isfinite(na) or na == 0.0:
        raise ValueError(f"cannot initialise from accelerometer {a}: it must be finite and nonzero")
    z_S = a / na
    if m_S is not None:
        m = np.asarray(m_S, dtype=float).reshape(3)
        horizontal = m - np.dot(m, z_S) * z_S
        nh = np.linalg.norm(horizontal)
        if np.isfinite(nh) and nh > 1e-9 * max(np.linalg.norm(m), 1e-300):
            x_S = horizontal / nh
            y_S = np.cross(z_S, x_S)
            R_NS = np.stack([x_S, y_S, z_S])  # rows: N axes expressed in S
            return quaternion.from_rotation_matrix(R_NS)
    # Shortest arc from z_S (in S) to e_z (in N): rotation axis z_S x e_z, angle acos(z_S . e_z).
    c = z_S[2]
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])  # upside down: half a turn about x
    # q_NS = [1 + c, (z_S x e_z)] normalised, with z_S x e_z = (z_y, -z_x, 0).
    q = np.array([1.0 + c, z_S[1], -z_S[0], 0.0])
    return q / np.linalg.norm(q)


def gyro_bias_from_still(w_S, *, max_std: float = 0.01) -> np.ndarray:
    """Level-0 gyroscope bias [rad/s] from a still period (thesis 3.2.4, "Calibration").

    The thesis keeps the sensor still for 10 s after start-up and removes the mean rate. ``w_S``
    is (N, 3) gyroscope samples [rad/s] taken while still. Raises ValueError when fewer than two
    finite samples are given or when an axis's standard deviation exceeds ``max_std`` [rad/s]
    (the sensor moved: calibrate again while it is still).
    """
    w = np.asarray(w_S, dtype=float).reshape(-1, 3)
    w = w[np.all(np.isfinite(w), axis=1)]
    if len(w) < 2:
        raise ValueError(f"still-period calibration needs at least 2 finite gyroscope samples, "
                         f"got {len(w)}")
    std = w.std(axis=0)
    if np.any(std > max_std):
        raise ValueError(f"the sensor moved during the still period: gyroscope std {std} rad/s "
                         f"exceeds {max_std} rad/s; keep it still and calibrate again")
    return w.mean(axis=0)


def bias_from_sums(sum_w, sum_ww, count, *, max_std: float):
    """Mean and per-axis std of ``count`` gyroscope samples given their sums (for streaming use).

    Returns ``(bias (3,), still: bool)`` where ``still`` is True when every axis's std is at most
    ``max_std`` [rad/s] (count >= 2). Used by the LeafSystem to calibrate without storing samples.
    """
    n = float(count)
    if n < 2:
        return np.zeros(3), False
    mean = np.asarray(sum_w, dtype=float) / n
    var = np.maximum(np.asarray(sum_ww, dtype=float) / n - mean * mean, 0.0)
    return mean, bool(np.all(np.sqrt(var) <= max_std))


@dataclasses.dataclass
class FusionResult:
    """Output of :func:`fuse`: one row per input sample.

    Attributes:
        q_NS: (N, 4) estimates w-x-y-z after each sample (S to N, NWU).
        w_bias_S: (N, 3) gyroscope bias estimates after each sample [rad/s].
    """

    q_NS: np.ndarray
    w_bias_S: np.ndarray


def fuse(w_S, a_S, m_S=None, *, rate_hz: float, beta: float = 0.1, zeta: float = 0.0,
         q0_NS=None, w_bias0_S=(0.0, 0.0, 0.0)) -> FusionResult:
    """Run the filter over a recording, sample by sample.

    Args:
        w_S: (N, 3) gyroscope [rad/s]. a_S: (N, 3) accelerometer. m_S: (N, 3) magnetometer, or
            None for 6-axis fusion.
        rate_hz: sample rate [Hz] (dt = 1 / rate_hz). beta: gain [rad/s]. zeta: bias gain
            [rad/s^2] (0 disables the drift compensation).
        q0_NS: initial estimate; None initialises from the first sample whose accelerometer (and,
            9-axis, magnetometer) is valid (:func:`initial_orientation`); the rows before it
            repeat that first estimate (all rows are the identity when no sample is valid).
        w_bias0_S: initial gyroscope bias [rad/s], e.g. from :func:`gyro_bias_from_still`.

    Returns:
        :class:`FusionResult`; row k is the estimate after processing sample k.
    """
    if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive finite number, got {rate_hz}")
    rows = _samples(w_S, a_S, m_S)
    n = len(rows)
    start = 0
    if q0_NS is None:
        q0, start = first_valid_estimate(rows, use_mag=m_S is not None)
    else:
        q0 = quaternion.normalize(np.asarray(q0_NS, dtype=float).reshape(4))
    state = np.empty(7)
    state[:4] = q0
    state[4:] = np.asarray(w_bias0_S, dtype=float).reshape(3)
    out = np.empty((n, 7))
    out[:start] = state
    if start < n:
        kernel()(state, rows[start:], out[start:], 1.0 / float(rate_hz), float(beta), float(zeta))
    return FusionResult(q_NS=out[:, :4], w_bias_S=out[:, 4:])


def correction_step_rad(beta: float, rate_hz: float) -> float:
    """The most one sample's gradient correction can turn the estimate [rad].

    The step adds ``d = beta dt`` times a unit direction ``u`` to the unit quaternion; after
    normalisation ``q + d u`` lies at most ``asin(d)`` from ``q`` on the unit sphere (when ``u``
    leans back against ``q`` by ``cos = -d``), i.e. a rotation of ``2 asin(d)``: the filter cannot
    settle closer than that and near the truth it overshoots by up to that angle on every
    sample (a two-sample oscillation). From ``d = 1`` on the step can cancel ``q`` outright: a
    turn of up to 180 deg, the estimate flips.
    """
    return 2.0 * math.asin(min(float(beta) / float(rate_hz), 1.0))


def first_valid_estimate(rows: np.ndarray, *, use_mag: bool) -> tuple[np.ndarray, int]:
    """Initial ``q_NS`` from the first valid sample of (N, 9) rows, and that sample's index."""
    def valid(v):
        with np.errstate(over="ignore", invalid="ignore"):
            n2 = np.einsum("ij,ij->i", v, v)
        return np.isfinite(n2) & (n2 > 0.0)

    a_ok = valid(rows[:, 3:6])
    if use_mag:
        both = np.flatnonzero(a_ok & valid(rows[:, 6:9]))
        if len(both):
            k = int(both[0])
            return initial_orientation(rows[k, 3:6], rows[k, 6:9]), k
    idx = np.flatnonzero(a_ok)
    if len(idx):
        k = int(idx[0])
        return initial_orientation(rows[k, 3:6]), k
    return np.array([1.0, 0.0, 0.0, 0.0]), len(rows)


class Madgwick:
    """Stateful filter for streaming use (one :meth:`update` per sample).

    Args:
        rate_hz: sample rate [Hz]. beta: gain [rad/s]. zeta: bias gain [rad/s^2].
        q_NS: initial estimate (w-x-y-z, S to N); None initialises from the first valid sample.
        w_bias_S: initial gyroscope bias [rad/s].
    """

    def __init__(self, *, rate_hz: float, beta: float = 0.1, zeta: float = 0.0, q_NS=None,
                 w_bias_S=(0.0, 0.0, 0.0)):
        if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive finite number, got {rate_hz}")
        self.dt = 1.0 / float(rate_hz)
        self.beta = float(beta)
        self.zeta = float(zeta)
        self._state = np.zeros(7)
        self._state[0] = 1.0
        self._state[4:] = np.asarray(w_bias_S, dtype=float).reshape(3)
        self._initialised = q_NS is not None
        if q_NS is not None:
            self._state[:4] = quaternion.normalize(np.asarray(q_NS, dtype=float).reshape(4))
        self._row = np.zeros((1, 9))
        self._out = np.empty((1, 7))
        self._kernel = kernel()

    @property
    def initialised(self) -> bool:
        """True once an estimate exists (given, or from the first valid accelerometer sample)."""
        return self._initialised

    @property
    def q_NS(self) -> np.ndarray:
        """Current estimate (w-x-y-z); the identity before initialisation."""
        return self._state[:4].copy()

    @property
    def w_bias_S(self) -> np.ndarray:
        """Current gyroscope bias estimate [rad/s]."""
        return self._state[4:].copy()

    @w_bias_S.setter
    def w_bias_S(self, value) -> None:
        self._state[4:] = np.asarray(value, dtype=float).reshape(3)

    def update(self, w_S, a_S, m_S=None) -> np.ndarray:
        """Process one sample (MARG when ``m_S`` is valid, else IMU); return the new ``q_NS``."""
        row = self._row
        row[0, 0:3] = w_S
        row[0, 3:6] = a_S
        if m_S is None:
            row[0, 6:9] = 0.0
        else:
            row[0, 6:9] = m_S
        if not self._initialised:
            q0, k = first_valid_estimate(row, use_mag=m_S is not None)
            if k == 1:
                return self.q_NS  # no valid accelerometer yet: stay uninitialised
            self._state[:4] = q0
            self._initialised = True
        self._kernel(self._state, row, self._out, self.dt, self.beta, self.zeta)
        return self._state[:4].copy()
