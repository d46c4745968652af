"""Dynamixel XM430-W350 position control, simulated: motion profile and encoder quantisation.

The real servo (ROBOTIS e-Manual, XM430-W350, "Profile Velocity (112)" and "Profile Acceleration
(108)") does not jump to a new Goal Position: in velocity-based profile mode it plans, from its
present desired position and velocity, a trapezoidal velocity profile limited by Profile Velocity
and Profile Acceleration (a triangle when the goal is too close to reach the cruise speed; with
Profile Acceleration 0 a rectangle, and with Profile Velocity 0 no limit), then its position PID
tracks that profile. A new goal re-plans from the present profile state.

Here: :class:`TrapezoidProfile` (pure numpy, one joint) and :func:`plan_profiles` (one per joint)
do the planning; the LeafSystem :class:`DynamixelProfile` samples the goal at the bus period and
outputs the profile's desired state (q_d, v_d) continuously in time for Drake's implicit PD joint
actuators (the servo's P and D gains; the effort limit is the torque limit).
:func:`ticks_from_radians` / :func:`radians_from_ticks` and :class:`PresentPosition` give the
measured positions, q = (ticks - 2048) * 2 pi / 4096 (ROBOTIS convention, no offsets on joints
1-4). Units: rad, rad/s, rad/s^2, s.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from palpate.hardware.xm430 import (CENTER_TICKS, PROFILE_ACCELERATION_UNIT_RAD_S2,
                                    PROFILE_VELOCITY_UNIT_RAD_S, TICKS_PER_REV, profile_limits,
                                    quantise_position)
from palpate.hardware.xm430 import rad_to_ticks as ticks_from_radians
from palpate.hardware.xm430 import ticks_to_rad as radians_from_ticks

# The register units, tick conversion and profile limits are the XM430's facts
# (:mod:`palpate.hardware.xm430`); re-exported here under the names the simulation uses.
CENTRE_TICK = CENTER_TICKS


class TrapezoidProfile:
    """Time-optimal motion of one joint from (q0, v0) to rest at ``goal`` with |v| <= v_max and
    |a| <= a_max: piecewise-constant acceleration segments (a trapezoid, a triangle or, when v0
    heads past the goal, a stop and return). Evaluate with :meth:`at` (time since the plan).

    ``v_max = inf`` and ``a_max = inf`` give an immediate step to the goal; ``a_max = inf``
    alone gives a constant-speed move.
    """

    __slots__ = ("q0", "v0", "goal", "segments", "duration")

    def __init__(self, q0: float, v0: float, goal: float, v_max: float, a_max: float):
        self.q0, self.v0, self.goal = float(q0), float(v0), float(goal)
        self.segments: list[tuple[float, float, float, float]] = []  # (t0, q, v, a)
        if math.isinf(v_max) and math.isinf(a_max):
            self.q0, self.v0 = self.goal, 0.0
            self.duration = 0.0
            return
        if math.isinf(a_max):
            d = self.goal - self.q0
            T = abs(d) / v_max
            if T > 0:
                self.segments.append((0.0, self.q0, math.copysign(v_max, d), 0.0))
            self.duration = T
            return
        a = float(a_max)
        d = self.goal - self.q0
        stop = self.v0 * abs(self.v0) / (2.0 * a)  # signed distance to stop from v0
        s = 1.0 if d - stop > 0 else (-1.0 if d - stop < 0 else
                                      (math.copysign(1.0, self.v0) if self.v0 != 0 else 0.0))
        if s == 0.0:
            self.duration = 0.0
            return
        # The (duration, acceleration) pieces; none depends on where the earlier ones end.
        if abs(d - stop) < 1e-15:
            pieces = ((abs(self.v0) / a, -math.copysign(a, self.v0)),)
        else:
            u0, D = s * self.v0, s * d  # in the direction of travel; D >= u0|u0| / (2a)
            if u0 > v_max:
                pieces = (((u0 - v_max) / a, -s * a),
                          ((D - u0 * u0 / (2.0 * a)) / v_max, 0.0), (v_max / a, -s * a))
            else:
                vp = math.sqrt(max(0.0, (2.0 * a * D + u0 * u0) / 2.0))
                if vp <= v_max:
                    pieces = (((vp - u0) / a, s * a), (vp / a, -s * a))
                else:
                    cruise = D - (2.0 * v_max * v_max - u0 * u0) / (2.0 * a)
                    pieces = (((v_max - u0) / a, s * a), (cruise / v_max, 0.0),
                              (v_max / a, -s * a))
        t, q, v, segments = 0.0, self.q0, self.v0, self.segments
        for duration, acc in pieces:
            if duration <= 0:
                continue
            segments.append((t, q, v, acc))
            q += v * duration + 0.5 * acc * duration * duration
            v += acc * duration
            t += duration
        self.duration = t

    def at(self, tau: float) -> tuple[float, float]:
        """(q_d, v_d) at ``tau`` seconds after the plan; at rest on the goal after it ends."""
        if tau >= self.duration or not self.segments:
            return (self.goal, 0.0) if tau >= self.duration else (self.q0, self.v0)
        seg = self.segments[0]
        for candidate in self.segments:
            if candidate[0] <= tau:
                seg = candidate
            else:
                break
        t0, q, v, acc = seg
        dt = tau - t0
        if not dt > 0.0:
            dt = 0.0
        return q + v * dt + 0.5 * acc * dt * dt, v + acc * dt


def plan_profiles(q0, v0, goal, v_max: float, a_max: float) -> list[TrapezoidProfile]:
    """One :class:`TrapezoidProfile` per joint (the servos profile independently)."""
    return [TrapezoidProfile(a, b, c, v_max, a_max) for a, b, c in
            zip(np.ravel(q0), np.ravel(v0), np.ravel(goal))]


def evaluate_profiles(profiles, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(q_d, v_d) arrays of the joints' profiles at ``tau`` after their plan [rad, rad/s]."""
    qv = np.array([p.at(tau) for p in profiles])
    return qv[:, 0], qv[:, 1]


