"""Scripted collisions in the simulated station (issue 23 item 2): each moving arm link, each
finger and the module mount driven into an object, with the physics of the station itself.

For every case the base joint turns the arm (the servo profile at full speed, as in a transit)
towards a box placed beside one geometry, in a height band only that geometry occupies. The
test asserts, against the geometric truth (signed distances from the scene graph, every 10 ms):

- the scripted geometry is the first of the arm to touch the box (the placement does what it
  says);
- the collision log (``sim_collisions``) records that geometry pair within 50 ms of the first
  contact, and nothing else;
- the motion monitor the survey runs (``make_monitor``: the servo model's expected response,
  not the raw command) reports a tracking event naming the base joint, within 50 ms of the
  first contact where the contact has a lever on the base joint (see ``CASES`` for the two
  links next to its axis).

And the other side: the pad pressed onto the same kind of object is never a collision (the log
stays empty while the pad carries the load).

``link1`` (the base) is welded to the world, like every object on the table: Drake filters
contacts between anchored geometries, so nothing placed on the table can touch it.
The survey-level cases (the fingers on a slot's rim, the monitor's synthetic blocked joints)
are in tests/test_meshes.py and tests/test_motion_timing.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.systems.analysis import Simulator

from palpate.diagrams.scenario import Scenario
from palpate.diagrams.station import Obstacle, make_station
from palpate.diagrams.survey import make_monitor
from palpate.errors import InputError
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import solve_probe_ik

DT = 0.01               # the station's bus period and plant step [s]
LATENCY_S = 0.05        # issue 23: a collision is named within 50 ms of the first contact
YAW = 0.8               # base joint goal offset [rad]: every case's hit comes well before it

# geometry: (box size (x, y, z) [m], box centre in W [m], yaw direction, monitor bound [s]).
# At the start pose q0 = (0, -0.07, -0.04, 1.68) the arm points down at x = 0.15 m; each box
# lies beside its geometry, in a height band no other geometry of the arm occupies, far enough
# that the hit comes after 0.2-0.4 rad of yaw, when the servo turns the base at its full
# profile speed (1.44 rad/s). The monitor bound is 50 ms where the contact is 0.08-0.17 m from
# the base axis. link2 and link3 touch within 30-40 mm of the axis: there the stiff contact's
# give (a fraction of a millimetre before it holds the servo's torque) is itself a fraction of
# the 0.02 rad tracking limit, so the joint decelerates into it instead of stopping, and the
# residual crosses the limit later (measured 80 and 100 ms): bound 0.12 s. The log names every
# case within 50 ms.
CASES = {
    "arm::link2_collision": ((0.05, 0.02, 0.04), (0.015, 0.036, 0.050), +1, 0.12),
    "arm::link3_collision": ((0.05, 0.02, 0.08), (0.025, 0.034, 0.140), +1, 0.12),
    "arm::link4_collision": ((0.07, 0.022, 0.015), (0.085, 0.049, 0.2175), +1, LATENCY_S),
    "arm::link5_collision": ((0.08, 0.02, 0.03), (0.150, 0.065, 0.175), +1, LATENCY_S),
    "arm::gripper_left_finger_collision": ((0.08, 0.023, 0.03), (0.150, 0.0585, 0.115), +1,
                                           LATENCY_S),
    "arm::gripper_right_finger_collision": ((0.08, 0.023, 0.03), (0.150, -0.0585, 0.115), -1,
                                            LATENCY_S),
    "tactile_module::mount_collision": ((0.08, 0.023, 0.009), (0.150, 0.0535, 0.0865), +1,
                                        LATENCY_S),
}


def _station(obstacle: Obstacle, q_cmd):
    scenario = Scenario()
    station = make_station(scenario, obstacles=[obstacle])
    context = station.CreateDefaultContext()
    station.GetInputPort("arm_position_command").FixValue(context, np.asarray(q_cmd, float))
    simulator = Simulator(station, context)
    simulator.Initialize()
    inspector = station.GetSubsystemByName("scene_graph").model_inspector()
    ids = {inspector.GetName(g): g for g in inspector.GetAllGeometryIds(Role.kProximity)}
    return scenario, station, context, simulator, ids


def _run(station, context, simulator, ids, obstacle, q_cmd, monitor=None, until=1.2):
    """Step the station every DT; returns (first contact time of each arm geometry with the
    obstacle by signed distance, the collision log, the first monitor event)."""
    arm = [n for n in ids if n.startswith(("arm::", "tactile_module::"))]
    query = station.GetOutputPort("sim_query_object")
    measured = station.GetOutputPort("arm_position_measured")
    first, event, state = {}, None, None
    t = 0.0
    while t < until:
        t = round(t + DT, 9)
        simulator.AdvanceTo(t)
        q = query.Eval(context)
        for name in arm:
            d = q.ComputeSignedDistancePairClosestPoints(ids[name], ids[obstacle.name]).distance
            if d <= 0.0 and name not in first:
                first[name] = t
        if monitor is not None and event is None:
            state, event = monitor.check(
                state, t=t, phase="MOVE", q_cmd=[float(v) for v in q_cmd],
                q_meas=[float(v) for v in measured.Eval(context)], z_cmd=0.0, z_meas=0.0,
                excess_kPa=0.0)
        if first and event is not None and t > min(first.values()) + 2 * LATENCY_S:
            break
    log = tuple(station.GetOutputPort("sim_collisions").Eval(context))
    return first, log, event


@pytest.mark.parametrize("geometry", sorted(CASES))
def test_each_arm_geometry_driven_into_an_object_is_caught_and_named_within_50_ms(geometry):
    size, centre, direction, monitor_s = CASES[geometry]
    obstacle = Obstacle("obstacle", size, centre)
    q0 = np.array(Scenario().servo.q0, float)
    q_cmd = q0 + np.array([direction * YAW, 0.0, 0.0, 0.0])
    scenario, station, context, simulator, ids = _station(obstacle, q_cmd)
    first, log, event = _run(station, context, simulator, ids, obstacle, q_cmd,
                             monitor=make_monitor(scenario))
    # The truth: the scripted geometry touches first (alone or with another in the same step
    # would not say which one the test names), after the servo has reached its speed.
    assert geometry in first, f"{geometry} never touched the box; touched: {first}"
    t_hit = first[geometry]
    assert all(t > t_hit for n, t in first.items() if n != geometry), first
    assert t_hit >= 0.15, t_hit
    # The log: that pair, named, within 50 ms of the first contact; nothing else touched.
    pair = tuple(sorted((geometry, obstacle.name)))
    hits = [c for c in log if (c.geometry_a, c.geometry_b) == pair]
    assert hits, f"no record of {pair}; log: {log}"
    assert 0.0 <= hits[0].t - t_hit + DT and hits[0].t - t_hit <= LATENCY_S, (hits[0], t_hit)
    assert all(obstacle.name in (c.geometry_a, c.geometry_b) for c in log), log
    assert log[0] == hits[0], log
    # The monitor (hardware signals only): the base joint stopped against the servo model.
    assert event is not None and event.kind == "tracking", event
    assert event.joint == 0 and "servo model" in event.describe(), event.describe()
    assert event.t - t_hit <= monitor_s, (event.t, t_hit)


def test_the_pad_pressed_on_an_object_is_no_collision():
    """The pad lowered onto a box and pressed (a few newtons, as a probe does): the plant's
    contact results carry the load on the pad, and the collision log records nothing."""
    top = 0.05
    obstacle = Obstacle("obstacle", (0.04, 0.04, 0.02), (0.15, 0.0, top - 0.01))
    q0 = np.array(Scenario().servo.q0, float)
    # The face centre 3 mm below the box's top: the pad and its compliant joints take it.
    q_cmd = solve_probe_ik(np.array([0.15, 0.0, top - 0.003]), p_ET=P_EF, q_current=q0)
    _, station, context, simulator, ids = _station(obstacle, q_cmd)
    first, log, _ = _run(station, context, simulator, ids, obstacle, q_cmd, until=2.0)
    assert set(first) == {"tactile_module::pad_collision"}, first
    force = station.GetOutputPort("sim_pad_force_N").Eval(context)
    assert force[2] > 1.0, force              # the pad carries the press (N, upward)
    assert log == (), log


def test_obstacles_are_checked_and_simulation_only():
    with pytest.raises(InputError, match="size"):
        Obstacle("box", (0.01, 0.0, 0.01), (0.1, 0.0, 0.0))
    with pytest.raises(InputError, match="p_WO"):
        Obstacle("box", (0.01, 0.01, 0.01), (0.1, math.nan, 0.0))
    with pytest.raises(InputError, match="hardware"):
        make_station(Scenario(), hardware=True, obstacles=[Obstacle("box", (0.01,) * 3,
                                                                   (0.1, 0.0, 0.0))])
