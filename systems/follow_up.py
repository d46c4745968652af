"""Follow-up probes (issue 33): a second probe where the first could not feel what lies under
its 24 mm face.

After the grid (and within adaptive surveys) the contacts so far are searched for doubt:

- **a contact that is not** ``ok`` (``bridged``: its face rests on high points of a relief
  finer than itself; ``edge``: it hangs over an edge or sits in the pad's tilt stop), labelled
  by :func:`palpate.systems.contact_quality.classify_contacts` on what the survey has so far;
- **neighbours that disagree beyond their std**: two contacts within ``neighbour_factor`` grid
  spacings whose heights and slopes are not consistent with a smooth surface between them. The
  test is the trapezoid rule along the segment i -> j (frame W): a smooth surface has
  ``z_j - z_i = (g_i + g_j) / 2 . (p_j - p_i)_xy`` up to ``|d|^3 z''' / 12`` (g the horizontal
  gradient ``-n_xy / n_z`` of each contact's normal), so a curved but smooth top passes and a
  step, groove or ridge between them does not. The residual is compared with the pair's 1-sigma
  ``sqrt(s_i^2 + s_j^2 + (|d| slope_sigma)^2)`` (s: ``height_sigma_m`` plus the class's extra
  height noise, :data:`palpate.systems.contact_quality.CLASS_NOISE`).

Each doubt proposes one target (x, y in W, and a pad pitch): a non-ok contact's probe shifted by
``shift_fraction`` of the pad's half width towards the neighbour it disagrees with most, beyond
the threshold or not (without neighbours down its own slope, else away from the arm); a pair's
doubt at the point of the segment where their tangent planes meet (the midpoint when they are
parallel, e.g. both sides of a step). Where the feature is narrower than the pad (a ``bridged``
contact, or a pair closer than the pad's width) and it lies along the arm's radial direction,
the proposal is **pitched**: the wrist (joint4) tilts the face by ``pitch_rad`` about the
horizontal axis across the radius, and the face centre is moved back by the half width so that
the face's low edge reaches in at the doubtful place.
A 4-DOF arm pitches only in its radial plane, so a feature running along
the radius is resolved by shifts alone.

Proposals closer than ``min_separation_m`` to a probe already issued (or an earlier proposal)
are merged; the rest are ranked by their doubt (residual over sigma; a class doubt counts as
``class_score`` plus its worst pair's), ties broken by position, so the same contacts always
give the same targets. The first ``budget`` that the ``reachable(x, y, pitch)`` predicate
accepts (at their pitch, else untilted) are returned; one that no pitch reaches is dropped with
a sentence saying so.

Pure numpy (no Drake). Frames: W base (x forward, z up), metres, radians.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from palpate.checks import check_nonnegative, check_positive
from palpate.models.tactile_module import PAD_SIZE
from palpate.systems.contact_quality import CLASS_NOISE, classify_contacts, grid_spacing

Reachable = Callable[[float, float, float], "str | None"]
"""``reachable(x, y, pitch) -> None`` when a probe of the face at (x, y) [m, W] with the pad
pitched by ``pitch`` [rad] passes the probe checks, else the reason (a sentence)."""


@dataclasses.dataclass(frozen=True)
class FollowUpConfig:
    """Thresholds of :func:`plan_follow_ups` (metres, radians)."""

    # Half the pad face's side [m] (models/tactile_module.py PAD_SIZE).
    pad_half_width_m: float = 0.5 * PAD_SIZE[0]
    # A shifted follow-up moves by this share of the pad's half width (6 mm).
    shift_fraction: float = 0.5
    # Neighbours: within this many grid spacings (the 8-neighbourhood of a grid, 1.5 > sqrt 2).
    neighbour_factor: float = 1.5
    # Disagreement: the pair's trapezoid residual beyond this many of its sigmas.
    disagree_sigmas: float = 3.0
    # 1-sigma height of an ok contact [m]: the recorded face's height against exact contacts on
    # the tilted plane (0.18 mm RMS, contact_quality.QualityConfig.touch_tolerance_m) rounded up.
    height_sigma_m: float = 0.3e-3
    # 1-sigma slope of a contact [-]: tan of the module's 0.6 deg tilt noise times 1.5 (the
    # normal averaged over the settle window still carries the pad's footprint bias).
    slope_sigma: float = 0.015
    # The doubt of a non-ok contact, in the pair score's sigmas (ranked with the pairs).
    class_score: float = 6.0
    # Wrist pitch of a pitched follow-up [rad] (0: shifts only). The pad's gimbal gives up to
    # TILT_LIMIT (34 deg) before its stop, so a pitch below it only pre-tilts the face.
    pitch_rad: float = 0.0
    # A feature is radial enough to pitch into when |cos(angle to the radius)| >= this.
    pitch_alignment: float = 0.7
    # Proposals within this of an issued probe or of each other are one [m].
    min_separation_m: float = 0.004

    def __post_init__(self):
        where = "follow-up config"
        check_positive(self, ("pad_half_width_m", "shift_fraction", "neighbour_factor",
                              "disagree_sigmas", "height_sigma_m", "slope_sigma",
                              "class_score", "pitch_alignment"), where=where)
        check_nonnegative(self, ("pitch_rad", "min_separation_m"), where=where)


@dataclasses.dataclass(frozen=True)
class FollowUp:
    """One planned follow-up probe: the face centre's target (x, y) in W [m], the pad pitch
    [rad] (0: untilted, the survey's pointing-down approach; the sign tilts the face's low edge
    away from the arm when positive), why, the contacts (indices into the list given) that
    caused it and its doubt score."""

    x: float
    y: float
    pitch: float
    reason: str
    sources: tuple
    score: float


@dataclasses.dataclass(frozen=True)
class FollowUpPlan:
    """The targets chosen (best first) and those dropped, each with its sentence."""

    targets: tuple = ()
    dropped: tuple = ()          # (FollowUp, why) of proposals no pitch reaches
    doubts: int = 0              # proposals before merging and the budget


def contact_sigma(quality, config: FollowUpConfig = FollowUpConfig()) -> np.ndarray:
    """1-sigma height [m] of each contact: ``height_sigma_m`` with its class's extra height
    noise (:data:`~palpate.systems.contact_quality.CLASS_NOISE`) in quadrature."""
    extra = np.array([CLASS_NOISE.get(str(q), (0.0, 0.0))[0] for q in quality], float)
    return np.sqrt(config.height_sigma_m ** 2 + extra ** 2)


def gradients(n_W) -> np.ndarray:
    """Horizontal height gradients (dz/dx, dz/dy) (N, 2) of outward unit normals n_W (N, 3)."""
    n = np.asarray(n_W, float).reshape(-1, 3)
    return -n[:, :2] / np.maximum(n[:, 2:3], 1e-6)


def pair_doubts(p_W, n_W, quality, config: FollowUpConfig = FollowUpConfig()):
    """Every neighbouring pair (i < j) whose trapezoid residual exceeds ``disagree_sigmas`` of
    its sigma: a list of (i, j, residual [m], score [sigmas]). Tainted contacts take no part;
    neighbours are within ``neighbour_factor`` times the grid spacing (median nearest
    neighbour distance)."""
    p = np.asarray(p_W, float).reshape(-1, 3)
    g = gradients(n_W)
    q = np.asarray(quality).reshape(-1)
    s = contact_sigma(q, config)
    use = q != "tainted"
    spacing = grid_spacing(p[use, :2])
    if spacing <= 0.0:
        return []
    out = []
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            if not (use[i] and use[j]):
                continue
            d = p[j, :2] - p[i, :2]
            dist = float(np.hypot(*d))
            if dist <= 1e-9 or dist > config.neighbour_factor * spacing:
                continue
            r = float(p[j, 2] - p[i, 2] - 0.5 * (g[i] + g[j]) @ d)
            sigma = math.sqrt(s[i] ** 2 + s[j] ** 2 + (dist * config.slope_sigma) ** 2)
            if abs(r) > config.disagree_sigmas * sigma:
                out.append((i, j, r, abs(r) / sigma))
    return out


def kink_fraction(p_i, g_i, p_j, g_j) -> float:
    """Where along the segment i -> j (0 at i, 1 at j) the two tangent planes meet: the
    height profile z_i + a t = z_j + b (t - 1) with the slopes a, b along the segment; 0.5 when
    they are parallel or meet outside the segment's middle 80 %."""
    d = np.asarray(p_j[:2], float) - np.asarray(p_i[:2], float)
    a, b = float(np.dot(g_i, d)), float(np.dot(g_j, d))
    dz = float(p_j[2] - p_i[2])
    if abs(a - b) < 1e-9:
        return 0.5
    t = (dz - b) / (a - b)
    return float(t) if 0.1 <= t <= 0.9 else 0.5


