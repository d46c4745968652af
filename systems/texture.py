"""Textures A-D on a surface and the vibration they excite in the tactile module (thesis 5.3).

The thesis printed surface 5 (the curved ramp) four times with different textures (figure 5.120):
A a 3D texture, B, C and D line gratings with decreasing line spacing, and slid the pad's edge
down them (figure 5.121); the barometer, accelerometer and gyroscope vibrate at the rate the
gratings pass under the edge (figures 5.122-5.129). Resolving 1-3 mm ridges in the station's
hydroelastic contact would need a sub-millimetre surface mesh and pressure-field resolution, far
too costly, so this module is a documented *texture excitation model* in the sensor path
(docs/texture.md): given the pad's true face pose and normal force it adds the vibration the
texture under the pad's edge causes.

The model, frames W (base, z up), S (the MARG on the pad) and F (face centre), SI units:

1. Texture coordinate. Grating lines run along y_W, across the sliding direction x_W. Their
   spacing is measured along the surface: ``s(x)`` is the arc length of the truth surface's
   profile ``z(x, y0)`` at the path's ``y0`` (:class:`TextureField`).
2. Edge contact (thesis 5.3: "the edge of the sensor needs to be in contact"). The soft pad
   carries the texture on one edge band (the trailing edge by default) at ``s_F -/+ L/2`` (L the
   face length along the slide). The band has a Gaussian contact width ``sigma_c`` along s and
   spans the face width W along y: the edge sees the texture profile convolved with that window,
   ``h_e(s) = (g_sigma_c * h)(s)`` averaged over the face width. For a grating this is analytic
   harmonic by harmonic (gain ``exp(-(2 pi n sigma_c / lambda)^2 / 2)``); for texture A (Gaussian
   bumps) too (a Gaussian of variance ``sigma_b^2 + sigma_c^2``).
3. Seeded micro-roughness: a sum of random-phase cosines in s (spatial frequencies 0.2-3 mm^-1,
   RMS ``roughness_m``), drawn from the run's seed: every pass over a print differs slightly.
4. Contact gating: the excitation scales with ``clip(F_n / force_ref, 0, 1)`` (no contact, no
   vibration; light contact rides the ridge tops).
5. Pad dynamics: the edge rise ``u(t)`` drives a base-excited second-order oscillator (the pad's
   heave/rock mode, ``fn_hz``, ``zeta``): ``x'' = wn^2 (u - x) + 2 zeta wn (u' - x')``, exactly
   discretised at the model rate with u and u' held over a step.
6. The rigid pad rocks about its opposite edge: the sensor at the centre rises ``x / 2`` and the
   pad turns by ``theta = x / L`` about ``a_S = -e (z_S x t_S)`` (e = -1 trailing edge, t the
   slide direction). Accelerometer: ``+x''/2`` along z_S; gyroscope: ``theta' a_S``;
   magnetometer: the field turned by ``-theta`` (``m - theta a_S x m``, small);
   barometer: ``kPa_per_N * k_edge * x`` (the edge force through the polyurethane).

So a grating of spacing ``lambda`` slid at speed ``v`` (along the surface) vibrates every stream at
``f = v / lambda`` and its harmonics: the spatial frequency ``f / v`` names the grating.

:class:`TextureExcitationSystem` is the LeafSystem: it sits between the station's raw sensor
outputs and the exported contract ports (as if inside the sensor system), samples and holds the
sum at the sensors' own rates and re-digitises it like the chips. Steps 1-4 (the textures and
the field on the surface) are in :mod:`palpate.systems.texture_geometry`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem
from scipy.linalg import expm
from scipy.signal import lfilter, ss2tf

from palpate.models.tactile_module import P_EF
from palpate.rotations import rotation_between
from palpate.systems.sensors import (STREAM_ACCEL, STREAM_BARO, STREAM_GYRO, STREAM_MAG,
                                     BarometerModel, ThreeAxisModel, earth_field_W, field_in_sensor,
                                     quantise_int16)
from palpate.systems.slide_streams import SlideStreams

# Steps 1-4 (the textures and their profile on a surface) live in texture_geometry; the names
# are re-exported here, where the model's users have always found them.
from palpate.systems.texture_geometry import (STREAM_TEXTURE, TEXTURE_NAMES, TEXTURES,
                                              ExcitationParams, Texture, TextureField, bump_layout,
                                              get_texture, grating_harmonics, texture_height)

# ----------------------------------------------------------------------------------------------
# The pad's response
# ----------------------------------------------------------------------------------------------

class PadOscillator:
    """Base-excited second-order pad mode (step 5), exactly discretised at ``dt`` [s] with the
    input u [m] and its rate u' (backward difference) held over each step.

    State (x [m], x' [m/s]); :meth:`step` returns (x, x', x'') after the step. :meth:`advance`
    is the same step as a pure function of a given state (the LeafSystem keeps its state in
    the Context and calls that).
    """

    def __init__(self, fn_hz: float, zeta: float, dt: float):
        wn = 2 * math.pi * float(fn_hz)
        self.wn, self.zeta, self.dt = wn, float(zeta), float(dt)
        A = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
        B = np.array([[0.0, 0.0], [wn * wn, 2 * zeta * wn]])
        M = np.zeros((4, 4))
        M[:2, :2], M[:2, 2:] = A, B
        E = expm(M * dt)
        self.Ad, self.Bd = E[:2, :2], E[:2, 2:]
        self.reset()

    def reset(self, u0: float = 0.0) -> None:
        self.x = np.array([u0, 0.0])
        self.u_prev = float(u0)

    def advance(self, x, u_prev: float, u: float) -> tuple[np.ndarray, float]:
        """From state ``x`` (x, x') and the previous input ``u_prev``, one step with input
        ``u``: (the new state (2,), x'' after the step). Pure (self is not changed)."""
        ud = (float(u) - float(u_prev)) / self.dt
        x_new = self.Ad @ np.asarray(x, dtype=float) + self.Bd @ np.array([float(u), ud])
        acc = self.wn ** 2 * (u - x_new[0]) + 2 * self.zeta * self.wn * (ud - x_new[1])
        return x_new, float(acc)

    def step(self, u: float) -> tuple[float, float, float]:
        x_new, acc = self.advance(self.x, self.u_prev, u)
        self.x, self.u_prev = x_new, float(u)
        return float(x_new[0]), float(x_new[1]), acc

    def run(self, u: np.ndarray) -> np.ndarray:
        """(N, 3) = (x, x', x'') for the input samples ``u`` (N,), from the current state:
        the same recursion as :meth:`step`, as one linear filter (scipy.signal.lfilter)."""
        u = np.asarray(u, float)
        if u.size == 0:
            return np.zeros((0, 3))
        dt, wn, z = self.dt, self.wn, self.zeta
        b0, b1 = self.Bd[:, 0], self.Bd[:, 1]
        # Augmented state q = (x, x', u_prev); q+ = A q + B u; y = C q+ + D u.
        A = np.zeros((3, 3))
        A[:2, :2] = self.Ad
        A[:2, 2] = -b1 / dt
        B = np.zeros((3, 1))
        B[:2, 0] = b0 + b1 / dt
        B[2, 0] = 1.0
        Cq = np.array([[1.0, 0, 0], [0, 1.0, 0], [-wn * wn, -2 * z * wn, 0.0]])
        Du = np.array([[0.0], [0.0], [wn * wn + 2 * z * wn / dt]])
        Cu = np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, -2 * z * wn / dt]])
        # y_k = Cq (A q_k + B u_k) + Cu q_k + Du u_k  with q_k the state before input k.
        C = Cq @ A + Cu
        D = Cq @ B + Du
        if np.any(self.x) or self.u_prev != 0.0:      # not at rest: the plain recursion
            out = np.empty((u.size, 3))
            for k, uk in enumerate(u):
                out[k] = self.step(uk)
            return out
        num, den = ss2tf(A, B, C, D)
        out = np.column_stack([lfilter(num[i], den, u) for i in range(3)])
        # Leave the state where step() would: y_k[:2] is the state after input k.
        self.x, self.u_prev = out[-1, :2].copy(), float(u[-1])
        return out


def _cross(a, b) -> np.ndarray:
    """a x b for 3-vectors or (N, 3) stacks (numpy.cross costs ~0.2 ms a call)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def rock_axes_S(R_WS: np.ndarray, t_W: np.ndarray, edge: int) -> np.ndarray:
    """:func:`rock_axis_S`'s axis for a stack R_WS (N, 3, 3): (N, 3)."""
    t_S = np.einsum("nji,j->ni", np.asarray(R_WS, float), np.asarray(t_W, float))
    t_S[:, 2] = 0.0
    norm = np.linalg.norm(t_S, axis=1, keepdims=True)
    t_S = np.where(norm > 1e-12, t_S / np.maximum(norm, 1e-300), [1.0, 0.0, 0.0])
    return -float(edge) * np.stack([-t_S[:, 1], t_S[:, 0], np.zeros(len(t_S))], axis=1)


def rock_axis_S(R_WS: np.ndarray, t_W: np.ndarray, edge: int) -> tuple[np.ndarray, np.ndarray]:
    """(a_S, t_S): the unit axis in S the pad rocks about when its ``edge`` (-1 trailing, +1
    leading) rises, and the slide direction in S projected on the face, for the slide direction
    ``t_W`` in W (step 6: ``a_S = -edge (z_S x t_S)``)."""
    t_S = np.asarray(R_WS, float).T @ np.asarray(t_W, float)
    t_S = t_S - np.array([0.0, 0.0, t_S[2]])
    norm = np.linalg.norm(t_S)
    t_S = t_S / norm if norm > 1e-12 else np.array([1.0, 0.0, 0.0])
    a = -float(edge) * np.array([-t_S[1], t_S[0], 0.0])     # -edge (z x t_S)
    return a, t_S


@dataclasses.dataclass
class Excitation:
    """What the texture adds, sample by sample (the pure core's output; S frame, SI units)."""

    t: np.ndarray             # (N,) [s]
    u: np.ndarray             # (N,) gated edge rise (the oscillator's input) [m]
    x: np.ndarray             # (N,) pad edge displacement [m]
    theta: np.ndarray         # (N,) rock angle [rad]
    accel_S: np.ndarray       # (N, 3) added specific force [m/s^2]
    gyro_S: np.ndarray        # (N, 3) added angular rate [rad/s]
    axis_S: np.ndarray        # (N, 3) rock axis in S
    pressure_kPa: np.ndarray  # (N,) added pressure [kPa]


class TextureExcitation:
    """The whole model (steps 1-6) for one texture field, a slide direction along x and the
    barometer's gain ``kPa_per_N``. Streaming: :meth:`reset`, then :meth:`step` at the model
    rate; batch: :meth:`run` on a trajectory."""

    def __init__(self, field: TextureField, *, direction: float, kPa_per_N: float):
        self.field, self.params = field, field.params
        self.direction = 1.0 if direction >= 0 else -1.0
        self.kPa_per_N = float(kPa_per_N)
        self.dt = 1.0 / self.params.rate_hz
        self.osc = PadOscillator(self.params.fn_hz, self.params.zeta, self.dt)
        self.t_W = np.array([self.direction, 0.0, 0.0])

    def reset(self) -> None:
        self.osc.reset()

    def gate(self, force_N: float) -> float:
        return min(1.0, max(0.0, float(force_N) / self.params.force_ref_N))

    def step(self, p_WF, R_WS, force_N: float) -> tuple:
        """One model step: (u, x, theta, accel_S (3,), gyro_S (3,), axis_S (3,), dp_kPa)."""
        p = self.params
        h = float(self.field.edge_height(p_WF[0], p_WF[1], self.direction)[0])
        u = self.gate(force_N) * h
        x, xd, xdd = self.osc.step(u)
        a_S, _ = rock_axis_S(R_WS, self.t_W, p.edge)
        L = p.face_length_m
        accel = np.array([0.0, 0.0, 0.5 * xdd])
        gyro = (xd / L) * a_S
        dp = self.kPa_per_N * p.k_edge_N_per_m * x
        return u, x, x / L, accel, gyro, a_S, dp

    def run(self, t, p_WF, R_WS, force_N) -> Excitation:
        """Batch over a trajectory sampled at the model rate: t (N,) [s], p_WF (N, 3) [m],
        R_WS (N, 3, 3), force_N (N,) compressive normal force [N]. Starts from rest."""
        t = np.asarray(t, float)
        n = t.size
        p_WF = np.asarray(p_WF, float).reshape(n, 3)
        R_WS = np.asarray(R_WS, float).reshape(n, 3, 3)
        force = np.asarray(force_N, float).reshape(n)
        h = self.field.edge_height(p_WF[:, 0], p_WF[:, 1], self.direction)
        u = np.minimum(1.0, np.maximum(0.0, force / self.params.force_ref_N)) * h
        self.reset()
        xs = self.osc.run(u)
        L = self.params.face_length_m
        axes = rock_axes_S(R_WS, self.t_W, self.params.edge)
        accel = np.zeros((n, 3))
        accel[:, 2] = 0.5 * xs[:, 2]
        gyro = (xs[:, 1] / L)[:, None] * axes
        dp = self.kPa_per_N * self.params.k_edge_N_per_m * xs[:, 0]
        return Excitation(t, u, xs[:, 0], xs[:, 0] / L, accel, gyro, axes, dp)


def turn_field(m_S: np.ndarray, axis_S: np.ndarray, theta: float) -> np.ndarray:
    """The field ``m_S`` seen after the pad turns by a small ``theta`` [rad] about ``axis_S``:
    ``m - theta (a x m)`` (first order in theta)."""
    m = np.asarray(m_S, float)
    return m - float(theta) * _cross(axis_S, m)


# ----------------------------------------------------------------------------------------------
# The LeafSystem
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Digitiser:
    """How a channel re-digitises its sum: 16-bit (``lsb``, ``full_scale``) or an ADC
    (``kPa_per_count``, ``min_kPa``, ``max_kPa``)."""

    lsb: float = 0.0
    full_scale: float = 0.0
    kPa_per_count: float = 0.0
    min_kPa: float = 0.0
    max_kPa: float = 0.0

    def __call__(self, v):
        if self.lsb > 0:
            return quantise_int16(v, self.lsb, self.full_scale)
        c = np.clip(np.rint((np.asarray(v, float) - self.min_kPa) / self.kPa_per_count), 0,
                    round((self.max_kPa - self.min_kPa) / self.kPa_per_count))
        return self.min_kPa + c * self.kPa_per_count


class TextureExcitationSystem(LeafSystem):
    """Drake shell over :class:`TextureExcitation`, between the station's raw sensors and its
    exported ports.

    Inputs: ``accel_in`` (3,) [m/s^2, S], ``gyro_in`` (3,) [rad/s, S], ``mag_in`` (3,) [uT, S],
    ``pressure_in`` (1,) [kPa] (the raw sensor readings), ``X_WF`` and ``X_WS`` (abstract
    RigidTransform, true face and sensor poses in W), ``compression_N`` (1,) [N].
    Outputs: ``imu_accel_S``, ``imu_gyro_S``, ``imu_mag_S``, ``pressure_kPa`` (reading + the
    texture's contribution held at each sensor's rate, re-digitised) and ``texture_state`` (4,):
    [u (m), x (m), theta (rad), dp (kPa)] at the model rate.

    Discrete state: the oscillator [x, x', u_prev] and its outputs, updated every 1/rate_hz;
    the held contributions per sensor, updated at ``imu_rate_hz`` and ``baro_rate_hz`` (offset 0,
    like the sensors, so a held reading and its contribution change together).
    """

    def __init__(self, model: TextureExcitation, *, imu_rate_hz: float, baro_rate_hz: float,
                 mag_rate_hz: float, accel: Digitiser, gyro: Digitiser, mag: Digitiser,
                 baro: Digitiser):
        super().__init__()
        self.model = model
        self._dig = {"a": accel, "g": gyro, "m": mag, "p": baro}
        self._in = {n: self.DeclareVectorInputPort(n, k) for n, k in (
            ("accel_in", 3), ("gyro_in", 3), ("mag_in", 3), ("pressure_in", 1),
            ("compression_N", 1))}
        self._X_WF = self.DeclareAbstractInputPort("X_WF", AbstractValue.Make(RigidTransform()))
        self._X_WS = self.DeclareAbstractInputPort("X_WS", AbstractValue.Make(RigidTransform()))
        # osc: x, x', u_prev, u, theta, dp, a_n, axis(3)  (the last step's outputs)
        self._osc = self.DeclareDiscreteState(12)
        self._held_imu = self.DeclareDiscreteState(3 + 3)     # accel add, gyro add
        self._held_mag = self.DeclareDiscreteState(4)         # axis (3), theta
        self._held_baro = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(model.dt, 0.0, self._step_model)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / imu_rate_hz, 0.0, self._hold_imu)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / mag_rate_hz, 0.0, self._hold_mag)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / baro_rate_hz, 0.0, self._hold_baro)
        self.DeclareVectorOutputPort("imu_accel_S", 3, self._out_accel)
        self.DeclareVectorOutputPort("imu_gyro_S", 3, self._out_gyro)
        self.DeclareVectorOutputPort("imu_mag_S", 3, self._out_mag)
        self.DeclareVectorOutputPort("pressure_kPa", 1, self._out_baro)
        self.DeclareVectorOutputPort("texture_state", 4, self._out_state,
                                     prerequisites_of_calc={self.xd_ticket()})

    # -- updates ---------------------------------------------------------------------------
    def _step_model(self, context, discrete_state):
        s = context.get_discrete_state(self._osc).value()
        m, p = self.model, self.model.params
        X_WF = self._X_WF.Eval(context)
        R_WS = self._X_WS.Eval(context).rotation().matrix()
        force = float(self._in["compression_N"].Eval(context)[0])
        p_WF = X_WF.translation()
        h = float(m.field.edge_height(p_WF[0], p_WF[1], m.direction)[0])
        u = m.gate(force) * h
        # The oscillator's state is this system's discrete state: a pure step from it.
        x_new, xdd = m.osc.advance(s[0:2], s[2], u)
        x, xd = float(x_new[0]), float(x_new[1])
        a_S, _ = rock_axis_S(R_WS, m.t_W, p.edge)
        L = p.face_length_m
        dp = m.kPa_per_N * p.k_edge_N_per_m * x
        discrete_state.get_mutable_vector(self._osc).SetFromVector(
            [x, xd, u, u, x / L, dp, 0.5 * xdd, *a_S, xd / L, 0.0])

    def _hold_imu(self, context, discrete_state):
        s = context.get_discrete_state(self._osc).value()
        gyro = s[10] * s[7:10]
        discrete_state.get_mutable_vector(self._held_imu).SetFromVector(
            [0.0, 0.0, s[6], *gyro])

    def _hold_mag(self, context, discrete_state):
        s = context.get_discrete_state(self._osc).value()
        discrete_state.get_mutable_vector(self._held_mag).SetFromVector([*s[7:10], s[4]])

    def _hold_baro(self, context, discrete_state):
        s = context.get_discrete_state(self._osc).value()
        discrete_state.get_mutable_vector(self._held_baro).SetFromVector([s[5]])

    # -- outputs ---------------------------------------------------------------------------
    def _out_accel(self, context, output: BasicVector):
        add = context.get_discrete_state(self._held_imu).value()[:3]
        output.SetFromVector(self._dig["a"](self._in["accel_in"].Eval(context) + add))

    def _out_gyro(self, context, output: BasicVector):
        add = context.get_discrete_state(self._held_imu).value()[3:]
        output.SetFromVector(self._dig["g"](self._in["gyro_in"].Eval(context) + add))

    def _out_mag(self, context, output: BasicVector):
        h = context.get_discrete_state(self._held_mag).value()
        m = self._in["mag_in"].Eval(context)
        if not np.any(h[:3]):
            output.SetFromVector(m)
            return
        output.SetFromVector(self._dig["m"](turn_field(m, h[:3], h[3])))

    def _out_baro(self, context, output: BasicVector):
        add = context.get_discrete_state(self._held_baro).value()[0]
        output.SetFromVector(np.atleast_1d(
            self._dig["p"](self._in["pressure_in"].Eval(context)[0] + add)))

    def _out_state(self, context, output: BasicVector):
        s = context.get_discrete_state(self._osc).value()
        output.SetFromVector([s[3], s[0], s[4], s[5]])


