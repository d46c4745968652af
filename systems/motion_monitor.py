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
- ``"tracking"``: in any moving phase a joint lags its command by more than ``track_rad`` for
  ``track_s`` with no pressure: a collision in transit (the survey stops).

Thresholds (measured on simulated surveys, docs/station.md): descending at 10 mm/s the face
lags its command by at most 2.2 mm; in transit a joint lags by up to 0.18 rad (the servo
profile's acceleration limit), so ``stall_m`` 6 mm and ``track_rad`` 0.3 rad leave margin.

Pure (numpy-free scalars, no Drake): ``state, event = monitor.check(state, ...)``; the state is
a small frozen dataclass the probe controller keeps in its own (Context-held) state.
Frames: W base; metres, radians, seconds, kPa.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from palpate.errors import input_error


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
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v > 0):
                raise input_error(f"{f.name} is {v!r}", where="motion monitor config",
                                  fix=f"set {f.name} > 0")


@dataclasses.dataclass(frozen=True)
class MonitorState:
    """Since when each condition has held (NaN: it does not hold now) [s]."""

    stall_since: float = math.nan
    track_since: float = math.nan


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

    def describe(self) -> str:
        """One sentence for a miss or a stop reason."""
        if self.kind == "blocked":
            return (f"the pad stopped at z = {self.z_measured:.4f} m (commanded "
                    f"{self.z_commanded:.4f} m) with no pressure: blocked (something other than "
                    f"the pad holds the arm up; joint{self.joint + 1} lags "
                    f"{self.lag_rad:.3f} rad)")
        return (f"collision: joint{self.joint + 1} lags its command by {self.lag_rad:.3f} rad "
                f"with no pressure (face at z = {self.z_measured:.4f} m, commanded "
                f"{self.z_commanded:.4f} m)")


MOVING_PHASES = ("MOVE", "ARRIVE", "RETRACT", "DESCEND")
"""Phases in which the tracking check runs (the descent also runs the stall check)."""


class MotionMonitor:
    """Stalled descent and joint tracking error as collision events (see the module doc)."""

    def __init__(self, config: MonitorConfig = MonitorConfig()):
        self.cfg = config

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
        lags = [abs(float(a) - float(b)) for a, b in zip(q_cmd, q_meas)]
        joint = max(range(len(lags)), key=lags.__getitem__) if lags else 0
        lag = lags[joint] if lags else 0.0
        stalled = phase == "DESCEND" and quiet and float(z_meas) - float(z_cmd) > c.stall_m
        lagging = phase in MOVING_PHASES and quiet and lag > c.track_rad
        stall_since = (s.stall_since if math.isfinite(s.stall_since) else t) if stalled \
            else math.nan
        track_since = (s.track_since if math.isfinite(s.track_since) else t) if lagging \
            else math.nan
        new = MonitorState(stall_since, track_since)
        event = None
        if stalled and t - stall_since >= c.stall_s:
            event = MotionEvent("blocked", t, float(z_meas), float(z_cmd), joint, lag)
        elif lagging and t - track_since >= c.track_s:
            event = MotionEvent("tracking", t, float(z_meas), float(z_cmd), joint, lag)
        if event is not None:
            new = MonitorState()
        return new, event


__all__ = ["MOVING_PHASES", "MonitorConfig", "MonitorState", "MotionEvent", "MotionMonitor"]