def radial_direction(x: float, y: float, joint1_x: float = 0.012) -> np.ndarray:
    """Unit horizontal direction from joint1's axis (0.012 m ahead of the base origin, W)
    to (x, y): the direction a 4-DOF arm pitches its wrist in."""
    d = np.array([x - joint1_x, y])
    n = float(np.hypot(*d))
    return d / n if n > 0 else np.array([1.0, 0.0])


def _pitched(x, y, u, config: FollowUpConfig):
    """The face centre and signed pitch that put the face's low edge at (x, y), reaching in
    along ``u``: pitched about the axis across the radius (positive: the low edge away from
    the arm), the centre moved back by the half width's horizontal projection. None when
    pitching is off or ``u`` is not radial enough."""
    if config.pitch_rad <= 0.0:
        return None
    r = radial_direction(x, y)
    c = float(np.dot(u, r))
    if abs(c) < config.pitch_alignment:
        return None
    sign = 1.0 if c > 0 else -1.0
    back = config.pad_half_width_m * math.cos(config.pitch_rad)
    return x - sign * back * r[0], y - sign * back * r[1], sign * config.pitch_rad


def propose(p_W, n_W, quality, config: FollowUpConfig = FollowUpConfig()) -> list[FollowUp]:
    """Every follow-up the doubt asks for (unmerged, unranked): one per non-ok contact and one
    per disagreeing pair (module docstring)."""
    p = np.asarray(p_W, float).reshape(-1, 3)
    g = gradients(n_W)
    q = [str(v) for v in np.asarray(quality).reshape(-1)]
    h = config.pad_half_width_m
    pairs = pair_doubts(p, n_W, q, config)
    # Each contact's most disagreeing neighbour, over every neighbour pair (not only those
    # beyond the threshold): where a non-ok contact's follow-up shifts to.
    everyone = pair_doubts(p, n_W, q, dataclasses.replace(config, disagree_sigmas=1e-9))
    worst: dict[int, tuple[float, int]] = {}     # contact -> (score, neighbour); ties: lowest
    for i, j, _, score in everyone:
        for a, b in ((i, j), (j, i)):
            key = (round(score, 9), -b)
            if a not in worst or key > (round(worst[a][0], 9), -worst[a][1]):
                worst[a] = (score, b)
    out = []
    for i, qi in enumerate(q):
        if qi in ("ok", "tainted"):
            continue
        if i in worst:
            d = p[worst[i][1], :2] - p[i, :2]
            why = f"towards contact {worst[i][1]}, the neighbour it disagrees with most"
        elif np.hypot(*g[i]) > 1e-3:
            d = -g[i]
            why = "down its own slope"
        else:
            d = radial_direction(p[i, 0], p[i, 1])
            why = "away from the arm"
        u = d / float(np.hypot(*d))
        shift = config.shift_fraction * h
        x, y = float(p[i, 0] + shift * u[0]), float(p[i, 1] + shift * u[1])
        pitch, how = 0.0, f"shifted {1e3 * shift:.0f} mm {why}"
        if qi == "bridged":
            pt = _pitched(float(p[i, 0]), float(p[i, 1]), u, config)
            if pt is not None:
                x, y, pitch = pt
                how = (f"pitched {math.degrees(pitch):+.0f} deg so the face's edge reaches in "
                       f"under its centre, {why}")
        out.append(FollowUp(x, y, pitch, f"contact {i} is {qi}: {how}", (i,),
                            config.class_score + worst.get(i, (0.0, -1))[0]))
    for i, j, r, score in pairs:
        t = kink_fraction(p[i], g[i], p[j], g[j])
        m = p[i, :2] + t * (p[j, :2] - p[i, :2])
        d = p[j, :2] - p[i, :2]
        dist = float(np.hypot(*d))
        x, y, pitch = float(m[0]), float(m[1]), 0.0
        how = f"at {100 * t:.0f} % of the way between them (where their planes meet)"
        if dist < 2.0 * h:
            # Narrower than the pad: reach in with the edge, from the higher side.
            u = d / dist if r < 0 else -d / dist
            pt = _pitched(x, y, u, config)
            if pt is not None:
                x, y, pitch = pt
                how += f", pitched {math.degrees(pitch):+.0f} deg so the face's edge reaches in"
        out.append(FollowUp(x, y, pitch, f"contacts {i} and {j} disagree by {1e3 * r:+.2f} mm "
                            f"({score:.1f} sigma) beyond a smooth surface: {how}", (i, j),
                            float(score)))
    return out


