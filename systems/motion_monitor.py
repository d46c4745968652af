"""Collision as a safety event, from the signals the real arm has too.

When something other than the pad meets the object (a link, the gripper, the module's mount),
the barometer reads nothing and the arm stops following its command: its servos push against
the obstacle. :class:`MotionMonitor` watches exactly that, once per control tick, from

- the commanded and measured joint positions (Dynamixel Goal / Present Position),
- the face centre F in W by forward kinematics of each (commanded and measured),
- the barometer's excess over its baseline [kPa],

and reports a :class:`MotionEvent`:

- ``"blocked"``: during a descent the measured F stays more than ``stall_m`` above the commanded
  one for ``stall_s`` while the barometer reads under ``contact_kPa``: something holds the arm
  up and it is not the pad (the probe is skipped as a blocked miss);
- ``"tracking"``: in any moving phase a joint lags where it should be by more than
  ``track_rad`` for ``track_s`` with no pressure: a collision in transit (the survey stops);
  with a servo model, the same during a descent is reported as ``"blocked"`` (it is seen
  there before the face falls ``stall_m`` behind).

Where a joint should be (issue 23): with a :class:`ServoModel` the monitor runs the station's
own servo profile (``systems/servo.py``, the XM430's velocity-based profile with the Profile
Velocity / Acceleration the station configures) on the commands it sees, so the lag the servo
itself produces (a goal that moves faster than its profile) is expected, not a collision; the
measured joint is compared with the model's positions over the last ``delay_s`` (the bus's
command-to-read-back delay).  What is left is the servo's PID tracking error (milliradians)
and what an obstacle does, so the limits can be tight and a collision is named within tens of
milliseconds.  Without a model the measured joints are compared with the raw command.

Thresholds (measured on simulated surveys, docs/survey.md): descending at 10 mm/s the face
lags its command by at most 2.2 mm, so ``stall_m`` 6 mm leaves margin; against the servo model
a joint's residual stays under 0.0075 rad on surveys over the whole reach, so the survey
(``diagrams/survey.py``) uses ``track_rad`` 0.02 rad for ``track_s`` 0.01 s.  Against the raw
command a joint lags by up to 0.36 rad in transit at the edge of the reach (the defaults here,
0.3 rad for 0.2 s, are for a monitor without the model).

The collision latency is the read-back tick, the time to fall ``track_rad`` behind at the
joint's speed and one tick to confirm: 50 ms for a joint turning at 0.7 rad/s or faster.

Pure logic (the servo profile is ``systems/servo.py``'s TrapezoidProfile):
``state, event = monitor.check(state, ...)``; the state is a small frozen dataclass the
probe controller keeps in its own (Context-held) state.
Frames: W base; metres, radians, seconds, kPa.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from palpate.checks import check_positive
from palpate.errors import input_error
from palpate.systems.servo import TrapezoidProfile


@dataclasses.dataclass(frozen=True)
class MonitorConfig:
    """Limits of :class:`MotionMonitor` (metres, radians, seconds, kPa)."""

    # Measured face centre above the commanded one during a descent [m], for stall_s [s].
    stall_m: float = 0.006
    stall_s: float = 0.2
    # Largest joint lag behind its command [rad] in a moving phase, for track_s [s].
    track_rad: float = 0.3
    track_s: float = 0.2
    # Barometer excess under which "the barometer reads nothing" [kPa].
    contact_kPa: float = 0.5

    def __post_init__(self):
        check_positive(self, where="motion monitor config")


@dataclasses.dataclass(frozen=True)
class ServoModel:
    """The servos' motion profile as the station configures it (``systems/servo.py``:
    ``profile_limits`` of Profile Velocity / Acceleration) [rad/s, rad/s^2], and the spread
    ``delay_s`` [s] of the delay from a command to its read-back beyond the one the controller
    already has (it hands the monitor the command the servos are executing, the one of the last
    tick, with the positions read back in that bus cycle: 0 in the simulated station; a real
    bus with jitter may need a control period)."""

    v_max: float
    a_max: float
    delay_s: float = 0.0

    def __post_init__(self):
        check_positive(self, ("v_max", "a_max"), where="servo model", allow_inf=True)
        if not self.delay_s >= 0:
            raise input_error(f"delay_s is {self.delay_s!r}", where="servo model",
                              fix="set delay_s >= 0 [s]")

    def start(self, q, t: float, goal: tuple) -> tuple:
        """The plan of a servo at rest at ``q`` given the goal ``goal`` at ``t``."""
        return self._plan(goal, q, [0.0] * len(goal), t)

    def replan(self, plan, t: float, goal: tuple) -> tuple:
        """The servo's plan after the goal ``goal`` arrives at ``t`` (it re-plans from its
        present desired position and velocity): (goal, the joints' profiles, t_plan)."""
        q, v = self.desired(plan, t)
        return self._plan(goal, q, v, t)

    def _plan(self, goal, q, v, t) -> tuple:
        profiles = tuple(TrapezoidProfile(a, b, g, self.v_max, self.a_max)
                         for a, b, g in zip(q, v, goal))
        return tuple(goal), profiles, float(t)

    def desired(self, plan, t: float) -> tuple[list, list]:
        """(q_d, v_d) of the plan at t [rad, rad/s]."""
        _, profiles, t0 = plan
        qv = [p.at(t - t0) for p in profiles]
        return [q for q, _ in qv], [v for _, v in qv]


@dataclasses.dataclass(frozen=True)
class MonitorState:
    """Since when each condition has held (NaN: it does not hold now) [s]; with a servo
    model, its plan (goal, the joints' profiles, t_plan), its recent positions ((t, q), ...)
    and the largest joint residual against them this tick [rad]."""

    stall_since: float = math.nan
    track_since: float = math.nan
    plan: tuple | None = None
    expected: tuple = ()
    residual: float = 0.0


@dataclasses.dataclass(frozen=True)
class MotionEvent:
    """What the monitor saw: ``kind`` "blocked" or "tracking", at time ``t`` [s]; the measured
    and commanded face heights z_F in W [m]; the worst joint (0-based) and its lag [rad]."""

    kind: str
    t: float
    z_measured: float
    z_commanded: float
    joint: int
    lag_rad: float
    against: str = "its command"

    def describe(self) -> str:
        """One sentence for a miss or a stop reason."""
        if self.kind == "blocked":
            return (f"the pad stopped at z = {self.z_measured:.4f} m (commanded "
                    f"{self.z_commanded:.4f} m) with no pressure: blocked (something other than "
                    f"the pad holds the arm up; joint{self.joint + 1} lags "
                    f"{self.lag_rad:.3f} rad)")
        return (f"collision: joint{self.joint + 1} lags {self.against} by {self.lag_rad:.3f} rad "
                f"with no pressure (face at z = {self.z_measured:.4f} m, commanded "
                f"{self.z_commanded:.4f} m)")


MOVING_PHASES = ("MOVE", "ARRIVE", "RETRACT", "DESCEND")
"""Phases in which the tracking check runs (the descent also runs the stall check)."""


class MotionMonitor:
    """Stalled descent and joint tracking error as collision events (see the module doc)."""

    def __init__(self, config: MonitorConfig = MonitorConfig(), servo: ServoModel | None = None):
        self.cfg = config
        self.servo = servo

    def _expected(self, s: MonitorState, t: float, q_cmd, q_meas) -> tuple[tuple, tuple]:
        """The servo model's plan after this tick's command and its positions over the last
        ``delay_s`` (the first tick: at rest where the arm is, heading for the command)."""
        m = self.servo
        goal = tuple(map(float, q_cmd))
        if s.plan is None:
            plan = m.start([float(v) for v in q_meas], t, goal)
        elif goal != s.plan[0]:
            plan = m.replan(s.plan, t, goal)
        else:
            plan = s.plan
        q, _ = m.desired(plan, t)
        recent = tuple(e for e in s.expected if t - e[0] <= m.delay_s + 1e-9)
        return plan, recent + ((float(t), tuple(q)),)

    def residuals(self, expected: tuple, q_meas) -> list[float]:
        """Per joint, how far the measured position is outside the span of the model's
        positions over the delay window [rad]."""
        if len(expected) == 1:
            # No delay window (the simulated station): the span is one position per joint and
            # max(q - qm, qm - q, 0) is |qm - q|.
            q_model = expected[0][1]
            return [abs(float(qm) - q_model[j]) for j, qm in enumerate(q_meas)]
        out = []
        for j, qm in enumerate(q_meas):
            vals = [e[1][j] for e in expected]
            lo, hi = min(vals), max(vals)
            out.append(max(lo - float(qm), float(qm) - hi, 0.0))
        return out

    def initial_state(self) -> MonitorState:
        return MonitorState()

    def check(self, state: MonitorState | None, *, t: float, phase: str,
              q_cmd: Sequence[float], q_meas: Sequence[float], z_cmd: float, z_meas: float,
              excess_kPa: float) -> tuple[MonitorState, MotionEvent | None]:
        """One tick: the new state and an event once a condition has held long enough.

        ``z_cmd`` / ``z_meas``: height of the face centre F in W by forward kinematics of the
        commanded / measured joint positions [m]."""
        c = self.cfg
        s = state if state is not None else MonitorState()
        quiet = float(excess_kPa) < c.contact_kPa
        plan, expected = s.plan, s.expected
        if self.servo is not None:
            plan, expected = self._expected(s, t, q_cmd, q_meas)
            lags = self.residuals(expected, q_meas)
        else:
            lags = [abs(float(a) - float(b)) for a, b in zip(q_cmd, q_meas)]
        joint = max(range(len(lags)), key=lags.__getitem__) if lags else 0
        lag = lags[joint] if lags else 0.0
        stalled = phase == "DESCEND" and quiet and float(z_meas) - float(z_cmd) > c.stall_m
        lagging = phase in MOVING_PHASES and quiet and lag > c.track_rad
        stall_since = (s.stall_since if math.isfinite(s.stall_since) else t) if stalled \
            else math.nan
        track_since = (s.track_since if math.isfinite(s.track_since) else t) if lagging \
            else math.nan
        new = MonitorState(stall_since, track_since, plan, expected,
                           lag if self.servo is not None else 0.0)
        event = None
        against = "its command" if self.servo is None else "the servo model"
        if stalled and t - stall_since >= c.stall_s:
            event = MotionEvent("blocked", t, float(z_meas), float(z_cmd), joint, lag, against)
        elif lagging and t - track_since >= c.track_s:
            # Against the servo model a descent held up shows in the joints long before the
            # face is stall_m behind: the same event, a blocked probe, sooner.
            kind = "blocked" if phase == "DESCEND" and self.servo is not None else "tracking"
            event = MotionEvent(kind, t, float(z_meas), float(z_cmd), joint, lag, against)
        if event is not None:
            new = MonitorState(plan=plan, expected=expected, residual=new.residual)
        return new, event


__all__ = ["MOVING_PHASES", "MonitorConfig", "MonitorState", "MotionEvent", "MotionMonitor",
           "ServoModel"]
