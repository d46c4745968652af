"""ProbeState's deep copy (what Drake makes of the abstract state twice per controller tick) is
a true one: nothing written through one copy reaches the other."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from palpate.systems.contact import Contact
from palpate.systems.probe_motion import PathMove
from palpate.systems.probe_state import Phase, ProbeState, Record


def _state() -> ProbeState:
    s = ProbeState(q_cmd=np.array([0.1, -0.2, 0.3, 0.4]))
    s.record = Record(contacts=(Contact(0, 0, (0.2, 0.0, 0.01), (0.0, 0.0, 1.0), t=1.0),),
                      R_WN=np.eye(3))
    s.motion.path = PathMove.make([np.zeros(3), np.array([0.0, 0.0, 0.05])], 0.0, 0.02, 0.1)
    s.probe.normal_history = ((0.5, np.array([0.0, 0.0, 1.0])),)
    return s


def test_a_field_assigned_on_the_copy_never_reaches_the_original():
    s = _state()
    c = copy.deepcopy(s)
    assert c is not s
    for group in ("motion", "probe", "watchdog", "record"):
        assert getattr(c, group) is not getattr(s, group)
    c.phase, c.q_cmd = Phase.MOVE, np.zeros(4)
    c.motion.seg_t0, c.probe.target, c.watchdog.last_imu_change_t = 2.0, 7, 3.0
    c.record.contacts = ()
    assert s.phase == Phase.START and s.q_cmd[0] == 0.1
    assert (s.motion.seg_t0, s.probe.target, s.watchdog.last_imu_change_t) == (0.0, -1, 0.0)
    assert len(s.record.contacts) == 1


def test_the_arrays_both_copies_share_cannot_be_written_in_place():
    s = _state()
    c = copy.deepcopy(s)
    shared = [c.q_cmd, c.record.R_WN, c.probe.normal_history[0][1], c.motion.path.points[1],
              c.record.contacts[0].p_W]
    for a in shared:
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 9.0
    np.testing.assert_array_equal(s.q_cmd, [0.1, -0.2, 0.3, 0.4])
    # An array assigned later is read-only from then on, in this copy and in its copies.
    c.motion.seg_from = np.array([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="read-only"):
        copy.deepcopy(c).motion.seg_from[0] = 0.0
