"""What the arm reaches, computed here by forward kinematics of the arm model alone, to check the
reasons refusals state (issue 36: every refusal in tests/ checked for a true reason). Frame W,
metres; r is the distance from joint1's axis in the xy plane.

Independent of palpate.app.reach and palpate.systems.arm_ik: the chain's offsets and joint limits
of models/arm.py and the face centre of models/tactile_module.py, joint2..joint4 swept on a fine
grid with the end effector pointing down (q2 + q3 + q4 = pi/2), the face centre's (r, z) kept.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np


@functools.lru_cache(maxsize=1)
def face_points(n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """(|r|, z) [m] of the face centre F, pointing down, over an n x n grid of joint2 x joint3
    within their limits, joint4 = pi/2 - q2 - q3 kept where it is within its limits (joint1
    turns the arm to any direction, so |r| is what matters)."""
    from palpate.models import arm
    from palpate.models.tactile_module import P_EF

    q2, q3 = np.meshgrid(np.linspace(arm.Q_LOWER[1], arm.Q_UPPER[1], n),
                         np.linspace(arm.Q_LOWER[2], arm.Q_UPPER[2], n))
    q4 = 0.5 * math.pi - q2 - q3
    keep = (q4 >= arm.Q_LOWER[3]) & (q4 <= arm.Q_UPPER[3])
    q2, q3, q4 = q2[keep], q3[keep], q4[keep]

    def turn(a, b, q):          # (a, 0, b) turned by RotY(q): x -> (cos q, -sin q) in (x, z)
        return a * np.cos(q) + b * np.sin(q), b * np.cos(q) - a * np.sin(q)

    x = np.zeros_like(q2)
    z = np.full_like(q2, arm.P_BASE_JOINT1[2] + arm.P_LINK2_JOINT2[2])
    for (a, b), q in (((arm.P_LINK3_JOINT3[0], arm.P_LINK3_JOINT3[2]), q2),
                      ((arm.P_LINK4_JOINT4[0], 0.0), q2 + q3),
                      ((arm.P_LINK5_E[0] + P_EF[0], 0.0), q2 + q3 + q4)):
        dx, dz = turn(a, b, q)
        x, z = x + dx, z + dz
    return np.abs(x), z


def fk_reach(z_low: float, z_high: float, *, band: float = 3e-4) -> tuple[float, float]:
    """(r_min, r_max) [m] the face centre, pointing down, reaches at every height from
    ``z_low`` to ``z_high`` [m, W] (heights 5 mm apart and both ends, each a +-``band`` slice of
    the grid), by forward kinematics only ((inf, 0) if nowhere); the arm's base is not in it."""
    r, z = face_points()
    lo, hi = 0.0, math.inf
    for zz in sorted({z_low, z_high, *np.arange(z_low, z_high, 0.005)}):
        s = r[np.abs(z - zz) <= band]
        if not s.size:                          # the face points down nowhere at that height
            return math.inf, 0.0
        lo, hi = max(lo, float(s.min())), min(hi, float(s.max()))
    return lo, hi


def base_front_m() -> float:
    """How far the base box (link1) reaches ahead of joint1's axis along +x [m] (models/arm.py)."""
    from palpate.models import arm

    size, xyz, _ = arm.LINK_BOXES["link1"]
    return xyz[0] + 0.5 * size[0] - arm.P_BASE_JOINT1[0]


REACH_SENTENCE = re.compile(
    r"at \((-?[\d.]+), (-?[\d.]+)\): its footprint's centre is ([\d.]+) m from joint1's axis, "
    r"where the pad, facing down from a travel height of ([\d.]+) m, reaches ([\d.]+)\.\.([\d.]+) "
    r"m from it \((\d+) mm inside the limits\)")


