"""The calibration's pose sequence (systems/pose_sequence.py): ramp, wait, hold, record, end."""

import numpy as np
import pytest

from palpate.errors import SafetyStop
from palpate.systems.pose_sequence import HOLD, RECORD, WAIT, PoseSequence


def _run(seq, q0, follow=True, t_end=30.0):
    """Step the pure core with an ideal arm (measured = commanded when ``follow``)."""
    x = seq.initial_state(q0)
    segments, commands = [], []
    t = 0.0
    while t < t_end:
        q_meas = x[8:12] if follow else np.asarray(q0, float)
        x, done = seq.step(t, q_meas, x)
        segments.append(PoseSequence.segment(x))
        commands.append(x[8:12].copy())
        if done:
            return np.array(segments), np.array(commands), t
        t = round(t + seq.period_s, 10)
    raise AssertionError("the sequence did not end")


def test_segments_are_recorded_in_order_for_their_durations_after_the_settle():
    poses = (np.zeros(4), np.array([0.5, 0.0, 0.0, 0.0]), np.array([0.5, 0.2, 0.0, 0.0]))
    seq = PoseSequence(poses=poses, record_s=(1.0, 0.5, 0.5), period_s=0.01, max_speed=1.0,
                       settle_s=0.3)
    segments, commands, t_done = _run(seq, np.zeros(4))
    recorded = [k for k in segments if k >= 0]
    assert sorted(set(recorded)) == [0, 1, 2] and recorded == sorted(recorded)
    # Each window lasts its record_s at the 10 ms tick.
    for k, dur in enumerate(seq.record_s):
        assert np.sum(segments == k) * seq.period_s == pytest.approx(dur, abs=0.011)
    # The 0.5 rad move at <= 1 rad/s takes 0.5 s: no step of the goal is larger than 10 mrad.
    assert np.max(np.abs(np.diff(commands, axis=0))) <= 0.01 + 1e-12
    np.testing.assert_allclose(commands[-1], poses[-1])
    # Rest 1.0 + 2 x (ramp + settle + 0.5): about 1.3 + 2 x 1.1 s and the 0.2 rad ramp.
    assert 3.4 < t_done < 3.9


def test_a_jumping_goal_and_an_arm_that_never_arrives_is_a_safety_stop():
    seq = PoseSequence(poses=(np.array([1.0, 0, 0, 0]),), record_s=(0.5,), period_s=0.01,
                       max_speed=float("inf"), timeout_s=0.5)
    x = seq.initial_state(np.zeros(4))
    x, _ = seq.step(0.0, np.zeros(4), x)
    np.testing.assert_allclose(x[8:12], [1.0, 0, 0, 0])   # the goal jumps (servo profile)
    assert int(x[1]) == WAIT
    with pytest.raises(SafetyStop, match="did not reach the calibration pose"):
        t = 0.0
        while True:
            t += 0.01
            x, _ = seq.step(t, np.zeros(4), x)
            assert int(x[1]) not in (HOLD, RECORD)
