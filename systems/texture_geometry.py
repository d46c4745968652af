"""Textures A-D and their profile laid on a surface (thesis 5.3, figure 5.120): the pure
geometry the texture excitation model (:mod:`palpate.systems.texture`) reads.

Frames W (base, z up) and F (the pad's face centre), SI units. Steps 1-4 of the model in
:mod:`palpate.systems.texture`: :class:`Texture` (the four prints: grating spacing, ridge
profile, bump layout), :func:`texture_height` (the profile along the arc length ``s`` and
across ``y``), :func:`grating_harmonics` (the edge band's Gaussian window applied harmonic by
harmonic), and :class:`TextureField` (a texture printed on a truth surface: arc length of the
profile at ``y0``, the seeded micro-roughness, the height under the pad's riding edge).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.special import ndtr

from palpate.errors import input_error
from palpate.models.tactile_module import PAD_SIZE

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
    excitation model (:class:`TextureField`) and the printable plates (palpate.app.plates)."""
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
    return ndtr(x)


# ----------------------------------------------------------------------------------------------
# The texture laid on a surface
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ExcitationParams:
    """Parameters of the excitation model (module docstring, steps 2-6)."""

    # Gaussian std of the edge band's contact along the slide [m].
    sigma_c_m: float = 0.2e-3
    # Face length along the slide L and width W [m]: the pad's face (models/tactile_module.py
    # PAD_SIZE along x_S and y_S, 24 mm each).
    face_length_m: float = PAD_SIZE[0]
    face_width_m: float = PAD_SIZE[1]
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


__all__ = ["ExcitationParams", "STREAM_TEXTURE", "TEXTURES", "TEXTURE_NAMES", "Texture",
           "TextureField", "bump_layout", "get_texture", "grating_harmonics", "texture_height"]
