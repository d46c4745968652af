"""The time-optimal path timing (systems/joint_timing.py) against analytic answers and against
Drake's TOPP-RA (pydrake.multibody.optimization.Toppra)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.systems.joint_timing import sample_polyline, time_optimal


def _rates(law, q_of_s, dt=1e-3):
    """Joint velocity and acceleration of the timed path ``q_of_s`` (the exact path, a function
    of arc length) by finite differences in time."""
    ts = np.arange(0.0, law.duration, dt)
    qs = q_of_s(np.array([law.s_at(t) for t in ts]))
    v = np.diff(qs, axis=0) / dt
    acc = np.diff(v, axis=0) / dt
    return v, acc


def test_straight_joint_line_is_the_trapezoid_of_its_slowest_joint():
    # q(s) = s d: joint j needs |d_j| sdot <= v_j, |d_j| sddot <= a_j; the path is a trapezoid
    # with V = min v_j/|d_j|, A = min a_j/|d_j|; duration L/V + V/A (cruise reached).
    d = np.array([2.0, -5.0, 1.0])
    v, a = np.array([1.0, 1.0, 1.0]), np.array([8.0, 8.0, 8.0])
    s = np.linspace(0.0, 0.2, 201)
    law = time_optimal(np.outer(s, d), s, v, a)
    V, A = 1.0 / 5.0, 8.0 / 5.0
    assert law.duration == pytest.approx(0.2 / V + V / A, rel=2e-3)
    # Too short for the cruise: a triangle, 2 sqrt(L/A).
    s2 = np.linspace(0.0, 0.01, 101)
    law2 = time_optimal(np.outer(s2, d), s2, v, a)
    assert law2.duration == pytest.approx(2.0 * math.sqrt(0.01 / A), rel=2e-3)
    assert law2.s_at(law2.duration / 2) == pytest.approx(0.005, rel=1e-3)
    assert law2.s_at(-1.0) == 0.0 and law2.s_at(1e3) == pytest.approx(0.01)


def test_circle_at_the_centripetal_limit():
    # q = (cos(s/r), sin(s/r)) r: at constant speed |qddot| = sdot^2 / r per circle, so the
    # acceleration bound a caps the cruise at sqrt(a r / max|component|) ~ sqrt(a r) where one
    # coordinate carries it all; with a loose velocity bound the cruise is set by that curve.
    r, a = 0.05, 2.0
    s = np.linspace(0.0, 2 * math.pi * r, 2001)
    def circle(s):
        return r * np.stack([np.cos(s / r), np.sin(s / r)], axis=1)

    q = circle(s)
    law = time_optimal(q, s, [10.0, 10.0], [a, a])
    mid = law.sdot[len(s) // 2]
    # Per coordinate |qddot_j| = sdot^2/r |cos|, with the tangential term: the bound holds on
    # both coordinates; the cruise is at least sqrt(a r / sqrt(2)) and at most sqrt(a r) * 1.2.
    assert math.sqrt(a * r / math.sqrt(2)) * 0.98 <= mid <= math.sqrt(a * r) * 1.2
    v, acc = _rates(law, circle)
    assert np.max(np.abs(acc)) <= a * 1.05


def test_matches_drake_toppra_and_keeps_the_bounds():
    from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import RevoluteJoint, SpatialInertia, UnitInertia
    from pydrake.trajectories import PiecewisePolynomial

    plant = MultibodyPlant(0.0)
    parent = plant.world_body()
    for j in range(3):
        body = plant.AddRigidBody(f"b{j}", SpatialInertia(1.0, np.zeros(3),
                                                          UnitInertia.SolidSphere(0.1)))
        plant.AddJoint(RevoluteJoint(f"j{j}", parent.body_frame(), body.body_frame(), [0, 0, 1]))
        parent = body
    plant.Finalize()
    s = np.linspace(0.0, 0.1, 101)

    def wavy(s):
        return np.stack([np.sin(20 * s), 0.5 * np.cos(30 * s), 4 * s], axis=1)

    q = wavy(s)
    v, a = np.array([1.0, 1.2, 0.8]), np.array([5.0, 6.0, 4.0])
    law = time_optimal(q, s, v, a)
    path = PiecewisePolynomial.CubicShapePreserving(s, q.T)
    toppra = Toppra(path, plant, Toppra.CalcGridPoints(path, CalcGridPointsOptions()))
    toppra.AddJointVelocityLimit(-v, v)
    toppra.AddJointAccelerationLimit(-a, a)
    reference = toppra.SolvePathParameterization().end_time()
    assert law.duration == pytest.approx(reference, rel=0.01)
    vel, acc = _rates(law, wavy)
    assert np.all(np.max(np.abs(vel), axis=0) <= v * 1.01)
    # The grid's first-order error in the acceleration: 5 % at 1 mm intervals.
    assert np.all(np.max(np.abs(acc), axis=0) <= a * 1.05)


def test_polyline_samples_keep_the_corners_and_refuse_bad_paths():
    p, s, corners = sample_polyline([[0, 0, 0], [0, 0, 0.003], [0.02, 0, 0.003]], 0.002)
    assert corners == [0, 4, 14] and s[-1] == pytest.approx(0.023)
    np.testing.assert_allclose(p[4], [0, 0, 0.003])
    with pytest.raises(InputError, match="increasing"):
        time_optimal(np.zeros((3, 1)), [0.0, 0.0, 1.0], [1.0], [1.0])
    with pytest.raises(InputError, match="bounds"):
        time_optimal(np.zeros((2, 1)), [0.0, 1.0], [0.0], [1.0])


def test_hop_curve_leaves_up_arrives_down_along_the_line_and_is_finely_sampled():
    # Issue 23's smooth hop: the cubic Bezier over two raised control points.  Its chords are
    # at most the spacing and turn at most max_turn each; its first chord points up and its
    # last down within one chord's turn (the curve's end tangents are vertical); its (x, y)
    # stays on the straight line between the ends; hop_height gives its height at a fraction
    # of the way in (x, y).
    from palpate.systems.joint_timing import hop_curve, hop_height

    p0, p1 = np.array([0.125, -0.01, 0.031]), np.array([0.1375, 0.0, 0.047])
    zc0, zc1 = 0.045, 0.052
    spacing, turn = 0.002, 0.1
    p = hop_curve(p0, p1, zc0, zc1, spacing, turn)
    np.testing.assert_allclose(p[0], p0, atol=1e-12)
    np.testing.assert_allclose(p[-1], p1, atol=1e-12)
    d = np.diff(p, axis=0)
    length = np.linalg.norm(d, axis=1)
    assert length.max() <= spacing * 1.01 and np.all(np.abs(np.diff(length)) < 0.25 * spacing)
    u = d / length[:, None]
    turns = np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1.0, 1.0))
    assert turns.max() <= turn * 1.05
    assert u[0][2] > math.cos(turn) and u[-1][2] < -math.cos(2.0 * turn)
    line = (p1 - p0)[:2]
    f = (p[:, :2] - p0[:2]) @ line / (line @ line)
    rel = p[:, :2] - p0[:2]
    off = np.abs(rel[:, 0] * line[1] - rel[:, 1] * line[0]) / np.linalg.norm(line)
    assert off.max() < 1e-12 and np.all(np.diff(f) > 0) and f[0] == 0.0
    np.testing.assert_allclose(hop_height(f, p0[2], p1[2], zc0, zc1), p[:, 2], atol=2e-6)
    # The curve lies under its control polygon's top and over its lower end.
    assert p[:, 2].max() < max(zc0, zc1) and p[:, 2].min() >= p0[2] - 1e-12
    with pytest.raises(InputError, match="hop_curve"):
        hop_curve(p0, p0 + [0.0, 0.0, 0.01], 0.06, 0.06, spacing)      # no (x, y) travel
    with pytest.raises(InputError, match="hop_curve"):
        hop_curve(p0, p1, zc0, p1[2] - 0.001, spacing)                 # control below the end