def R_WS_on_surface(n_W) -> np.ndarray:
    """The pad's orientation R_WS lying flat on a surface of outward normal ``n_W`` ((3,) or
    (N, 3)) with the end effector pointing down at zero yaw (x_S = x_W, y_S = y_W, z_S = z_W
    when flat): the smallest rotation taking z_W to n_W (Rodrigues)."""
    return rotation_between([0.0, 0.0, 1.0], n_W)


def synthetic_slide(texture: Texture, surface, scenario, *, speed_m_s: float, seed: int,
                    x_start: float, x_end: float, y0: float = 0.0,
                    params: ExcitationParams = ExcitationParams(), lead_s: float = 0.5,
                    force_N: float = 1.0):
    """One slide of the pad's face along the truth ``surface`` at y = y0 (+ a seeded lateral
    offset up to +-2 mm) from x_start to x_end at arc speed ``speed_m_s`` (with a seeded 3 %
    servo ripple), the pad aligned with the surface, normal force ``force_N`` +- 15 % (default
    1 N); the excitation
    model on that trajectory and the station's own sensor models (palpate.systems.sensors, the
    scenario's noise, bias, range, LSB and rates, seeded by ``seed``).

    The pure-core substitute for the full diagram used to evaluate the classifier over many
    runs (docs/texture.md). Returns a :class:`palpate.systems.slide_streams.SlideStreams`.
    """
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, STREAM_TEXTURE, 1])
    y_line = float(y0) + rng.uniform(-0.002, 0.002)
    direction = 1.0 if x_end >= x_start else -1.0
    lo, hi = sorted((float(x_start), float(x_end)))
    field = TextureField(texture, surface, x_range=(lo - 0.02, hi + 0.02), y0=y_line,
                         params=params, seed=seed)
    model = TextureExcitation(field, direction=direction, kPa_per_N=scenario.barometer.kPa_per_N)
    dt = model.dt
    s0, s1 = field.s_of_x(x_start), field.s_of_x(x_end)
    length = abs(float(s1 - s0))
    duration = length / speed_m_s
    t = np.arange(0.0, lead_s + duration + lead_s, dt)
    f_r, ph = rng.uniform(0.5, 2.0), rng.uniform(0, 2 * np.pi)
    tau = np.clip(t - lead_s, 0.0, duration)
    moving = (t >= lead_s) & (t <= lead_s + duration)
    ripple = 0.03 * speed_m_s / (2 * np.pi * f_r) * (np.sin(2 * np.pi * f_r * tau + ph)
                                                      - np.sin(ph))
    s = s0 + direction * (speed_m_s * tau + np.where(moving, ripple, ripple[-1] * (t > lead_s)))
    x = np.interp(s, field._s, field._x)
    y = np.full_like(x, y_line)
    z = surface.height(x, y)
    p_WF = np.column_stack([x, y, z])
    n_W = np.atleast_2d(surface.normal(x, y))
    if n_W.shape[0] != x.size:
        n_W = n_W.T
    R = R_WS_on_surface(n_W)
    fa, fp = rng.uniform(0.2, 1.0), rng.uniform(0, 2 * np.pi)
    force = float(force_N) * (1.0 + 0.15 * np.sin(2 * np.pi * fa * t + fp))
    ex = model.run(t, p_WF, R, force)
    # Truth of the rigid-body sensors: gravity's specific force and the slow tilt rate.
    g = np.array([0.0, 0.0, 9.80665])
    tilt = np.arctan2(n_W[:, 0], n_W[:, 2])        # rotation about y_W taking z to n
    w_y = np.gradient(tilt, dt)
    # Sample at the sensors' rates (their sample instants are on the model's step grid).
    acc_m = ThreeAxisModel.from_config(scenario.accelerometer, seed=seed, stream=STREAM_ACCEL)
    gyr_m = ThreeAxisModel.from_config(scenario.gyroscope, seed=seed, stream=STREAM_GYRO)
    mg = scenario.magnetometer
    mag_m = ThreeAxisModel(full_scale=mg.full_scale, lsb=mg.lsb, noise_density=mg.noise_density,
                           bias_std=0.0, rate_hz=mg.rate_hz, seed=seed, stream=STREAM_MAG,
                           offset=mg.hard_iron_uT)
    B_W = earth_field_W(mg.field_uT, mg.inclination_deg, mg.north_heading_deg)
    imu_step = max(1, int(round(params.rate_hz / scenario.accelerometer.rate_hz)))
    ki = np.arange(0, t.size, imu_step)
    accel, gyro, mag = [], [], []
    for k, i in enumerate(ki):
        accel.append(acc_m.sample(R[i].T @ g + ex.accel_S[i], k))
        gyro.append(gyr_m.sample(R[i].T @ np.array([0.0, w_y[i], 0.0]) + ex.gyro_S[i], k))
        mag.append(mag_m.sample(turn_field(field_in_sensor(R[i], B_W), ex.axis_S[i],
                                           ex.theta[i]), k))
    baro = BarometerModel.from_config(scenario.barometer, seed=seed)
    assert baro.stream == STREAM_BARO
    baro_step = max(1, int(round(params.rate_hz / scenario.barometer.rate_hz)))
    kb = np.arange(0, t.size, baro_step)
    base = baro.baseline_kPa
    pressure = []
    for k, i in enumerate(kb):
        pressure.append(baro.sample(force[i] + ex.pressure_kPa[i] / baro.kPa_per_N, base, k))
        base = baro.step(base, k)
    # The end effector points down (x_E = -z_W) at zero yaw: p_WE = p_WF - R_WE P_EF.

    R_WE = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    p_WE = p_WF[ki] - R_WE @ np.asarray(P_EF, float)
    return SlideStreams(t_imu=t[ki], accel_S=np.asarray(accel), gyro_S=np.asarray(gyro),
                        mag_S=np.asarray(mag), t_baro=t[kb], pressure_kPa=np.asarray(pressure),
                        window=(lead_s + 0.1, lead_s + duration - 0.1), speed_m_s=speed_m_s,
                        p_WE=p_WE)


