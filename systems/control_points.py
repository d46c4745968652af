"""Control point between two contacts (thesis section 4.2), vectorised, with the rules it leaves
out.

Frames: every point and normal is in W (the arm's ``base_link`` frame, x forward, z up), metres.

The thesis construction for contacts (o_i, n_i) and (o_j, n_j), planes P_i = {p : n_i.(p - o_i) = 0}
and P_j likewise:

1. project o_i onto P_j: o'_i = o_i - ((o_i - o_j).n_j) n_j            (eqs. 4.1-4.4);
2. rotate the tangent v_j about n_j onto phi_j = o'_i - o_j (it stays in P_j)  (eq. 4.5);
3. intersect the line o_j + s phi_j with P_i: the point t_i                  (eqs. 4.6-4.10);
4. rotate v_i onto phi_i = t_i - o_i (eq. 4.11) and take the control point as the intersection of
   the two tangent lines (o_i, phi_i) and (o_j, phi_j)                        (eqs. 4.12-4.23).

Both tangent lines pass through t_i, so in exact arithmetic the line-line step returns t_i itself:
``c_ij = o_j + s phi_j`` with ``s = n_i.(o_i - o_j) / n_i.phi_j``. It lies on the line where P_i
and P_j meet. :func:`line_line_closest` implements eqs. 4.12-4.23 as written and the tests check
that it agrees.

What the thesis leaves out, each a documented rule (the returned ``rule`` code says which fired):

- ``DUPLICATE``: |o_i - o_j| < ``duplicate_tol_m``: the control point is the midpoint (= o_i).
- ``PARALLEL``: the angle between n_i and n_j is below ``parallel_tol_rad`` (or n_i.phi_j is
  numerically zero): the planes meet far away or nowhere; the control point is the midpoint of
  the chord, which makes the quadratic edge the straight chord (the flat-surface answer).
- ``DEGENERATE``: o_i lies on the normal line of o_j (phi_j ~ 0), no direction: the midpoint.
- ``OUTSIDE_CHORD`` (guard): the intersection projects onto the chord line outside the segment
  [o_i, o_j] (parameter outside [0, 1]): a noisy normal turned the tangents the wrong way; the
  midpoint.
- ``FAR_FROM_CHORD`` (guard): the intersection lies farther from the chord line than
  ``max_rise_ratio`` times the chord length. On a circular arc the tangent intersection sits at
  ``tan(alpha) / 2`` chord lengths from the chord (alpha = half the turn between the normals), so
  the default 0.5 accepts turns up to 90 degrees; beyond that the midpoint.

``guard=False`` is the literal thesis rule: only DUPLICATE and exactly parallel (n_i.phi_j = 0,
where the intersection does not exist) fall back to the midpoint. It is kept for the benchmark:
with 3 degree normal noise it puts control points tens of millimetres off the surface.
"""

from __future__ import annotations

import numpy as np

from palpate.systems.estimation_methods import MIDDLE_RULES  # noqa: F401  (re-exported)

INTERSECTION = 0
DUPLICATE = 1
PARALLEL = 2
DEGENERATE = 3
OUTSIDE_CHORD = 4
FAR_FROM_CHORD = 5

RULE_NAMES = {
    INTERSECTION: "intersection",
    DUPLICATE: "duplicate",
    PARALLEL: "parallel",
    DEGENERATE: "degenerate",
    OUTSIDE_CHORD: "outside_chord",
    FAR_FROM_CHORD: "far_from_chord",
}

#: Contacts closer than this are the same point [m] (well below the arm's 0.088 deg/tick resolution
#: at 0.3 m reach, about 0.46 mm).
DUPLICATE_TOL_M = 1e-6
#: Normals closer than this are parallel [rad] (0.057 deg; on a 50 mm chord the midpoint is then
#: within 50 mm * 1e-3 / 4 = 12.5 um of the tangent intersection).
PARALLEL_TOL_RAD = 1e-3
#: Largest accepted distance of the intersection from the chord line, in chord lengths.
MAX_RISE_RATIO = 0.5


