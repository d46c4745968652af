"""The arm interface over real dynamixel-sdk, against the emulated XM430-W350 bus on a pty.

One emulator process per module (started by the fixture); each test power-cycles it (reset).
"""

from __future__ import annotations

import math
import time

import dynamixel_sdk
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from palpate.errors import SafetyStop
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware import xm430
from palpate.hardware.config import HardwareConfig
from palpate.hardware.dynamixel_arm import (JOINT_LOWER, JOINT_UPPER, ArmFault, DynamixelArm,
                                            DynamixelArmSystem, clamp_goals,
                                            describe_hardware_error, rad_to_ticks, ticks_to_rad)

# Emulated devices on the wall clock: run apart from CPU-heavy tests (Makefile's second phase).
pytestmark = pytest.mark.realtime

IDS = [11, 12, 13, 14]
TICK = 2 * math.pi / 4096
# Reply timeout of the SDK: 2 x LATENCY_TIMER + 2 ms = 66 ms, three attempts: room for a host
# at load average 10 on 2 cores (4 and 16 ms gave spurious timeouts there).
LATENCY_MS = 32


@pytest.fixture(scope="module")
def emulator():
    with emu.EmulatedDynamixelBus(IDS, seed=3) as bus:
        yield bus


@pytest.fixture
def bus(emulator):
    emulator.reset()
    return emulator


def make_arm(bus, **config) -> DynamixelArm:
    return DynamixelArm(HardwareConfig(**config), port=bus.port, latency_timer_ms=LATENCY_MS)


# -- pure functions ------------------------------------------------------------------------------

def test_ticks_and_radians():
    assert rad_to_ticks(0.0) == 2048
    np.testing.assert_array_equal(rad_to_ticks([math.pi / 2, -math.pi / 2]), [3072, 1024])
    np.testing.assert_allclose(ticks_to_rad([2048, 3072, 0]), [0, math.pi / 2, -math.pi])
    q = np.array([0.3, -1.2, 0.77, 1.9])
    assert np.max(np.abs(ticks_to_rad(rad_to_ticks(q)) - q)) <= TICK / 2 + 1e-12


def test_clamp_goals_to_the_joint_limits():
    q = clamp_goals([4.0, -2.0, 1.45, 0.5])
    np.testing.assert_allclose(q, [math.pi, -1.5, 1.4, 0.5])
    with pytest.raises(SafetyStop, match="not finite"):
        clamp_goals([0, float("nan"), 0, 0])


def test_describe_hardware_error():
    assert describe_hardware_error(xm430.HW_OVERLOAD | xm430.HW_INPUT_VOLTAGE) == \
        "overload, input voltage error"
    assert describe_hardware_error(0) == "none"


# -- against the emulated bus --------------------------------------------------------------------

def test_sdk_pings_the_emulated_servos(bus):
    port = dynamixel_sdk.PortHandler(bus.port)
    assert port.openPort()
    packet = dynamixel_sdk.PacketHandler(2.0)
    try:
        for dxl_id in IDS:
            model, result, error = packet.ping(port, dxl_id)
            assert (model, result, error) == (1020, dynamixel_sdk.COMM_SUCCESS, 0)
        model, result, _ = packet.ping(port, 15)
        assert result == dynamixel_sdk.COMM_RX_TIMEOUT
    finally:
        port.closePort()


def test_open_configures_mode_then_profiles_then_torque(bus):
    arm = make_arm(bus, profile_velocity=77, profile_acceleration=21, position_p_gain=640)
    q0 = arm.open()
    try:
        np.testing.assert_allclose(q0, 0.0, atol=TICK)
        for k, dxl_id in enumerate(IDS):
            assert bus.read(dxl_id, emu.OPERATING_MODE) == 3
            # The emulator resets the profiles on every mode write: they survive only if
            # written after it.
            assert bus.read(dxl_id, emu.PROFILE_VELOCITY) == 77
            assert bus.read(dxl_id, emu.PROFILE_ACCELERATION) == 21
            assert bus.read(dxl_id, emu.POSITION_P_GAIN) == 640
            assert bus.read(dxl_id, emu.TORQUE_ENABLE) == 1
            assert bus.read(dxl_id, emu.MIN_POSITION_LIMIT) == max(0, rad_to_ticks(JOINT_LOWER[k]))
            assert bus.read(dxl_id, emu.MAX_POSITION_LIMIT) == min(4095,
                                                                   rad_to_ticks(JOINT_UPPER[k]))
    finally:
        arm.close()