def plan_follow_ups(p_W, n_W, quality, budget: int, *, issued_xy=(),
                    config: FollowUpConfig = FollowUpConfig(),
                    reachable: Reachable | None = None, region=None) -> FollowUpPlan:
    """At most ``budget`` follow-up targets for the contacts p_W (N, 3), n_W (N, 3) (W) with
    their quality classes: ranked by doubt (ties by x then y), none within ``min_separation_m``
    of ``issued_xy`` (the probes already planned, (M, 2) [m]) or of a better one, each passing
    ``reachable`` at its pitch, else untilted (the shift alone), else dropped with the
    predicate's reason. With ``region`` (x0, y0, x1, y1) [m], a proposal whose face centre
    lies outside the surveyed region is dropped with a sentence (a pitched probe's centre sits
    back from where its edge reaches; outside the region the arm is near its reach's edge and
    the survey knows nothing of the surface). Deterministic."""
    if budget <= 0 or len(np.asarray(p_W).reshape(-1)) == 0:
        return FollowUpPlan()
    props = propose(p_W, n_W, quality, config)
    props.sort(key=lambda f: (-round(f.score, 9), round(f.x, 9), round(f.y, 9)))
    taken = [tuple(map(float, v)) for v in np.asarray(issued_xy, float).reshape(-1, 2)]
    targets, dropped = [], []
    for f in props:
        if len(targets) >= budget:
            break
        if any(math.hypot(f.x - a, f.y - b) < config.min_separation_m for a, b in taken):
            continue
        chosen = f
        if region is not None:
            x0, y0, x1, y1 = (float(v) for v in region)
            eps = 1e-9
            if not (x0 - eps <= f.x <= x1 + eps and y0 - eps <= f.y <= y1 + eps):
                dropped.append((f, f"follow-up at ({f.x:.4f}, {f.y:.4f}) m dropped: outside "
                                   f"the surveyed region {tuple(round(v, 4) for v in region)}"))
                taken.append((f.x, f.y))
                continue
        if reachable is not None:
            why = reachable(f.x, f.y, f.pitch)
            if why is not None and f.pitch != 0.0:
                flat = dataclasses.replace(f, pitch=0.0, reason=f.reason + (
                    f"; untilted instead: the pitch {math.degrees(f.pitch):+.0f} deg is out of "
                    f"reach ({why})"))
                why2 = reachable(f.x, f.y, 0.0)
                chosen, why = (flat, None) if why2 is None else (f, f"{why}; untilted: {why2}")
            if why is not None:
                dropped.append((f, f"follow-up at ({f.x:.4f}, {f.y:.4f}) m dropped: no pitch "
                                   f"reaches it ({why})"))
                taken.append((f.x, f.y))
                continue
        targets.append(chosen)
        taken.append((chosen.x, chosen.y))
    return FollowUpPlan(tuple(targets), tuple(dropped), len(props))


