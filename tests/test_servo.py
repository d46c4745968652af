"""Dynamixel-like servo: profile planning (XM430 velocity-based profile), ticks, the systems."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from palpate.systems.servo import (DynamixelProfile, PresentPosition, TrapezoidProfile,
                                   profile_limits, quantise_position, radians_from_ticks,
                                   ticks_from_radians)

V, A = profile_limits(60, 20)  # HardwareConfig defaults


def test_register_units():
    # Profile Velocity 60 x 0.229 rev/min; Profile Acceleration 20 x 214.577 rev/min^2.
    assert V == pytest.approx(60 * 0.229 * 2 * math.pi / 60)
    assert A == pytest.approx(20 * 214.577 * 2 * math.pi / 3600)
    assert profile_limits(0, 0) == (math.inf, math.inf)


def test_ticks_convention():
    assert ticks_from_radians(0.0) == 2048
    assert ticks_from_radians(math.pi / 2) == 3072
    assert radians_from_ticks(1024) == pytest.approx(-math.pi / 2)
    q = np.linspace(-3.0, 3.0, 1001)
    err = quantise_position(q) - q
    assert np.max(np.abs(err)) <= math.pi / 4096 + 1e-12  # half a tick
    np.testing.assert_array_equal(ticks_from_radians(radians_from_ticks([5, 2048, 4000])),
                                  [5, 2048, 4000])


def _sampled(p: TrapezoidProfile, n: int = 4001):
    ts = np.linspace(0.0, p.duration, n)
    qv = np.array([p.at(t) for t in ts])
    return ts, qv[:, 0], qv[:, 1]


def test_trapezoid_duration_and_limits():
    p = TrapezoidProfile(0.0, 0.0, 1.0, V, A)
    # Reaches cruise: T = d / v + v / a.
    assert p.duration == pytest.approx(1.0 / V + V / A)
    ts, q, v = _sampled(p)
    assert np.max(np.abs(v)) == pytest.approx(V)
    acc = np.diff(v) / np.diff(ts)
    assert np.max(np.abs(acc)) <= A * (1 + 1e-9)
    assert p.at(p.duration) == (1.0, 0.0)
    assert p.at(p.duration + 5.0) == (1.0, 0.0)


def test_triangle_when_the_goal_is_near():
    d = 0.1  # below v^2 / a = 0.276 rad: never reaches cruise
    p = TrapezoidProfile(0.0, 0.0, d, V, A)
    assert p.duration == pytest.approx(2 * math.sqrt(d / A))
    _, _, v = _sampled(p)
    assert np.max(v) == pytest.approx(math.sqrt(A * d), rel=1e-3)


def test_unlimited_profiles():
    step = TrapezoidProfile(0.2, 0.0, 1.0, math.inf, math.inf)
    assert step.duration == 0.0 and step.at(0.0) == (1.0, 0.0)
    rect = TrapezoidProfile(0.0, 0.0, -1.0, 2.0, math.inf)
    assert rect.duration == pytest.approx(0.5)
    assert rect.at(0.25) == pytest.approx((-0.5, -2.0))


@settings(max_examples=200, deadline=None)
@given(q0=st.floats(-2, 2), v0=st.floats(-3, 3), goal=st.floats(-2, 2),
       vmax=st.floats(0.2, 3), amax=st.floats(0.5, 20))
def test_any_start_state_ends_at_rest_on_the_goal(q0, v0, goal, vmax, amax):
    p = TrapezoidProfile(q0, v0, goal, vmax, amax)
    assert p.at(0.0) == pytest.approx((q0, v0), abs=1e-12)
    q_end, v_end = p.at(p.duration)
    assert q_end == goal and v_end == 0.0
    # Continuity: position and velocity have no jumps (velocity is the integral of a bounded
    # acceleration, position of the velocity).
    ts, q, v = _sampled(p, 2001)
    if p.duration > 0:
        dt = ts[1] - ts[0]
        assert np.max(np.abs(np.diff(v))) <= amax * dt * (1 + 1e-6) + 1e-12
        assert np.max(np.abs(np.diff(q))) <= (max(vmax, abs(v0)) * dt) * (1 + 1e-6) + 1e-12
        # Speed never exceeds the limit, except while braking from a faster start.
        assert np.all(np.abs(v) <= max(vmax, abs(v0)) + 1e-9)


def test_profile_system_moves_to_and_holds_the_goal():
    sys = DynamixelProfile(q0=[0.0, 0.0], v_max=V, a_max=A, period_s=0.01)
    ctx = sys.CreateDefaultContext()
    sys.get_input_port().FixValue(ctx, [1.0, -0.3])
    sim = Simulator(sys, ctx)
    out = sys.get_output_port()
    sim.AdvanceTo(0.5)
    q_mid = out.Eval(ctx)[:2].copy()
    assert 0.0 < q_mid[0] < 1.0 and -0.3 <= q_mid[1] < 0.0
    sim.AdvanceTo(1.0 / V + V / A + 0.02)
    np.testing.assert_allclose(out.Eval(ctx), [1.0, -0.3, 0.0, 0.0], atol=1e-12)


def test_profile_system_replans_smoothly_and_clamps_to_limits():
    sys = DynamixelProfile(q0=[0.0], v_max=V, a_max=A, period_s=0.01, q_lower=[-1.0],
                           q_upper=[1.0])
    ctx = sys.CreateDefaultContext()
    port = sys.get_input_port()
    port.FixValue(ctx, [5.0])  # beyond the upper limit: goes to 1.0
    sim = Simulator(sys, ctx)
    out = sys.get_output_port()
    sim.AdvanceTo(0.3)
    before = out.Eval(ctx).copy()
    port.FixValue(ctx, [-0.5])  # reverse mid-motion
    sim.AdvanceTo(0.3 + 1e-6)
    after = out.Eval(ctx).copy()
    # No jump in position or velocity across the re-plan (it starts from the present state).
    assert after[0] == pytest.approx(before[0], abs=1e-5)
    assert after[1] == pytest.approx(before[1], abs=A * 0.011)
    sim.AdvanceTo(3.0)
    np.testing.assert_allclose(out.Eval(ctx), [-0.5, 0.0], atol=1e-12)
    port.FixValue(ctx, [5.0])
    sim.AdvanceTo(6.0)
    assert out.Eval(ctx)[0] == pytest.approx(1.0)


def test_profile_contexts_are_independent_and_a_cloned_context_repeats_the_run():
    """The plans are a cache entry of each Context (not memory on the system): two Contexts
    stepped in turn follow their own goals exactly as each does alone, and a Context cloned
    mid-motion and run again gives the same outputs bit for bit."""
    sys = DynamixelProfile(q0=[0.0, 0.0], v_max=V, a_max=A, period_s=0.01)
    out = sys.get_output_port()
    attributes = {k: id(v) for k, v in vars(sys).items()}

    def run(ctx, goals, times):
        sim = Simulator(sys, ctx)
        values = []
        for goal, t in zip(goals, times):
            sys.get_input_port().FixValue(ctx, goal)
            sim.AdvanceTo(t)
            values.append(out.Eval(ctx).copy())
        return values

    goals_a, goals_b = [[1.0, -0.3], [-0.5, 0.2]], [[-0.8, 0.4], [0.1, 0.1]]
    times = [0.25, 0.6]
    alone_a = run(sys.CreateDefaultContext(), goals_a, times)
    alone_b = run(sys.CreateDefaultContext(), goals_b, times)
    ca, cb = sys.CreateDefaultContext(), sys.CreateDefaultContext()
    sa, sb = Simulator(sys, ca), Simulator(sys, cb)
    for i, t in enumerate(times):       # interleaved, step by step
        sys.get_input_port().FixValue(ca, goals_a[i])
        sys.get_input_port().FixValue(cb, goals_b[i])
        sa.AdvanceTo(t)
        sb.AdvanceTo(t)
        np.testing.assert_array_equal(out.Eval(ca), alone_a[i])
        np.testing.assert_array_equal(out.Eval(cb), alone_b[i])
    assert not np.allclose(alone_a[-1], alone_b[-1])
    # Clone mid-motion (after the first goal's re-plan), run both on to the same end.
    ctx = sys.CreateDefaultContext()
    sys.get_input_port().FixValue(ctx, goals_a[0])
    sim = Simulator(sys, ctx)
    sim.AdvanceTo(0.15)
    clone = ctx.Clone()
    first = run(ctx, [goals_a[1]], [0.5])
    again = run(clone, [goals_a[1]], [0.5])
    np.testing.assert_array_equal(first[0], again[0])
    assert {k: id(v) for k, v in vars(sys).items()} == attributes   # nothing written on self


def test_present_position_quantises_and_holds():
    sys = PresentPosition(n=2, period_s=0.01)
    ctx = sys.CreateDefaultContext()
    sys.get_input_port().FixValue(ctx, [0.0012, -1.0, 0.0, 0.0])
    sim = Simulator(sys, ctx)
    sim.AdvanceTo(0.001)  # past the sample at t = 0
    np.testing.assert_allclose(sys.get_output_port().Eval(ctx),
                               quantise_position([0.0012, -1.0]))
    sys.get_input_port().FixValue(ctx, [0.5, 0.5, 0.0, 0.0])
    sim.AdvanceTo(0.009)
    np.testing.assert_allclose(sys.get_output_port().Eval(ctx),
                               quantise_position([0.0012, -1.0]))
    sim.AdvanceTo(0.0101)
    np.testing.assert_allclose(sys.get_output_port().Eval(ctx), quantise_position([0.5, 0.5]))