def digitisers_from_scenario(scenario) -> dict[str, Digitiser]:
    """The four channels' digitisers from a palpate Scenario (same ranges and LSBs as the
    station's sensors)."""
    b = scenario.barometer
    return {
        "accel": Digitiser(lsb=scenario.accelerometer.lsb,
                           full_scale=scenario.accelerometer.full_scale),
        "gyro": Digitiser(lsb=scenario.gyroscope.lsb, full_scale=scenario.gyroscope.full_scale),
        "mag": Digitiser(lsb=scenario.magnetometer.lsb,
                         full_scale=scenario.magnetometer.full_scale),
        "baro": Digitiser(kPa_per_count=(b.max_kPa - b.min_kPa) / ((1 << b.bits) - 1),
                          min_kPa=b.min_kPa, max_kPa=b.max_kPa),
    }


__all__ = [
    "Digitiser", "Excitation", "ExcitationParams", "PadOscillator", "R_WS_on_surface",
    "TEXTURES", "TEXTURE_NAMES", "Texture", "TextureExcitation", "TextureExcitationSystem",
    "TextureField", "bump_layout", "texture_height", "digitisers_from_scenario", "get_texture",
    "grating_harmonics", "rock_axes_S", "rock_axis_S", "synthetic_slide", "turn_field",
    "STREAM_TEXTURE",
]
