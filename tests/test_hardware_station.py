"""The hardware station against both emulators, in a Simulator at real-time rate."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import threading

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from palpate.diagrams.contract import (CONTRACT_INPUTS, CONTRACT_OUTPUTS, station_mismatches,
                                       station_ports)
from palpate.diagrams.hardware_station import close_hardware_station, make_hardware_station
from palpate.diagrams.scenario import Scenario
from palpate.errors import SafetyStop
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware.dynamixel_arm import ArmFault, rad_to_ticks
from palpate.hardware.tactile_emulator import EmulatedTactileModule

# Emulated devices on the wall clock: run apart from CPU-heavy tests (Makefile's second phase).
pytestmark = pytest.mark.realtime

TICK = 2 * math.pi / 4096
# The SDK's LATENCY_TIMER for these tests: a 66 ms reply timeout, room for a loaded host.
LATENCY_MS = 32


@pytest.fixture(scope="module")
def devices():
    with emu.EmulatedDynamixelBus([11, 12, 13, 14], seed=1) as bus, \
            EmulatedTactileModule(rate_hz=100.0, seed=2) as module:
        yield bus, module


@pytest.fixture
def scenario(devices):
    bus, module = devices
    bus.reset()
    module.clear()
    s = Scenario()
    s.hardware = dataclasses.replace(s.hardware, arm_port=bus.port, sensor_port=module.port,
                                     profile_velocity=0, profile_acceleration=0)
    return s


def _ports(system):
    return ({system.get_input_port(i).get_name() for i in range(system.num_input_ports())},
            {system.get_output_port(i).get_name() for i in range(system.num_output_ports())})


def _wire(station, command):
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(command, dtype=float)))
    builder.Connect(source.get_output_port(), station.GetInputPort("arm_position_command"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    return diagram, simulator


def test_station_exports_exactly_the_contract_ports(scenario):
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    try:
        inputs, outputs = _ports(station)
        assert inputs == set(CONTRACT_INPUTS)
        assert outputs == set(CONTRACT_OUTPUTS) | {"imu_frame"}  # + the frame (issue 35)
        assert station.GetOutputPort("imu_frame").size() == 2
        sizes = {n: station.GetOutputPort(n).size() for n in CONTRACT_OUTPUTS}
        assert sizes == {"arm_position_measured": 4, "imu_accel_S": 3, "imu_gyro_S": 3,
                         "imu_mag_S": 3, "pressure_kPa": 1}
        assert station.GetInputPort("arm_position_command").size() == 4
    finally:
        close_hardware_station(station)


def test_both_stations_keep_the_one_contract(scenario):
    # diagrams/contract.py holds the names and sizes once; both stations are checked against
    # it, and the simulated one's non-sim ports are exactly the hardware one's.
    from palpate.diagrams.station import make_station

    sim_in, sim_out = station_ports(make_station(Scenario()))
    assert station_mismatches(sim_in, sim_out, allow_sim=True) == []
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    try:
        hw_in, hw_out = station_ports(station)
    finally:
        close_hardware_station(station)
    assert station_mismatches(hw_in, hw_out, allow_sim=False) == []
    assert hw_in == sim_in
    assert {n: s for n, s in hw_out.items() if n != "imu_frame"} == \
        {n: s for n, s in sim_out.items() if not n.startswith("sim_")}


def test_station_runs_in_real_time_against_the_emulators(scenario):
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    goal = [0.2, -0.3, 0.4, 0.1]
    try:
        diagram, simulator = _wire(station, goal)
        simulator.AdvanceTo(0.5)
        context = station.GetMyContextFromRoot(simulator.get_context())
        q = station.GetOutputPort("arm_position_measured").Eval(context)
        np.testing.assert_allclose(q, goal, atol=TICK / 2 + 1e-9)
        accel = station.GetOutputPort("imu_accel_S").Eval(context)
        assert abs(np.linalg.norm(accel) - 9.80665) < 0.1  # at rest: |specific force| = g
        assert 100.0 < station.GetOutputPort("pressure_kPa").Eval(context)[0] < 102.5
        health = station.GetSubsystemByName("tactile_stream").GetOutputPort("stream_health")
        frames = health.Eval(station.GetSubsystemByName("tactile_stream")
                             .GetMyContextFromRoot(simulator.get_context()))[0]
        assert frames >= 30  # 100 Hz for 0.5 s, generous margin for a loaded machine
        # Real-time rate: simulated time did not outrun the wall clock.
        assert simulator.get_actual_realtime_rate() < 1.2
    finally:
        close_hardware_station(station)


def test_a_stale_sensor_stream_stops_the_arm(scenario, devices):
    bus, module = devices
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    try:
        diagram, simulator = _wire(station, [0.6, 0.0, 0.0, 0.0])
        simulator.AdvanceTo(0.05)
        module.inject("stale", 1.0)
        with pytest.raises(SafetyStop, match=r"watchdog \(.*: no valid frame for 0\.2\d* s"
                           r".*the arm was stopped \(holding"):
            simulator.AdvanceTo(1.0)
        arm = station.GetSubsystemByName("dynamixel_arm").arm
        assert arm.stopped
        assert bus.read(11, emu.GOAL_POSITION) == rad_to_ticks(arm.q_measured[0])
    finally:
        close_hardware_station(station)


def test_a_servo_fault_stops_the_station(scenario, devices):
    bus, _ = devices
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    try:
        diagram, simulator = _wire(station, [0.0, 0.0, 0.0, 0.0])
        simulator.AdvanceTo(0.05)
        bus.set_hardware_error(12, emu.HW_OVERHEATING)
        with pytest.raises(ArmFault,
                           match=r"servo ID 12 \(joint2\): hardware error \(overheating\)"):
            simulator.AdvanceTo(0.5)
    finally:
        close_hardware_station(station)


def test_ctrl_c_during_the_run_reaches_the_caller_and_the_arm_holds(scenario, devices):
    bus, _ = devices
    # Profile velocity 30 x 0.229 rpm = 0.72 rad/s: still on its way when interrupted.
    scenario.hardware = dataclasses.replace(scenario.hardware, profile_velocity=30)
    station = make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    try:
        diagram, simulator = _wire(station, [0.8, 0.0, 0.0, 0.0])
        simulator.AdvanceTo(0.05)
        timer = threading.Timer(0.15, lambda: os.kill(os.getpid(), signal.SIGINT))
        timer.start()
        # The interrupt lands inside one of the LeafSystems' Python callbacks; it must come out
        # of AdvanceTo as a KeyboardInterrupt, not be swallowed by the C++ loop.
        with pytest.raises(KeyboardInterrupt):
            simulator.AdvanceTo(5.0)
        timer.join()
        arm = station.GetSubsystemByName("dynamixel_arm").arm
        arm.stop()  # what palpate deploy does on any exception
        held = bus.read(11, emu.GOAL_POSITION)
        assert held == rad_to_ticks(arm.q_measured[0]) and held < rad_to_ticks(0.8)
    finally:
        close_hardware_station(station)


def test_preflight_failures_leave_nothing_open(scenario, devices):
    bus, module = devices
    bus.set_fault(14, "dead")
    with pytest.raises(ArmFault, match=r"servo ID 14 \(joint4\): missing"):
        make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    bus.set_fault(14, None)
    bad = dataclasses.replace(scenario.hardware, sensor_port="/dev/palpate-none")
    scenario.hardware = bad
    with pytest.raises(SafetyStop, match="tactile module's port /dev/palpate-none"):
        make_hardware_station(scenario, latency_timer_ms=LATENCY_MS)
    # The arm port was released: a new station opens it again.
    scenario.hardware = dataclasses.replace(bad, sensor_port=module.port)
    close_hardware_station(make_hardware_station(scenario, latency_timer_ms=LATENCY_MS))


# -- hardware in the loop: the emulators driven by the simulated station's physics --------------

@pytest.mark.slow
def test_hardware_station_drives_the_simulated_arm_through_the_bus():
    from palpate.diagrams.station import make_station
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = Scenario()
    with HardwareInTheLoop(scenario, seed=4) as hil:
        scenario.hardware = dataclasses.replace(scenario.hardware, arm_port=hil.arm_port,
                                                sensor_port=hil.sensor_port)
        station = make_station(scenario, hardware=True)
        try:
            diagram, simulator = _wire(station, [0.0, 0.0, 0.0, 0.0])
            context = station.GetMyContextFromRoot(simulator.get_context())
            q_start = station.GetOutputPort("arm_position_measured").Eval(context).copy()
            goal = q_start + np.array([0.3, 0.0, 0.0, 0.0])
            source = [s for s in diagram.GetSystems() if isinstance(s, ConstantVectorSource)][0]
            source.get_mutable_source_value(
                source.GetMyMutableContextFromRoot(simulator.get_mutable_context())
            ).SetFromVector(goal)
            simulator.AdvanceTo(3.0)
            q = station.GetOutputPort("arm_position_measured").Eval(context)
            truth = hil.truth()
            # The simulated arm followed the goal written over the bus (servo profile, PD
            # tracking: within a degree), and the station reads back the simulated joints.
            np.testing.assert_allclose(q, goal, atol=math.radians(1.0))
            np.testing.assert_allclose(q, truth["q_true"], atol=math.radians(1.0))
            # The accelerometer frames carry the simulated specific force: |a| = g at rest.
            accel = station.GetOutputPort("imu_accel_S").Eval(context)
            assert abs(np.linalg.norm(accel) - 9.80665) < 0.2
            # The simulation ran alongside (it may lag the wall clock on a loaded machine).
            assert truth["t"] > 1.5
        finally:
            close_hardware_station(station)