def check_reach_claims(err: str, *, table_z: float = 0.0) -> int:
    """Check every reach a placement refusal in ``err`` states against forward kinematics: the
    footprint centre's distance from the place given, the outer radius (the FK one less the
    margin said, within 2 mm, never beyond it), the inner one outside the base and not inside
    the FK one; 'beyond the arm's reach' only with every part beyond the outer radius, and a
    place whose centre is inside the stated reach never called out of it. The number of
    sentences checked."""
    from palpate.models.arm import P_BASE_JOINT1
    from palpate.models.tactile_module import PAD_SIZE

    n = 0
    for line in err.splitlines():
        m = REACH_SENTENCE.search(line)
        if not m:
            continue
        n += 1
        x, y, d, z, r0, r1, mm = (float(v) for v in m.groups())
        margin = mm / 1e3
        assert d == math.hypot(x - P_BASE_JOINT1[0], y - P_BASE_JOINT1[1]) or \
            abs(d - math.hypot(x - P_BASE_JOINT1[0], y - P_BASE_JOINT1[1])) < 1e-3, line
        lo, hi = fk_reach(table_z + 0.003, table_z + z)
        assert hi - margin - 2e-3 <= r1 <= hi - margin + 5e-4, (line, lo, hi)
        assert r0 >= max(lo, base_front_m() + 0.5 * PAD_SIZE[0]) + margin - 5e-4, (line, lo)
        parts = re.search(r"its parts lie ([\d.]+)\.\.([\d.]+) m", line)
        if "beyond the arm's reach" in line:
            assert parts and float(parts.group(1)) > r1, line
        if "too near the arm" in line:
            assert parts and float(parts.group(2)) < r0 + 0.02, line
        if r0 <= d <= r1:                       # the centre in reach: another reason is named
            assert "beyond the arm's reach" not in line and "too near" not in line, line
            assert "give the pad's whole" in line, line
    return n


HEIGHT_SENTENCE = re.compile(
    r"its top \(([\d.]+) m\) needs a travel height of ([\d.]+) m, above the highest height "
    r"\(([\d.]+) m\) from which the pad, facing down, reaches down to the table anywhere")


def check_height_claims(err: str, *, table_z: float = 0.0) -> int:
    """Check every 'needs a travel height above the highest height' in ``err`` by forward
    kinematics: the travel height clears the top stated by 10 mm (rounded up to the mm); from
    it the face reaches down to the floor (3 mm) nowhere, and from the stated highest height it
    does (a kinematic annulus left). The number of sentences checked."""
    n = 0
    for m in HEIGHT_SENTENCE.finditer(err):
        n += 1
        top, travel, highest = (float(v) for v in m.groups())
        assert travel > highest and 0.0095 <= travel - top <= 0.0115, m.group(0)
        lo, hi = fk_reach(table_z + 0.003, travel)
        assert hi < lo + 1e-3, (m.group(0), lo, hi)       # nowhere (a grid's slack)
        lo, hi = fk_reach(table_z + 0.003, highest)
        assert hi > lo, (m.group(0), lo, hi)
    return n


BASE_SENTENCE = re.compile(
    r"it lies over the arm's own (base|turntable) or within (\d+) mm of it \((link\d), on the "
    r"table whatever the arm does\): its footprint spans x (-?[\d.]+)\.\.(-?[\d.]+), "
    r"y (-?[\d.]+)\.\.(-?[\d.]+) m")


def check_base_claims(err: str) -> int:
    """Check every 'lies over the arm's own base' in ``err``: the footprint stated overlaps the
    base box (link1, fixed; models/arm.py) grown by the clearance stated, seen from above
    (for the turntable, the circle it sweeps about joint1). The number of sentences checked."""
    from palpate.models import arm

    n = 0
    for m in BASE_SENTENCE.finditer(err):
        n += 1
        part, mm, box = m.group(1), float(m.group(2)) / 1e3, m.group(3)
        x0, x1, y0, y1 = (float(m.group(k)) for k in (4, 5, 6, 7))
        size, xyz, _ = arm.LINK_BOXES[box]
        if box == "link1":
            bx0, bx1 = xyz[0] - size[0] / 2 - mm, xyz[0] + size[0] / 2 + mm
            by0, by1 = xyz[1] - size[1] / 2 - mm, xyz[1] + size[1] / 2 + mm
            assert x0 < bx1 and x1 > bx0 and y0 < by1 and y1 > by0, m.group(0)
        else:
            jx, jy = arm.P_BASE_JOINT1[0], arm.P_BASE_JOINT1[1]
            near = math.hypot(max(x0 - jx, 0, jx - x1), max(y0 - jy, 0, jy - y1))
            assert near < math.hypot(size[0] / 2, size[1] / 2) + mm, m.group(0)
        assert part == ("base" if box == "link1" else "turntable")
    return n


