"""The one survey runner (diagrams/runner.py): a diagram ends its own run by a termination event;
the runner steps, paces and calls back, in simulation and on hardware alike."""

from __future__ import annotations

import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from palpate.diagrams.runner import run_until_done


class StopAt(LeafSystem):
    """Terminates the run at the first 0.01 s tick at or after ``t_stop`` [s] (None: never)."""

    def __init__(self, t_stop):
        super().__init__()
        self.t_stop = t_stop
        self.DeclarePeriodicUnrestrictedUpdateEvent(0.01, 0.0, self._update)

    def _update(self, context, state):
        if self.t_stop is not None and context.get_time() >= self.t_stop - 1e-12:
            return EventStatus.ReachedTermination(self, "stop")
        return EventStatus.Succeeded()


def _simulator(t_stop):
    b = DiagramBuilder()
    b.AddSystem(StopAt(t_stop))
    return Simulator(b.Build())


class RecordingPacer:
    def __init__(self):
        self.started, self.waits = None, []

    def start(self, t0):
        self.started = t0

    def wait(self, t):
        self.waits.append(t)


def test_a_diagram_that_terminates_ends_the_run_there():
    sim = _simulator(0.33)
    steps = []
    assert run_until_done(sim, end_time_s=5.0, step_s=0.1, on_step=steps.append) is True
    assert sim.get_context().get_time() == pytest.approx(0.33, abs=1e-9)
    assert steps[0] == 0.0 and steps[-1] == pytest.approx(0.33, abs=1e-9)
    assert steps[1:-1] == pytest.approx([0.1, 0.2, 0.3])


def test_without_termination_the_budget_ends_it():
    sim = _simulator(None)
    assert run_until_done(sim, end_time_s=0.25, step_s=0.1) is False
    assert sim.get_context().get_time() == pytest.approx(0.25)


def test_the_pacer_starts_after_the_first_step_and_waits_after_every_other():
    sim = _simulator(None)
    pacer = RecordingPacer()
    run_until_done(sim, end_time_s=0.05, step_s=0.01, pacer=pacer)
    assert pacer.started == pytest.approx(0.01)
    assert pacer.waits == pytest.approx([0.02, 0.03, 0.04, 0.05])


def _one_probe_survey():
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import build_survey, make_plan

    scenario = Scenario()
    sd = build_survey(scenario, plan=make_plan(scenario)[:1], log=False)
    return sd, Simulator(sd.diagram)


def _numbers(contacts):
    """Contacts as plain values (every field; arrays as lists) for an exact comparison."""
    import dataclasses

    import numpy as np

    return [{f.name: np.asarray(getattr(c, f.name)).tolist() for f in dataclasses.fields(c)}
            for c in contacts]


def _state(context):
    """Every number of a run's Context: time, continuous and discrete state."""
    import numpy as np

    parts = [[context.get_time()], context.get_continuous_state_vector().CopyToVector()]
    for i in range(context.num_discrete_state_groups()):
        parts.append(context.get_discrete_state(i).value())
    return np.concatenate(parts)


@pytest.mark.slow
def test_a_cloned_context_run_again_reproduces_the_run_bit_for_bit():
    # The runner initializes every run; the sensors' initialization events are idempotent, so a
    # run from a clone of the start (already initialized once) and the continuation from a clone
    # taken mid-run repeat the first run exactly: same contacts, same final state.
    import numpy as np

    sd, simulator = _one_probe_survey()
    context = simulator.get_mutable_context()
    ctrl = sd.controller.GetMyContextFromRoot
    start = context.Clone()
    middle = {}

    def keep_middle(t):
        if "ctx" not in middle and t >= 4.0:
            middle["ctx"] = simulator.get_context().Clone()

    assert run_until_done(simulator, end_time_s=60.0, step_s=0.5, on_step=keep_middle)
    contacts = _numbers(sd.controller.probe_state(ctrl(context)).contacts)
    final = _state(context)
    assert len(contacts) == 1

    for clone in (start, middle["ctx"]):
        simulator.reset_context(clone.Clone())
        assert run_until_done(simulator, end_time_s=60.0, step_s=0.5)
        again = simulator.get_context()
        assert _numbers(sd.controller.probe_state(ctrl(again)).contacts) == contacts
        np.testing.assert_array_equal(_state(again), final)
