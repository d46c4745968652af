"""The one loop that runs a survey diagram, in simulation and on the arm alike.

:func:`make_simulator` is the one place a Simulator is built (every run of the product: survey,
deploy, texture slides, calibration, hardware in the loop). A diagram ends its own run: the
probe controller's update returns
``EventStatus.ReachedTermination`` once the survey is done or stopped (as the ``manipulation``
package's StopButton does), so :func:`run_until_done` only advances the simulator in steps of
``step_s`` until a system terminates it or ``end_time_s`` (a time budget) is reached, with two
hooks: a pacer (the wall clock on hardware: ``start(t0)`` then ``wait(t)`` after each step) and
``on_step(t)`` (progress, per-contact output). Times are simulated seconds.
"""

from __future__ import annotations

from typing import Callable, Protocol

from pydrake.systems.analysis import Simulator, SimulatorStatus


class Pacer(Protocol):
    """Keeps simulated time in step with the wall clock (``palpate.app.arm_session.Pacer``)."""

    def start(self, t0: float) -> None: ...

    def wait(self, t: float) -> None: ...


def make_simulator(diagram, *, real_time_rate: float = 0.0) -> Simulator:
    """The Simulator of ``diagram`` (the product builds none elsewhere). ``real_time_rate``:
    Drake's own pacing (0: as fast as possible); a run on the wall clock passes a ``pacer`` to
    :func:`run_until_done` instead or as well."""
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(real_time_rate)
    return simulator


def run_until_done(simulator: Simulator, *, end_time_s: float, step_s: float,
                   on_step: Callable[[float], None] | None = None,
                   pacer: Pacer | None = None) -> bool:
    """Initialize ``simulator`` and advance it by ``step_s`` until a system reports termination
    or ``end_time_s``; ``on_step(t)`` after every step (and once at the start). With a
    ``pacer`` the first step comes before the clock starts (its one-time costs, JIT and caches,
    are not paced). Returns True if the diagram terminated itself, False at the time budget."""
    simulator.Initialize()
    context = simulator.get_context()
    t = context.get_time()
    if pacer is not None:
        t = min(t + step_s, end_time_s)
        if _advance(simulator, t):
            _call(on_step, context.get_time())
            return True
        pacer.start(context.get_time())
    _call(on_step, context.get_time())
    while t < end_time_s:
        t = min(t + step_s, end_time_s)
        done = _advance(simulator, t)
        if pacer is not None:
            pacer.wait(context.get_time())
        _call(on_step, context.get_time())
        if done:
            return True
    return False


def _advance(simulator: Simulator, t: float) -> bool:
    status = simulator.AdvanceTo(t)
    return status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition


def _call(fn, t: float) -> None:
    if fn is not None:
        fn(t)
