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
sum at the sensors' own rates and re-digitises it like the chips.
"""

from __future__ import annotations

import dataclasses
import math
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from palpate.errors import input_error
from palpate.systems.sensors import quantise_int16

STREAM_TEXTURE = 11
"""Random stream of the texture model's micro-roughness (independent of the sensors' streams)."""


# ----------------------------------------------------------------------------------------------
# Textures
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Texture:
    """One printed texture (lengths in metres, along the surface).

    kind ``"grating"``: ridges of height ``depth_m`` and width ``duty * spacing_m`` every
    ``spacing_m``, lines along y. kind ``"bumps"`` (3D): Gaussian bumps of height ``depth_m`` and
    std ``bump_sigma_m`` on a square lattice of pitch ``spacing_m`` whose points are jittered
    uniformly by +-``jitter_m`` in both directions (fixed by ``layout_seed``: the print itself).
    ``edge_round_m``: std of the print's rounding of ridge edges.
    """

    name: str
    kind: str
    spacing_m: float
    depth_m: float
    duty: float = 0.5
    bump_sigma_m: float = 0.0
    jitter_m: float = 0.0
    layout_seed: int = 0
    edge_round_m: float = 0.1e-3

    @property
    def spatial_frequency_per_m(self) -> float:
        """The grating's fundamental spatial frequency 1 / spacing [1/m] (A: its lattice's)."""
        return 1.0 / self.spacing_m


#: The four textures of thesis figure 5.120 (spacings chosen like the thesis's prints: B the
#: widest, D the narrowest line spacing; A a 3D texture of jittered bumps, 0.5 mm high on a
#: 1.6 mm lattice). Grating depth 0.3 mm (a few 3D-printer layers).
TEXTURES: dict[str, Texture] = {
    "A": Texture("A", "bumps", spacing_m=1.6e-3, depth_m=0.5e-3, bump_sigma_m=0.35e-3,
                 jitter_m=0.5e-3, layout_seed=5),
    "B": Texture("B", "grating", spacing_m=3.0e-3, depth_m=0.3e-3),
    "C": Texture("C", "grating", spacing_m=2.0e-3, depth_m=0.3e-3),
    "D": Texture("D", "grating", spacing_m=1.25e-3, depth_m=0.3e-3),
}
TEXTURE_NAMES = tuple(TEXTURES)


def get_texture(name: str, *, where: str = "--texture") -> Texture:
    """The texture called ``name`` (A, B, C or D; case-insensitive) or an InputError."""
    key = str(name).strip().upper()
    if key not in TEXTURES:
        raise input_error(f"no texture named {name!r}", where=where,
                          fix="choose one of " + ", ".join(TEXTURE_NAMES))
    return TEXTURES[key]


def grating_harmonics(texture: Texture, sigma_c: float, *, tol: float = 1e-4):
    """Fourier series of a grating seen through a Gaussian window of std ``sigma_c`` [m].

    Returns (mean [m], n (K,), amplitude_n (K,) [m]) with
    ``h(s) = mean + sum_n a_n cos(2 pi n s / lambda)``; ``a_n = 2 d sin(pi n duty) / (pi n)``
    times the window's gain ``exp(-(2 pi n sigma / lambda)^2 / 2)``, ``sigma^2 = sigma_c^2 +
    edge_round^2``; harmonics below ``tol * d`` are dropped.
    """
    lam, d, duty = texture.spacing_m, texture.depth_m, texture.duty
    sigma2 = sigma_c ** 2 + texture.edge_round_m ** 2
    n = np.arange(1, 200)
    gain = np.exp(-0.5 * (2 * np.pi * n / lam) ** 2 * sigma2)
    a = 2 * d * np.sin(np.pi * n * duty) / (np.pi * n) * gain
    keep = np.abs(a) > tol * d
    return d * duty, n[keep].astype(float), a[keep]


def bump_layout(texture: Texture, s_range: tuple[float, float],
                y_range: tuple[float, float]) -> np.ndarray:
    """Bump centres (K, 2) [m] in (s, y) of a bump texture over the given ranges (the lattice is
    anchored at s = y = 0; the jitter of lattice point (i, j) depends on the layout seed and
    (i, j) only, so any window of the same print has the same bumps)."""
    p = texture.spacing_m
    i0, i1 = math.floor(s_range[0] / p) - 1, math.ceil(s_range[1] / p) + 1
    j0, j1 = math.floor(y_range[0] / p) - 1, math.ceil(y_range[1] / p) + 1
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    out = np.empty((ii.size, 2))
    for k, (i, j) in enumerate(zip(ii, jj)):
        rng = np.random.default_rng([texture.layout_seed, int(i) & 0xFFFFFFFF,
                                     int(j) & 0xFFFFFFFF])
        out[k] = (i * p, j * p) + rng.uniform(-texture.jitter_m, texture.jitter_m, 2)
    return out


def texture_height(texture: Texture, s, y) -> np.ndarray:
    """Height of the printed texture itself [m] above its base at texture coordinates s (along
    the slide) and y (along the lines) [m]: what a printer makes (no contact window). Grating:
    ridges of width ``duty * spacing`` centred at s = n * spacing, edges rounded by a Gaussian of
    std ``edge_round_m``; bumps: Gaussian bumps of height ``depth_m`` and std ``bump_sigma_m`` at
    :func:`bump_layout`'s centres (summed where they overlap). The same parameters drive the
    excitation model (:class:`TextureField`) and the printable plates (palpate.plates)."""
    s = np.asarray(s, float)
    y = np.broadcast_to(np.asarray(y, float), s.shape)
    if texture.kind == "grating":
        lam = texture.spacing_m
        u = s - lam * np.round(s / lam)                     # offset from the nearest ridge centre
        half = 0.5 * texture.duty * lam
        r = texture.edge_round_m
        if r <= 0:
            return np.where(np.abs(u) <= half, texture.depth_m, 0.0)
        return texture.depth_m * (_ndtr((u + half) / r) - _ndtr((u - half) / r))
    if texture.kind == "bumps":
        sig = texture.bump_sigma_m
        b = bump_layout(texture, (float(s.min()), float(s.max())), (float(y.min()),
                                                                      float(y.max())))
        h = np.zeros(s.shape)
        reach = 5 * sig
        for bs, by in b:
            near = (np.abs(s - bs) < reach) & (np.abs(y - by) < reach)
            if np.any(near):
                h[near] += texture.depth_m * np.exp(
                    -0.5 * ((s[near] - bs) ** 2 + (y[near] - by) ** 2) / sig ** 2)
        return h
    raise ValueError(f"texture kind {texture.kind!r} is not grating or bumps")


def _ndtr(x):
    from scipy.special import ndtr

    return ndtr(x)


# ----------------------------------------------------------------------------------------------
# The texture laid on a surface
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ExcitationParams:
    """Parameters of the excitation model (module docstring, steps 2-6)."""

    # Gaussian std of the edge band's contact along the slide [m].
    sigma_c_m: float = 0.2e-3
    # Face length along the slide L and width W [m] (the pad's 24 mm face).
    face_length_m: float = 0.024
    face_width_m: float = 0.024
    # Which edge rides the texture: -1 the trailing edge, +1 the leading edge.
    edge: int = -1
    # RMS of the seeded micro-roughness [m].
    roughness_m: float = 0.01e-3
    # Normal force at which the edge follows the texture fully [N].
    force_ref_N: float = 0.3
    # Pad heave/rock mode: natural frequency [Hz] and damping ratio [-].
    fn_hz: float = 60.0
    zeta: float = 0.6
    # Edge-band contact stiffness [N/m] (pressure change per edge rise, with the barometer gain).
    k_edge_N_per_m: float = 1000.0
    # Internal rate of the pad oscillator [Hz].
    rate_hz: float = 500.0


class TextureField:
    """A :class:`Texture` printed on ``surface`` (a palpate.models.surfaces Surface) over
    x in ``x_range`` [m] of W, with grating lines along y; the texture coordinate s is the arc
    length of the surface's profile at y = ``y0`` from x_range[0].

    :meth:`edge_height` is the contact-filtered texture height under an edge band (step 2), plus
    the seeded micro-roughness (step 3) when ``seed`` is given.
    """

    def __init__(self, texture: Texture, surface, *, x_range: tuple[float, float], y0: float,
                 params: ExcitationParams = ExcitationParams(), seed: int | None = None,
                 n_table: int = 2001):
        self.texture, self.params, self.y0 = texture, params, float(y0)
        self.x_range = (float(x_range[0]), float(x_range[1]))
        x = np.linspace(*self.x_range, n_table)
        zx, _ = surface.gradient(x, np.full_like(x, self.y0))
        ds = np.sqrt(1.0 + np.asarray(zx, float) ** 2)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(x))])
        self._x, self._s = x, s
        self.s_range = (0.0, float(s[-1]))
        if texture.kind == "grating":
            self._mean, self._n, self._a = grating_harmonics(texture, params.sigma_c_m)
        elif texture.kind == "bumps":
            half = params.face_width_m / 2 + 4 * texture.spacing_m
            self._bumps = bump_layout(texture, (-0.02, self.s_range[1] + 0.02),
                                      (self.y0 - half, self.y0 + half))
            order = np.argsort(self._bumps[:, 0])
            self._bumps = self._bumps[order]
        else:
            raise ValueError(f"texture kind {texture.kind!r} is not grating or bumps")
        self._rough = None
        if seed is not None and params.roughness_m > 0:
            rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, STREAM_TEXTURE])
            m = 64
            k = rng.uniform(200.0, 3000.0, m)           # spatial frequencies [1/m]
            phase = rng.uniform(0, 2 * np.pi, m)
            amp = params.roughness_m * math.sqrt(2.0 / m) * np.ones(m)
            self._rough = (k, phase, amp)

    def s_of_x(self, x) -> np.ndarray:
        """Texture coordinate s [m] (arc length along the surface) at plan positions x [m]."""
        return np.interp(np.asarray(x, float), self._x, self._s)

    def profile(self, s, y=None) -> np.ndarray:
        """Edge-band height of the texture [m] at texture coordinates s (array) with the band
        centred at lateral positions y (default y0); zero outside the printed range."""
        s = np.atleast_1d(np.asarray(s, float))
        y = np.full_like(s, self.y0) if y is None else np.broadcast_to(
            np.asarray(y, float), s.shape)
        t, p = self.texture, self.params
        if t.kind == "grating":
            h = self._mean + np.cos(2 * np.pi * np.outer(s, self._n) / t.spacing_m) @ self._a
        else:
            sb2 = t.bump_sigma_m ** 2
            sx = math.sqrt(sb2 + p.sigma_c_m ** 2 + t.edge_round_m ** 2)
            # Peak of a bump after the 1-D window along s, then its mean over the band's width.
            peak = t.depth_m * t.bump_sigma_m / sx
            w = p.face_width_m
            h = np.zeros_like(s)
            bs = self._bumps[:, 0]
            reach = 5 * sx
            lo = np.searchsorted(bs, s - reach)
            hi = np.searchsorted(bs, s + reach)
            for k in range(s.size):
                b = self._bumps[lo[k]:hi[k]]
                if b.size == 0:
                    continue
                across = (_ndtr((y[k] + w / 2 - b[:, 1]) / t.bump_sigma_m)
                          - _ndtr((y[k] - w / 2 - b[:, 1]) / t.bump_sigma_m))
                across *= t.bump_sigma_m * math.sqrt(2 * math.pi) / w
                h[k] = np.sum(peak * across * np.exp(-0.5 * ((s[k] - b[:, 0]) / sx) ** 2))
        if self._rough is not None:
            k, phase, amp = self._rough
            h = h + np.cos(2 * np.pi * np.outer(s, k) + phase) @ amp
        inside = (s >= self.s_range[0]) & (s <= self.s_range[1])
        return np.where(inside, h, 0.0)

    def edge_height(self, x_F, y_F, direction: float) -> np.ndarray:
        """Height [m] under the riding edge for the face centre at plan position (x_F, y_F) [m]
        sliding toward ``sign(direction)`` along x: the edge sits ``edge * L / 2`` along the
        surface from the face centre in the sliding direction."""
        d = 1.0 if direction >= 0 else -1.0
        s_edge = self.s_of_x(x_F) + self.params.edge * d * self.params.face_length_m / 2
        return self.profile(s_edge, y_F)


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
        from scipy.linalg import expm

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
        from scipy.signal import lfilter, ss2tf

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
    n = np.asarray(n_W, float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    v = np.stack([-n[..., 1], n[..., 0], np.zeros(n.shape[:-1])], axis=-1)   # z x n
    c = n[..., 2]
    K = np.zeros(n.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return np.eye(3) + K + (K @ K) / (1.0 + c)[..., None, None]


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
    runs (docs/texture.md). Returns a :class:`palpate.systems.texture_features.SlideStreams`.
    """
    from palpate.systems.sensors import (STREAM_ACCEL, STREAM_BARO, STREAM_GYRO, STREAM_MAG,
                                         BarometerModel, ThreeAxisModel, earth_field_W,
                                         field_in_sensor)
    from palpate.systems.texture_features import SlideStreams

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
    from palpate.models.tactile_module import P_EF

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
]