IK_SENTENCE = re.compile(
    r"target p_WT = \((-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\) m for the point p_ET = \(([\d.]+), "
    r"0\.0000, 0\.0000\) m of the end effector at pitch 1\.5708 rad is unreachable: out of "
    r"reach: the wrist \(joint4\) would be ([\d.]+) m from joint2, outside \[([\d.]+), "
    r"([\d.]+)\] m")


def check_ik_claims(err: str) -> int:
    """Check every 'the wrist would be D m from joint2, outside [a, b]' in ``err`` (pointing
    down) from the chain of models/arm.py: the wrist is the target raised by p_ET and the
    link5 -> E offset, joint2 is joint1 raised by link2; D is their distance and b the two
    links' lengths joint2 -> joint3 -> joint4; D > b. The number of sentences checked."""
    from palpate.models import arm

    n = 0
    for m in IK_SENTENCE.finditer(err):
        n += 1
        x, y, z, e, d, a, b = (float(v) for v in m.groups())
        wrist = np.array([x, y, z + e + arm.P_LINK5_E[0]])
        j2 = np.array(arm.P_BASE_JOINT1) + np.array(arm.P_LINK2_JOINT2)
        r = math.hypot(wrist[0] - j2[0], wrist[1] - j2[1])      # joint1 turns the arm to it
        assert abs(math.hypot(r, wrist[2] - j2[2]) - d) < 1e-4, m.group(0)
        reach = math.hypot(arm.P_LINK3_JOINT3[0], arm.P_LINK3_JOINT3[2]) + arm.P_LINK4_JOINT4[0]
        assert abs(b - reach) < 1e-4 and d > b, m.group(0)
    return n


SPANS_SENTENCE = re.compile(r"keep the region's x within ([-\d., ]+) m at y=(-?[\d.]+) m.*?at "
                            r"z=([\d.]+) m|at z=([\d.]+) m .*?keep the region's x within "
                            r"([-\d.,. ]+?) m at y=(-?[\d.]+) m")


def check_x_spans(err: str) -> int:
    """Check every 'keep the region's x within A..B, C..D m at y=Y m' (with its 'at z=Z m')
    in ``err``: each x of the spans (1 mm apart) is within the forward-kinematics reach at Z
    and puts the pad's face (12 mm half side) off the base's box (link1) seen from above. The
    number of sentences checked."""
    from palpate.models import arm
    from palpate.models.tactile_module import PAD_SIZE

    size, xyz, _ = arm.LINK_BOXES["link1"]
    half = 0.5 * PAD_SIZE[0]
    n = 0
    for m in SPANS_SENTENCE.finditer(err):
        g = m.groups()
        spans, y, z = (g[0], g[1], g[2]) if g[0] else (g[4], g[5], g[3])
        y, z = float(y), float(z)
        lo, hi = fk_reach(z, z)
        n += 1
        for span in spans.split(","):
            a, b = (float(v) for v in span.strip().split(".."))
            assert b > a, m.group(0)
            for x in np.arange(a, b + 1e-9, 1e-3):
                r = math.hypot(x - arm.P_BASE_JOINT1[0], y - arm.P_BASE_JOINT1[1])
                assert lo - 1e-3 <= r <= hi + 1e-3, (m.group(0), x, lo, hi)
                on_base = (abs(x - xyz[0]) < size[0] / 2 + half and
                           abs(y - xyz[1]) < size[1] / 2 + half)
                assert not on_base, (m.group(0), x)
    return n