def test_goals_reach_the_servos_clamped_and_motion_follows_the_profile(bus):
    # Profile velocity 60 x 0.229 rpm = 1.439 rad/s, acceleration 20 x 214.577 rev/min^2
    # = 7.49 rad/s^2.
    arm = make_arm(bus, profile_velocity=60, profile_acceleration=20)
    arm.open()
    try:
        t0 = time.monotonic()  # before the write: the servos may start moving before it returns
        goal = arm.write_goals([0.5, -3.0, 0.2, 1.0])
        np.testing.assert_allclose(goal, [0.5, -1.5, 0.2, 1.0])
        assert bus.read(12, emu.GOAL_POSITION) == rad_to_ticks(-1.5)
        time.sleep(0.15)
        q = arm.read_positions()
        elapsed = time.monotonic() - t0
        v_max = 60 * 0.229 * 2 * math.pi / 60
        # Never faster than the profile allows (plus a tick of quantisation) ...
        assert np.all(np.abs(q) <= v_max * (elapsed + 0.01) + TICK)
        # ... and moving toward the goals.
        assert np.all(np.sign(q[[0, 1, 3]]) == np.sign(goal[[0, 1, 3]]))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            q = arm.read_positions()
            if np.array_equal(rad_to_ticks(q), rad_to_ticks(goal)):
                break
            time.sleep(0.05)
        np.testing.assert_allclose(q, goal, atol=TICK / 2 + 1e-9)
        status = arm.read_status()
        assert np.all(status.hardware_error == 0)
        assert np.all(status.current_A >= 0)
    finally:
        arm.close()


@pytest.mark.parametrize("kind, words", [("no_reply", r"no reply \(timeout\)"),
                                         ("bad_crc", "corrupt reply"),
                                         ("corrupt", "corrupt reply")])
def test_a_bus_fault_names_the_servo_and_holds_the_arm(bus, kind, words):
    arm = make_arm(bus, on_fault="hold")
    arm.open()
    try:
        arm.write_goals([0.2, 0.1, 0.0, 0.0])
        time.sleep(0.05)
        arm.read_positions()
        bus.set_fault(12, kind)
        with pytest.raises(ArmFault, match=rf"servo ID 12 \(joint2\): {words}.*holding") as info:
            arm.read_positions()
        assert info.value.dxl_id == 12
        bus.set_fault(12, None)
        # Holding: every goal equals the last measured position; torque stays on.
        for dxl_id, q in zip(IDS, arm.q_measured):
            assert bus.read(dxl_id, emu.GOAL_POSITION) == rad_to_ticks(q)
            assert bus.read(dxl_id, emu.TORQUE_ENABLE) == 1
        with pytest.raises(SafetyStop, match="stopped after a fault"):
            arm.write_goals([0.0, 0.0, 0.0, 0.0])
    finally:
        arm.close()


def test_a_single_noisy_reply_is_retried_not_a_fault(bus):
    """One corrupt reply costs one more sync read (the retry) and the positions read are the
    servos' own; garbage before every reply is skipped by the SDK (no retry needed). Neither
    stops the arm."""
    arm = make_arm(bus)
    arm.open()
    try:
        present = [bus.read(i, emu.PRESENT_POSITION) for i in IDS]
        requests = bus.stats()["requests"]
        bus.set_fault(13, "bad_crc", count=1)
        q = arm.read_positions()
        assert bus.stats()["requests"] - requests == 2    # the failed sync read and its retry
        np.testing.assert_allclose(q, ticks_to_rad(present), atol=TICK / 2)
        bus.set_fault(11, "noise")  # garbage before every reply: the SDK resynchronises
        requests = bus.stats()["requests"]
        q = arm.read_positions()
        assert bus.stats()["requests"] - requests == 1
        np.testing.assert_allclose(q, ticks_to_rad(present), atol=TICK / 2)
        assert not arm.stopped
        np.testing.assert_allclose(arm.write_goals(q), q)   # still driving the arm
    finally:
        arm.close()


def test_hardware_error_bit_is_a_fault_and_torque_off_mode(bus):
    arm = make_arm(bus, on_fault="torque_off")
    arm.open()
    try:
        bus.set_hardware_error(14, emu.HW_OVERLOAD)
        with pytest.raises(ArmFault, match=r"servo ID 14 \(joint4\): hardware error \(overload\)"
                           r".*torque off"):
            arm.read_status()
        for dxl_id in IDS:
            assert bus.read(dxl_id, emu.TORQUE_ENABLE) == 0
    finally:
        arm.close()


@pytest.mark.parametrize("bits, words", [(emu.HW_OVERHEATING, "overheating"),
                                         (xm430.HW_INPUT_VOLTAGE, "input voltage error"),
                                         (xm430.HW_ENCODER, "motor encoder error")])
def test_preflight_refuses_a_servo_with_a_hardware_error(bus, bits, words):
    bus.set_hardware_error(13, bits)
    arm = make_arm(bus)
    with pytest.raises(ArmFault, match=rf"servo ID 13 \(joint3\): hardware error \({words}\)"):
        arm.open()
    arm.close()


def test_preflight_names_a_dead_servo_and_a_wrong_model(bus):
    bus.set_fault(12, "dead")
    with pytest.raises(ArmFault, match=r"servo ID 12 \(joint2\): missing: no reply"):
        make_arm(bus).open()
    bus.set_fault(12, None)
    bus.write(11, emu.MODEL_NUMBER, 1060)  # an XL430-W250
    arm = make_arm(bus)
    with pytest.raises(ArmFault, match=r"servo ID 11 \(joint1\): model number 1060, expected 1020"):
        arm.open()
    arm.close()