class DynamixelProfile(LeafSystem):
    """Goal positions to the servos' desired state.

    Input ``position_command`` (n,): Goal Position [rad], sampled every ``period_s`` (the bus
    write period). Output ``desired_state`` (2n,): [q_d, v_d] of the motion profile at the
    context time, for the plant's desired-state input (implicit PD actuators). A goal that
    differs from the last one re-plans from the profile's present (q_d, v_d).

    Discrete state: [goal (n), q_start (n), v_start (n), t_plan]. Cache entry: the plans (a
    function of the discrete state only).
    """

    def __init__(self, *, q0, v_max: float, a_max: float, period_s: float,
                 q_lower=None, q_upper=None):
        super().__init__()
        q0 = np.asarray(q0, dtype=float).ravel()
        self.n = n = q0.size
        self.v_max, self.a_max = float(v_max), float(a_max)
        self.q_lower = None if q_lower is None else np.asarray(q_lower, dtype=float)
        self.q_upper = None if q_upper is None else np.asarray(q_upper, dtype=float)
        self._lower = None if q_lower is None else self.q_lower.tolist()
        self._upper = None if q_upper is None else self.q_upper.tolist()
        x0 = np.concatenate([q0, q0, np.zeros(n), [0.0]])
        self._state = self.DeclareDiscreteState(x0)
        self._command = self.DeclareVectorInputPort("position_command", n)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("desired_state", 2 * n, self._output,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self.time_ticket()})
        # The plans are a function of the discrete state alone: a cache entry of the Context
        # (re-planned only when the state changes, one per Context, carried by a clone).
        self._plans_entry = self.DeclareCacheEntry(
            "the joints' trapezoid profiles planned from the discrete state",
            ValueProducer(allocate=lambda: AbstractValue.Make([]), calc=self._calc_plans),
            {self.xd_ticket()})

    def _calc_plans(self, context, value) -> None:
        x = context.get_discrete_state(self._state).value()
        n = self.n
        value.set_value(plan_profiles(x[n:2 * n], x[2 * n:3 * n], x[:n], self.v_max,
                                      self.a_max))

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value()
        n = self.n
        # The common case (an unchanged goal) on Python floats: this runs at every bus tick.
        command = self._command.Eval(context).tolist()
        if self._lower is not None:
            command = [max(c, lo) for c, lo in zip(command, self._lower)]
        if self._upper is not None:
            command = [min(c, hi) for c, hi in zip(command, self._upper)]
        if command == x[:n].tolist():
            return
        t = context.get_time()
        tau = t - float(x[3 * n])
        qv = [p.at(tau) for p in self._plans_entry.Eval(context)]   # evaluate_profiles', as floats
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            command + [q for q, _ in qv] + [v for _, v in qv] + [t])

    def _output(self, context, output):
        # Evaluated at every plant step: plain Python over the n joints (the same values as
        # evaluate_profiles, without its per-call array building).
        x = context.get_discrete_state(self._state).value()
        tau = context.get_time() - float(x[3 * self.n])
        qv = [p.at(tau) for p in self._plans_entry.Eval(context)]
        output.SetFromVector([q for q, _ in qv] + [v for _, v in qv])


class PresentPosition(LeafSystem):
    """Present Position read back over the bus: input ``state`` (the plant's [q; v] of the
    joints, size >= n, the first n entries are q [rad]); output ``position_measured`` (n,),
    :func:`quantise_position` held at the bus read period ``period_s``."""

    def __init__(self, *, n: int, period_s: float, ticks_per_turn: int = TICKS_PER_REV, q0=None):
        super().__init__()
        self.n = n
        self.ticks_per_turn = int(ticks_per_turn)
        q0 = np.zeros(n) if q0 is None else np.asarray(q0, dtype=float)
        self._state = self.DeclareDiscreteState(quantise_position(q0, self.ticks_per_turn))
        self._input = self.DeclareVectorInputPort("state", 2 * n)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("position_measured", self._state)

    def _update(self, context, discrete_state):
        # quantise_position on Python floats (the same arithmetic, in the same order): this
        # runs at every bus tick.
        tpt = self.ticks_per_turn
        half, to_rad = tpt // 2, 2.0 * math.pi / tpt
        q = self._input.Eval(context).tolist()[: self.n]
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [(float(round(v * tpt / (2.0 * math.pi)) + half) - half) * to_rad for v in q])


__all__ = [
    "CENTRE_TICK", "DynamixelProfile", "PROFILE_ACCELERATION_UNIT_RAD_S2",
    "PROFILE_VELOCITY_UNIT_RAD_S", "PresentPosition", "TrapezoidProfile", "evaluate_profiles",
    "plan_profiles", "profile_limits", "quantise_position", "radians_from_ticks",
    "ticks_from_radians",
]
