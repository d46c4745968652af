"""The arm's safeties shared by the commands that move the real arm (palpate.app.arm_session):
the lift-off path and the real-time pacer."""

from __future__ import annotations

import numpy as np
import pytest


def test_lift_path_rises_straight_up_only_from_a_probing_posture():
    from palpate.app.arm_session import lift_path
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.models import tactile_module as tm

    kin = ArmProbeKinematics()
    start = np.array([0.15, 0.01, 0.03])
    q0 = kin.solve(start, None)
    path = lift_path(q0, 0.07, kin=kin, speed_mps=0.02, dt=0.01)
    assert len(path) == 200  # 40 mm at 20 mm/s, one goal per 10 ms
    faces = []
    for q in path:
        R, p = kin.forward(q)
        faces.append(p + R @ np.asarray(tm.P_EF))
    faces = np.array(faces)
    np.testing.assert_allclose(faces[:, :2], np.tile(start[:2], (200, 1)), atol=1e-6)
    np.testing.assert_allclose(faces[-1, 2], 0.07, atol=1e-6)
    assert np.all(np.diff(faces[:, 2]) > 0)
    assert np.max(np.abs(np.diff(np.array(path), axis=0))) < 0.01  # small joint steps
    # Already at the travel height, or not pointing down (q = 0: x_E horizontal): nothing.
    assert lift_path(kin.solve(np.array([0.15, 0.0, 0.068]), None), 0.07, kin=kin) == []
    assert lift_path(np.zeros(4), 0.3, kin=kin) == []



def test_pacer_sleeps_when_ahead_and_slips_instead_of_racing_when_behind():
    from palpate.app.arm_session import Pacer

    now = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    pacer = Pacer(0.5, max_lag_s=0.05, clock=lambda: now[0], sleep=sleep)
    pacer.start(1.0)
    pacer.wait(1.01)  # 0.01 s simulated at rate 0.5: 0.02 s of wall clock
    assert slept == [pytest.approx(0.02)] and now[0] == pytest.approx(100.02)
    now[0] += 0.5  # descheduled for half a second
    pacer.wait(1.02)
    assert pacer.slips == 1 and pacer.slipped_s == pytest.approx(0.48)
    pacer.wait(1.03)  # the schedule moved: the next step waits its 0.02 s, no burst
    assert slept[-1] == pytest.approx(0.02)
    now[0] += 0.03  # 30 ms late: within max_lag, kept (no slip, no sleep)
    n = len(slept)
    pacer.wait(1.04)
    assert pacer.slips == 1 and len(slept) == n

