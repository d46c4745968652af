"""Visit joint poses and hold still at each for a recording window (the sensor calibration).

Joint space of the OpenMANIPULATOR-X (joint1..joint4 [rad]), times [s].

:class:`PoseSequence` is the pure core: the list of segments (a pose and how long to record
there) and one :meth:`~PoseSequence.step` per control tick from a small numeric state, so the
whole sequence lives in the Context of its LeafSystem :class:`PoseSequencer`. At each segment:

1. RAMP: the goal moves from the last command to the pose at most ``max_speed`` [rad/s]
   (``inf``: the goal jumps, the servos' own profile does the motion, as on the real arm);
2. WAIT until every measured joint is within ``settle_rad`` of the pose (``timeout_s`` at
   most: then :class:`~palpate.errors.SafetyStop`, the arm is not free to move);
3. HOLD ``settle_s`` (the pad's wobble dies out);
4. RECORD for the segment's duration; the ``segment`` output says which segment is being
   recorded (-1 outside any), so the loggers' samples are split by it after the run.

After the last segment the system ends the run (``EventStatus.ReachedTermination``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from palpate.errors import SafetyStop

RAMP, WAIT, HOLD, RECORD, DONE = range(5)


@dataclasses.dataclass(frozen=True)
class PoseSequence:
    """Segments ``(pose (4,), record_s)`` visited in order (module docstring)."""

    poses: tuple
    record_s: tuple
    period_s: float
    max_speed: float = 1.0
    settle_rad: float = 0.01
    settle_s: float = 0.3
    timeout_s: float = 5.0

    # State vector: [segment k, phase, t_phase0, ramp steps n, start q (4), command q (4)].
    SIZE = 12

    def initial_state(self, q0) -> np.ndarray:
        q0 = np.asarray(q0, dtype=float).reshape(4)
        return self._ramp(0, 0.0, q0)

    def _ramp(self, k: int, t: float, q_from: np.ndarray) -> np.ndarray:
        goal = np.asarray(self.poses[k], dtype=float)
        if math.isinf(self.max_speed):
            n = 1
        else:
            n = max(1, int(np.ceil(np.max(np.abs(goal - q_from))
                                   / (self.max_speed * self.period_s))))
        return np.concatenate([[k, RAMP, t, n], q_from, q_from])

    def step(self, t: float, q_measured, x: np.ndarray) -> tuple[np.ndarray, bool]:
        """The state after the control tick at ``t`` (the command is ``x[8:12]``) and whether
        the sequence is done."""
        x = np.array(x, dtype=float)
        k, phase, t0, n = int(x[0]), int(x[1]), float(x[2]), int(x[3])
        start, goal = x[4:8], np.asarray(self.poses[k], dtype=float)
        if phase == RAMP:
            j = int(round((t - t0) / self.period_s)) + 1
            x[8:12] = start + (goal - start) * (min(j, n) / n)
            if j >= n:
                x[1], x[2] = WAIT, t
        elif phase == WAIT:
            if np.max(np.abs(np.asarray(q_measured, dtype=float) - goal)) <= self.settle_rad:
                x[1], x[2] = HOLD, t
            elif t - t0 > self.timeout_s:
                raise SafetyStop(f"the arm did not reach the calibration pose "
                                 f"{np.round(goal, 3).tolist()} rad within {self.timeout_s:g} "
                                 "s; check it is free to move")
        elif phase == HOLD:
            if t - t0 >= self.settle_s - 1e-9:
                x[1], x[2] = RECORD, t
        elif phase == RECORD:
            if t - t0 >= self.record_s[k] - 1e-9:
                if k + 1 == len(self.poses):
                    x[1] = DONE
                    return x, True
                x = self._ramp(k + 1, t, x[8:12].copy())
                return self.step(t, q_measured, x)
        return x, phase == DONE

    @staticmethod
    def segment(x) -> int:
        """The segment being recorded in state ``x`` (-1 outside a recording window)."""
        return int(x[0]) if int(x[1]) == RECORD else -1


class PoseSequencer(LeafSystem):
    """Drake shell over :class:`PoseSequence`.

    Input ``arm_position_measured`` (4,) [rad]. Outputs ``arm_position_command`` (4,) [rad]
    and ``segment`` (1,) (the segment being recorded, -1 outside). Discrete state: the
    sequence's state vector, updated every ``sequence.period_s``."""

    def __init__(self, sequence: PoseSequence, *, q0):
        super().__init__()
        self.sequence = sequence
        self._q = self.DeclareVectorInputPort("arm_position_measured", 4)
        self._state = self.DeclareDiscreteState(BasicVector(sequence.initial_state(q0)))
        self.DeclarePeriodicDiscreteUpdateEvent(sequence.period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "arm_position_command", 4,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._state).value()[8:12]),
            prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "segment", 1,
            lambda c, o: o.SetAtIndex(0, PoseSequence.segment(
                c.get_discrete_state(self._state).value())),
            prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        x, done = self.sequence.step(context.get_time(), self._q.Eval(context),
                                     context.get_discrete_state(self._state).value())
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
        if done:
            return EventStatus.ReachedTermination(self, "calibration poses done")
        return EventStatus.Succeeded()


__all__ = ["PoseSequence", "PoseSequencer"]