def default_budget(grid_probes: int, share: float = 0.4) -> int:
    """The default follow-up budget: ``share`` (40 %) of the grid's probes, rounded down, at
    least 1 (issue 33's target: at most 40 % more probes)."""
    return max(1, int(math.floor(share * int(grid_probes) + 1e-9)))


def doubt_points(p_W, n_W, quality, config: FollowUpConfig = FollowUpConfig()) -> np.ndarray:
    """(x, y, score) (K, 3) of every proposal (W [m], sigmas): where the survey is unsure, for
    an adaptive planner to weigh its candidates by."""
    props = propose(p_W, n_W, quality, config)
    return np.array([[f.x, f.y, f.score] for f in props], float).reshape(-1, 3)


def describe(plan: FollowUpPlan) -> list[str]:
    """One sentence per target and per dropped proposal."""
    out = [f"follow-up {k} at ({f.x:.4f}, {f.y:.4f}) m, pitch {math.degrees(f.pitch):+.0f} deg: "
           f"{f.reason}" for k, f in enumerate(plan.targets)]
    return out + [why for _, why in plan.dropped]


def contact_arrays(contacts: Sequence) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(p_W (N, 3), n_W (N, 3), quality) of :class:`~palpate.systems.contact.Contact`\\ s."""
    p = np.array([c.p_W for c in contacts], float).reshape(-1, 3)
    n = np.array([c.n_W for c in contacts], float).reshape(-1, 3)
    return p, n, [c.quality for c in contacts]


class FollowUpPlanner:
    """What the probe controller asks once its plan is used up: at most ``budget`` follow-ups
    for the contacts so far (classified first by
    :func:`~palpate.systems.contact_quality.classify_contacts`, as the survey's outputs will:
    tainted from the probe's safety events, unsettled dwells, drops where probes found no
    surface). Pure: every input comes from the controller's state."""

    def __init__(self, budget: int, config: FollowUpConfig = FollowUpConfig(), region=None):
        self.budget = int(budget)
        self.config = config
        self.region = None if region is None else tuple(float(v) for v in region)

    def classify(self, p_W, n_W, recorded, *, settled=None, drop_xy=None) -> np.ndarray:
        """The quality classes of the contacts (``recorded``: their own, "tainted" kept)."""
        recorded = np.asarray(recorded).reshape(-1)
        if len(recorded) == 0:
            return recorded.astype(str)
        q, _ = classify_contacts(p_W, n_W, tainted=recorded == "tainted", settled=settled,
                                 drop_xy=drop_xy)
        return q

    def plan(self, contacts: Sequence, *, issued_xy=(), settled=None, drop_xy=None,
             reachable: Reachable | None = None) -> FollowUpPlan:
        """The follow-ups of ``contacts`` (:class:`~palpate.systems.contact.Contact`, W)."""
        if self.budget <= 0 or not contacts:
            return FollowUpPlan()
        p, n, recorded = contact_arrays(contacts)
        q = self.classify(p, n, recorded, settled=settled, drop_xy=drop_xy)
        return plan_follow_ups(p, n, q, self.budget, issued_xy=issued_xy, config=self.config,
                               reachable=reachable, region=self.region)


__all__ = ["FollowUpConfig", "FollowUp", "FollowUpPlan", "plan_follow_ups", "propose",
           "pair_doubts", "kink_fraction", "radial_direction", "gradients", "contact_sigma",
           "default_budget", "doubt_points", "describe", "contact_arrays", "Reachable",
           "FollowUpPlanner"]

