"""Sliding the pad over an estimated surface with light contact (thesis 5.3, figure 5.121).

Frames W (base, z up) and F (the pad's face centre, ``P_EF`` in E), SI units.

:func:`plan_slide` turns a surface estimate (any object with ``height_upper(x, y)``, the
conservative mode of palpate.systems.surface_estimator: the estimate plus its uncertainty, so the
pad never digs in where the estimate is unsure) into a joint-space trajectory:

1. a straight line in plan along x at y = y0 from ``x_start`` to ``x_end`` (downhill by default,
   as the thesis glides the sensor down the ramp);
2. waypoints every ``step_m`` of *arc length* along the conservative profile, so the face moves
   at ``speed_m_s`` along the surface (the speed the spatial frequency is taken against);
3. face-centre targets ``press_depth_m`` below the conservative estimate: the soft pad's axial
   compliance turns that into a small steady force (~k_pad * depth, about 1 N);
4. IK of each target with the end effector pointing straight down (palpate.systems.arm_ik,
   nearest branch to the previous waypoint), timed: move above the start, descend, settle,
   slide, settle, lift straight up.

:class:`SlideSupervisor` is the safety core (pure): it tracks the barometer's baseline while
the pad is in the air, and once the pressure excess exceeds the force limit (through the
barometer's kPa/N gain) it stops: it commands the lifted twin of the nearest waypoint (straight
up by the approach height) and latches. :class:`SlideController` is its LeafSystem (the same on
the simulated and the real station: it reads only the contract ports).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from palpate.checks import check_positive
from palpate.errors import UnreachableError, input_error
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import solve_probe_ik

PHASES = ("MOVE", "DESCEND", "SETTLE", "SLIDE", "SETTLE_END", "LIFT", "DONE", "STOPPED")


@dataclasses.dataclass(frozen=True)
class SlideConfig:
    """How to slide (SI units)."""

    # Speed of the face along the surface during the slide [m/s].
    speed_m_s: float = 0.01
    # Face-centre target below the conservative estimate [m] (light contact: ~1 N on the pad).
    press_depth_m: float = 0.0005
    # Arc length between waypoints [m].
    step_m: float = 0.001
    # Height above the conservative estimate to approach and lift to [m].
    approach_height_m: float = 0.015
    # Durations [s]: to above the start, the descent, settling before/after, the lift.
    move_s: float = 2.0
    descend_s: float = 1.5
    settle_s: float = 0.5
    lift_s: float = 1.0
    # Maximum compressive force before a safety stop [N] (checked through the barometer).
    force_limit_N: float = 3.0

    def check(self, where: str = "slide") -> "SlideConfig":
        check_positive(self, ("speed_m_s", "step_m", "approach_height_m", "move_s",
                              "descend_s", "lift_s", "force_limit_N"), where=where)
        if not (0.0 <= self.press_depth_m < 0.003):
            raise input_error(f"press_depth_m is {self.press_depth_m!r}",
                              where=f"{where} press_depth_m",
                              fix="press 0 to 3 mm below the estimate (light contact)")
        if self.settle_s < 0:
            raise input_error(f"settle_s is {self.settle_s!r}", where=f"{where} settle_s",
                              fix="give a non-negative duration")
        return self


@dataclasses.dataclass
class SlidePlan:
    """A timed joint-space plan. t (K,) [s], q (K, 4) [rad] knots (linear in between), phase (K,)
    index into PHASES of the segment that ends at each knot; p_WF (K, 3) face targets [m];
    slide window (t0, t1) [s]; the slide's knots ``slide_index`` (those of its waypoints) and
    their lifted twins ``q_lift`` (for the safety stop)."""

    t: np.ndarray
    q: np.ndarray
    phase: np.ndarray
    p_WF: np.ndarray
    window: tuple[float, float]
    slide_index: np.ndarray
    q_lift: np.ndarray
    direction: float
    y0: float
    x_start: float
    x_end: float
    speed_m_s: float
    length_m: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def q_at(self, t: float) -> np.ndarray:
        """The planned joint positions at time t [s] (held before 0 and after the end)."""
        return np.array([np.interp(t, self.t, self.q[:, j]) for j in range(4)])

    def phase_at(self, t: float) -> int:
        i = int(np.searchsorted(self.t, t, side="left"))
        return int(self.phase[min(max(i, 0), len(self.phase) - 1)])

    def to_json(self) -> dict:
        return {"x_start_m": self.x_start, "x_end_m": self.x_end, "y0_m": self.y0,
                "direction": self.direction, "speed_m_s": self.speed_m_s,
                "length_m": self.length_m, "window_s": list(self.window),
                "duration_s": self.duration_s, "knots": int(len(self.t))}


def _ik(p, q_near, what: str):
    try:
        return solve_probe_ik(p, p_ET=P_EF, q_current=q_near)
    except UnreachableError as e:
        raise UnreachableError(f"slide {what}: {e}") from None


def plan_slide(estimate, *, x_start: float, x_end: float, y0: float,
               config: SlideConfig = SlideConfig(), q_start=None) -> SlidePlan:
    """The slide from x_start to x_end at y0 over ``estimate`` (conservative ``height_upper``),
    starting from joint positions ``q_start`` (default zeros). See the module docstring.

    Raises InputError for a degenerate path and UnreachableError (naming the waypoint) when a
    target is out of the arm's reach pointing down.
    """
    config.check()
    x_start, x_end, y0 = float(x_start), float(x_end), float(y0)
    if not all(math.isfinite(v) for v in (x_start, x_end, y0)):
        raise input_error(f"path x {x_start}..{x_end}, y {y0} is not finite", where="slide path",
                          fix="give finite coordinates in metres")
    if abs(x_end - x_start) < 5 * config.step_m:
        raise input_error(f"path x {x_start:.4f}..{x_end:.4f} m is shorter than "
                          f"{5 * config.step_m * 1e3:.0f} mm", where="slide path",
                          fix="slide over a longer stretch of the estimated surface")
    direction = 1.0 if x_end > x_start else -1.0
    xs = np.linspace(x_start, x_end, 801)
    z_up = np.asarray(estimate.height_upper(xs, np.full_like(xs, y0)), float).reshape(-1)
    if not np.all(np.isfinite(z_up)):
        raise input_error("the conservative estimate is not finite along the path",
                          where="slide path", fix="slide inside the surveyed region")
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(z_up)))])
    length = float(arc[-1])
    n = max(2, int(math.ceil(length / config.step_m)) + 1)
    s = np.linspace(0.0, length, n)
    x_w = np.interp(s, arc, xs)
    z_w = np.interp(s, arc, z_up) - config.press_depth_m
    p_slide = np.column_stack([x_w, np.full(n, y0), z_w])
    up = np.array([0.0, 0.0, config.press_depth_m + config.approach_height_m])

    q0 = np.zeros(4) if q_start is None else np.asarray(q_start, float).reshape(4)
    q_above = _ik(p_slide[0] + up, q0, f"approach above x={x_w[0]:.4f} m")
    q_slide = []
    q_prev = q_above
    for i, p in enumerate(p_slide):
        q_prev = _ik(p, q_prev, f"waypoint {i} at x={p[0]:.4f}, z={p[2]:.4f} m")
        q_slide.append(q_prev)
    q_slide = np.asarray(q_slide)
    q_lift = np.asarray([_ik(p + up, q, f"lift above waypoint {i}")
                         for i, (p, q) in enumerate(zip(p_slide, q_slide))])

    c = config
    t_slide = s / c.speed_m_s
    t0 = c.move_s + c.descend_s + c.settle_s
    ts = [0.0, c.move_s, c.move_s + c.descend_s, t0]
    qs = [q0, q_above, q_slide[0], q_slide[0]]
    ph = [0, 0, 1, 2]
    ps = [np.full(3, np.nan), p_slide[0] + up, p_slide[0], p_slide[0]]
    slide_index = np.arange(len(ts), len(ts) + n - 1)
    ts += list(t0 + t_slide[1:])
    qs += list(q_slide[1:])
    ph += [3] * (n - 1)
    ps += list(p_slide[1:])
    t1 = ts[-1]
    slide_index = np.concatenate([[3], slide_index])
    ts += [t1 + c.settle_s, t1 + c.settle_s + c.lift_s] if c.settle_s > 0 else [t1 + c.lift_s]
    if c.settle_s > 0:
        qs += [q_slide[-1], q_lift[-1]]
        ph += [4, 5]
        ps += [p_slide[-1], p_slide[-1] + up]
    else:
        qs += [q_lift[-1]]
        ph += [5]
        ps += [p_slide[-1] + up]
    return SlidePlan(t=np.asarray(ts), q=np.asarray(qs), phase=np.asarray(ph), p_WF=np.asarray(ps),
                     window=(t0, t1), slide_index=slide_index, q_lift=q_lift,
                     direction=direction, y0=y0, x_start=x_start, x_end=x_end,
                     speed_m_s=c.speed_m_s, length_m=length)


def downhill(estimate, x_a: float, x_b: float, y0: float) -> tuple[float, float]:
    """(x_start, x_end): the ends a..b ordered from the higher to the lower conservative height
    (the thesis glides the sensor down the surface)."""
    za, zb = (float(np.ravel(estimate.height_upper(np.array([x]), np.array([y0])))[0])
              for x in (x_a, x_b))
    return (x_a, x_b) if za >= zb else (x_b, x_a)


@dataclasses.dataclass(frozen=True)
class SafetyState:
    """The supervisor's state during one slide (held in the controller's Context).

    ``n_base`` / ``baseline_kPa``: readings averaged into the in-air pressure baseline and
    their mean; ``max_excess_kPa``: the largest excess over it seen; ``stop_index``: the slide
    waypoint whose lifted twin is commanded after a stop (-1: not stopped), ``stopped_at`` [s]
    and ``stop_excess_kPa`` the time and excess of the stop."""

    n_base: int = 0
    baseline_kPa: float = float("nan")
    max_excess_kPa: float = 0.0
    stop_index: int = -1
    stopped_at: float = float("nan")
    stop_excess_kPa: float = float("nan")

    @property
    def stopped(self) -> bool:
        return self.stop_index >= 0

    def vector(self) -> list[float]:
        return [float(self.n_base), self.baseline_kPa, self.max_excess_kPa,
                float(self.stop_index), self.stopped_at, self.stop_excess_kPa]

    @classmethod
    def from_vector(cls, v) -> "SafetyState":
        v = [float(x) for x in v]
        return cls(int(v[0]), v[1], v[2], int(v[3]), v[4], v[5])


class SlideSupervisor:
    """The plan with its safety limit (pure, immutable; times in s, pressures in kPa).

    ``step(t, pressure_kPa, state)`` returns (q_command (4,), phase index, next
    :class:`SafetyState`). While the plan is in its MOVE phase (pad in the air) the pressure
    baseline is the running mean of the readings; from then on an excess over it above
    ``max_excess_kPa`` latches STOPPED and the command becomes the lifted twin of the slide
    waypoint nearest in time (straight up, off the surface). ``stop_reason(state)`` says why.
    """

    def __init__(self, plan: SlidePlan, *, max_excess_kPa: float):
        self.plan = plan
        self.max_excess_kPa = float(max_excess_kPa)

    def step(self, t: float, pressure_kPa: float, state: SafetyState
             ) -> tuple[np.ndarray, int, SafetyState]:
        plan = self.plan
        if state.stopped:
            return plan.q_lift[state.stop_index].copy(), PHASES.index("STOPPED"), state
        phase = plan.phase_at(t) if t <= plan.duration_s else PHASES.index("DONE")
        p = float(pressure_kPa)
        if phase == 0 and t < plan.t[1] and math.isfinite(p):
            n = state.n_base + 1
            b = 0.0 if n == 1 else state.baseline_kPa
            state = dataclasses.replace(state, n_base=n, baseline_kPa=b + (p - b) / n)
        elif math.isfinite(state.baseline_kPa):
            excess = p - state.baseline_kPa
            state = dataclasses.replace(state, max_excess_kPa=max(state.max_excess_kPa, excess))
            if excess > self.max_excess_kPa:
                k = plan.t[plan.slide_index]
                i = int(np.argmin(np.abs(k - t)))
                state = dataclasses.replace(state, stop_index=i, stopped_at=float(t),
                                            stop_excess_kPa=float(excess))
                return plan.q_lift[i].copy(), PHASES.index("STOPPED"), state
        return plan.q_at(t), phase, state

    def stop_reason(self, state: SafetyState) -> str:
        """Why the slide stopped ("" if it did not)."""
        if not state.stopped:
            return ""
        return (f"pressure excess {state.stop_excess_kPa:.3f} kPa over the limit "
                f"{self.max_excess_kPa:.3f} kPa at t = {state.stopped_at:.3f} s")


class SlideController(LeafSystem):
    """Drake shell over :class:`SlideSupervisor`.

    Input ``pressure_kPa`` (1,) [kPa] (the contract port). Outputs ``arm_position_command`` (4,)
    [rad] and ``phase`` (1,) (index into PHASES), held as discrete state updated every
    ``period_s`` (the bus's control period). Discrete state: [q (4), phase, the supervisor's
    :class:`SafetyState` (6)], so a cloned Context carries the latch and the baseline.

    The controller ends its run (``EventStatus.ReachedTermination``): ``hold_s`` after the plan
    (DONE), or ``lift_s`` after a safety stop (time for the lift). Its initialization event only
    sets the first command (no pressure sample is taken there: the update at t = 0 takes it).
    """

    def __init__(self, supervisor: SlideSupervisor, *, period_s: float, hold_s: float = 0.5,
                 lift_s: float = 1.5):
        super().__init__()
        self.supervisor = supervisor
        self.hold_s, self.lift_s = float(hold_s), float(lift_s)
        self._p = self.DeclareVectorInputPort("pressure_kPa", 1)
        q0 = supervisor.plan.q[0]
        self._state = self.DeclareDiscreteState(
            np.concatenate([q0, [0.0], SafetyState().vector()]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("arm_position_command", 4, self._out_q,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("phase", 1, self._out_phase,
                                     prerequisites_of_calc={self.xd_ticket()})

    @property
    def end_time_s(self) -> float:
        """Latest time the controller can end its run [s] (a stop at the plan's end + lift)."""
        return self.supervisor.plan.duration_s + max(self.hold_s, self.lift_s)

    def safety(self, context) -> SafetyState:
        """The supervisor's state in this system's ``context``."""
        return SafetyState.from_vector(context.get_discrete_state(self._state).value()[5:])

    def outcome(self, context) -> dict:
        """phase ("DONE" / "STOPPED"), stop_reason, max_excess_kPa, baseline_kPa of the run."""
        s = self.safety(context)
        return {"phase": "STOPPED" if s.stopped else "DONE",
                "stop_reason": self.supervisor.stop_reason(s),
                "max_excess_kPa": s.max_excess_kPa, "baseline_kPa": s.baseline_kPa}

    def _update(self, context, discrete_state):
        t = context.get_time()
        state = self.safety(context)
        q, phase, state = self.supervisor.step(t, self._p.Eval(context)[0], state)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [*q, float(phase), *state.vector()])
        if state.stopped:
            if t >= state.stopped_at + self.lift_s - 1e-9:
                return EventStatus.ReachedTermination(self, "slide stopped: " +
                                                      self.supervisor.stop_reason(state))
        elif t >= self.supervisor.plan.duration_s + self.hold_s - 1e-9:
            return EventStatus.ReachedTermination(self, "slide done")
        return EventStatus.Succeeded()

    def _out_q(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).value()[:4])

    def _out_phase(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).value()[4:5])


__all__ = ["PHASES", "SafetyState", "SlideConfig", "SlideController", "SlidePlan",
           "SlideSupervisor",
           "downhill", "plan_slide"]