def control_points(o_i, n_i, o_j, n_j, *, guard: bool = True,
                   duplicate_tol_m: float = DUPLICATE_TOL_M,
                   parallel_tol_rad: float = PARALLEL_TOL_RAD,
                   max_rise_ratio: float = MAX_RISE_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """Control points c_ij between contacts i and j (thesis 4.2), for arrays of pairs.

    Args:
        o_i, o_j: contact positions in W [m], shape (..., 3).
        n_i, n_j: outward unit normals in W, shape (..., 3).
        guard: apply the OUTSIDE_CHORD / FAR_FROM_CHORD / near-parallel rules (module docstring);
            False is the literal thesis rule.
        duplicate_tol_m, parallel_tol_rad, max_rise_ratio: thresholds of the rules.

    Returns:
        (c, rule): control points in W [m], shape (..., 3), and the rule code per pair (int8).
    """
    o_i, n_i, o_j, n_j = (np.asarray(a, dtype=float) for a in (o_i, n_i, o_j, n_j))
    shape = np.broadcast_shapes(o_i.shape, n_i.shape, o_j.shape, n_j.shape)
    o_i, n_i, o_j, n_j = (np.broadcast_to(a, shape) for a in (o_i, n_i, o_j, n_j))
    d = o_i - o_j                                        # gamma_i, eq. 4.1
    dist = np.einsum("...k,...k->...", d, n_j)           # eq. 4.3
    phi = d - dist[..., None] * n_j                      # o'_i - o_j, eq. 4.4
    num = np.einsum("...k,...k->...", n_i, d)
    den = np.einsum("...k,...k->...", n_i, phi)
    chord2 = np.einsum("...k,...k->...", d, d)
    chord = np.sqrt(chord2)
    phi_norm = np.linalg.norm(phi, axis=-1)
    mid = 0.5 * (o_i + o_j)

    rule = np.full(shape[:-1], INTERSECTION, dtype=np.int8)
    duplicate = chord < duplicate_tol_m
    # |den| <= tiny * |phi| means the line along phi_j runs parallel to P_i.
    tiny = 1e-12
    exactly_parallel = np.abs(den) <= tiny * np.maximum(phi_norm, tiny)
    degenerate = ~duplicate & (phi_norm <= 1e-9 * np.maximum(chord, tiny))
    if guard:
        cos_nn = np.clip(np.einsum("...k,...k->...", n_i, n_j), -1.0, 1.0)
        near_parallel = np.arccos(cos_nn) < parallel_tol_rad
    else:
        near_parallel = np.zeros(shape[:-1], dtype=bool)
    parallel = ~duplicate & ~degenerate & (exactly_parallel | near_parallel)
    ok = ~(duplicate | degenerate | parallel)

    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(ok, num / np.where(ok, den, 1.0), 0.0)
    c = o_j + s[..., None] * phi                         # t_i, eqs. 4.6-4.10

    if guard:
        safe2 = np.where(chord2 > 0, chord2, 1.0)
        tau = np.einsum("...k,...k->...", c - o_i, o_j - o_i) / safe2
        foot = o_i + tau[..., None] * (o_j - o_i)
        rise = np.linalg.norm(c - foot, axis=-1)
        outside = ok & ((tau < 0.0) | (tau > 1.0))
        far = ok & ~outside & (rise > max_rise_ratio * chord)
        rule[outside] = OUTSIDE_CHORD
        rule[far] = FAR_FROM_CHORD
        ok = ok & ~outside & ~far
    rule[duplicate] = DUPLICATE
    rule[parallel] = PARALLEL
    rule[degenerate] = DEGENERATE
    c = np.where(ok[..., None], c, mid)
    return c, rule


def control_point(o_i, n_i, o_j, n_j, **kwargs) -> tuple[np.ndarray, str]:
    """One control point c_ij (W, metres) and the name of the rule that produced it."""
    c, rule = control_points(o_i, n_i, o_j, n_j, **kwargs)
    return c, RULE_NAMES[int(rule)]


def line_line_closest(o_i, o_l, o_j, o_k) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of line a (o_i -> o_l) and line b (o_j -> o_k), thesis eqs. 4.12-4.23.

    With d_mnop = (o_m - o_n).(o_o - o_p) (eq. 4.20):
    mu_a = (d_ijkj d_kjli - d_ijli d_kjkj) / (d_lili d_kjkj - d_kjli^2)  (eq. 4.22) and
    mu_b = (d_ijkj + mu_a d_kjli) / d_kjkj                               (eq. 4.23).
    (The thesis prints ``d_kqli`` and ``d_4343``; read as d_kjli and d_kjkj, the only indices the
    derivation 4.16-4.19 can produce.) Returns (p_a, p_b), points in W [m]; for intersecting lines
    they coincide. Raises ValueError for parallel lines (zero denominator).
    """
    o_i, o_l, o_j, o_k = (np.asarray(a, dtype=float) for a in (o_i, o_l, o_j, o_k))

    def dd(m, n, o, p):
        return float(np.dot(m - n, o - p))

    d_ijkj = dd(o_i, o_j, o_k, o_j)
    d_kjli = dd(o_k, o_j, o_l, o_i)
    d_ijli = dd(o_i, o_j, o_l, o_i)
    d_kjkj = dd(o_k, o_j, o_k, o_j)
    d_lili = dd(o_l, o_i, o_l, o_i)
    den = d_lili * d_kjkj - d_kjli * d_kjli
    if abs(den) <= 1e-15 * max(d_lili * d_kjkj, 1e-300):
        raise ValueError("line_line_closest: the lines are parallel; no unique closest points")
    mu_a = (d_ijkj * d_kjli - d_ijli * d_kjkj) / den
    mu_b = (d_ijkj + mu_a * d_kjli) / d_kjkj
    return o_i + mu_a * (o_l - o_i), o_j + mu_b * (o_k - o_j)





def middle_candidates(c_ij, c_jk, c_lk, c_il, c_jl, c_ik) -> np.ndarray:
    """The four mid control point candidates of thesis 4.3, shape (..., 4, 3), in W [m].

    Contacts i, j, k, l go round the patch. Method 1: mean of c_il and c_jk; method 2: mean of
    c_ij and c_lk; method 3: the control point of the diagonal j-l; method 4: of the diagonal i-k.
    """
    return np.stack([0.5 * (np.asarray(c_il) + c_jk), 0.5 * (np.asarray(c_ij) + c_lk),
                     np.asarray(c_jl, dtype=float), np.asarray(c_ik, dtype=float)], axis=-2)


def select_middle(candidates: np.ndarray, rule: str, up_W=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pick the mid control point: ``m1``..``m4`` (thesis 4.3 list) or ``highest``.

    ``highest`` takes the candidate highest along the approach axis ``up_W`` (z_W by default),
    the thesis's conservative choice. ``candidates`` as from :func:`middle_candidates`.
    """
    if rule not in MIDDLE_RULES:
        raise ValueError(f"middle rule {rule!r} is not one of {MIDDLE_RULES}")
    if rule == "highest":
        h = candidates @ np.asarray(up_W, dtype=float)
        pick = np.argmax(h, axis=-1)
        return np.take_along_axis(candidates, pick[..., None, None], axis=-2)[..., 0, :]
    return candidates[..., int(rule[1]) - 1, :]