def test_a_dead_servo_during_motion_still_holds_the_others(bus):
    arm = make_arm(bus, on_fault="hold")
    arm.open()
    try:
        arm.write_goals([0.4, 0.0, 0.0, 0.0])
        bus.set_fault(13, "dead")
        with pytest.raises(ArmFault, match=r"servo ID 13 \(joint3\)"):
            arm.read_positions()
        # joint1 was moving toward 0.4; it now holds where it was last measured.
        held = bus.read(11, emu.GOAL_POSITION)
        assert held == rad_to_ticks(arm.q_measured[0]) and held < rad_to_ticks(0.4)
    finally:
        arm.close()


def test_ctrl_c_inside_a_session_holds_the_arm(bus):
    with pytest.raises(KeyboardInterrupt):
        with DynamixelArm(HardwareConfig(), port=bus.port, latency_timer_ms=LATENCY_MS) as arm:
            arm.write_goals([0.5, 0.0, 0.0, 0.0])
            time.sleep(0.05)
            arm.read_positions()
            raise KeyboardInterrupt
    assert bus.read(11, emu.GOAL_POSITION) == rad_to_ticks(arm.q_measured[0])
    assert bus.read(11, emu.GOAL_POSITION) < rad_to_ticks(0.5)


def test_bad_port_is_a_clear_error():
    arm = DynamixelArm(HardwareConfig(), port="/dev/palpate-no-such-port")
    with pytest.raises(SafetyStop, match="cannot open the Dynamixel port /dev/palpate-no-such"):
        arm.open()


# -- the LeafSystem ------------------------------------------------------------------------------

def _simulate(arm, command, t_end, stop=None, with_context=False):
    builder = DiagramBuilder()
    system = builder.AddSystem(DynamixelArmSystem(arm))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(command, dtype=float)))
    builder.Connect(source.get_output_port(), system.get_input_port(0))
    if stop is not None:
        flag = builder.AddSystem(ConstantVectorSource([stop]))
        builder.Connect(flag.get_output_port(), system.GetInputPort("stop_request"))
    builder.ExportOutput(system.GetOutputPort("arm_position_measured"), "arm_position_measured")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    try:
        simulator.AdvanceTo(t_end)
    finally:
        q = diagram.GetOutputPort("arm_position_measured").Eval(simulator.get_context())
    if with_context:
        return q, system, simulator.get_context()
    return q, system


def test_system_tracks_a_command_in_real_time(bus):
    arm = make_arm(bus, profile_velocity=200, profile_acceleration=0)
    arm.open()
    try:
        q, system, context = _simulate(arm, [0.3, -0.2, 0.1, 0.25], 0.6, with_context=True)
        np.testing.assert_allclose(q, [0.3, -0.2, 0.1, 0.25], atol=TICK / 2 + 1e-9)
        # The status lives in the Context: a fresh one has none, the run's has the emulator's
        # holding current (12 units of 2.69 mA) and no hardware error.
        assert system.last_status(system.CreateDefaultContext()) is None
        status = system.last_status(system.GetMyContextFromRoot(context))
        np.testing.assert_allclose(status.current_A, 12 * 2.69e-3, rtol=1e-12)
        np.testing.assert_array_equal(status.hardware_error, 0)
    finally:
        arm.close()


def test_system_fault_raises_out_of_the_simulator(bus):
    arm = make_arm(bus)
    arm.open()
    try:
        bus.set_fault(11, "no_reply")
        with pytest.raises(ArmFault, match=r"servo ID 11 \(joint1\): no reply"):
            _simulate(arm, [0.0, 0.0, 0.0, 0.0], 0.2)
    finally:
        arm.close()


def test_system_stop_request_stops_the_arm(bus):
    arm = make_arm(bus)
    arm.open()
    try:
        with pytest.raises(SafetyStop, match="watchdog"):
            _simulate(arm, [0.5, 0.0, 0.0, 0.0], 0.1, stop=1.0)
        assert arm.stopped
        assert bus.read(11, emu.GOAL_POSITION) == 2048
    finally:
        arm.close()


def _unplug(serial_port) -> None:
    """The port's descriptor now refers to a hung-up pty (EIO on every call: the U2D2 pulled)."""
    import os

    master, slave = os.openpty()
    os.dup2(slave, serial_port.fileno())
    os.close(slave)
    os.close(master)


@pytest.mark.parametrize("on_fault", ["hold", "torque_off"])
def test_an_unplugged_bus_is_a_named_fault_and_stop_and_close_never_raise(bus, on_fault):
    arm = make_arm(bus, on_fault=on_fault)
    arm.open()
    try:
        _unplug(arm.port.ser)
        for call in (arm.read_positions, lambda: arm.write_goals(arm.q_measured),
                     arm.read_status):
            arm.stopped = False
            with pytest.raises(ArmFault) as caught:
                call()
            text = str(caught.value)
            assert f"the Dynamixel bus on {bus.port}: the port failed (" in text, text
            assert "unplugged or without power?" in text and "the arm was stopped" in text
        assert "servos hold their last goal" in arm.stop()
    finally:
        arm.close(torque_off=True)  # never raises on a vanished port
    assert arm.port is None
