"""The hardware station: the real arm (Dynamixel bus) and the tactile module's stream as a Diagram.

``make_hardware_station(scenario)`` exports exactly the station contract of docs/ARCHITECTURE.md,
the ports ``make_station(scenario, hardware=False)`` exports without its ``sim_`` ones, so the
survey diagram runs unchanged on the arm:

Inputs:
- ``arm_position_command`` (4,): joint1..joint4 Goal Position [rad] (clamped to the joint limits).
Outputs:
- ``arm_position_measured`` (4,): Present Position [rad], 4096 ticks/turn, every
  ``scenario.hardware.control_period_s``.
- ``imu_accel_S`` (3,) [m/s^2], ``imu_gyro_S`` (3,) [rad/s], ``imu_mag_S`` (3,) [uT],
  ``pressure_kPa`` (1,) [kPa]: the newest valid frame of the module's stream, polled every
  ``_SENSOR_POLL_S``.

Inside, the stream's watchdog (stale for ``stream_timeout_s`` or a NaN reading) drives the arm
system's ``stop_request``: the arm stops (``on_fault``) and the Simulator raises SafetyStop.
Subsystems: ``dynamixel_arm`` (:class:`~palpate.hardware.dynamixel_arm.DynamixelArmSystem`, its
``.arm`` the bus session) and ``tactile_stream``
(:class:`~palpate.hardware.tactile_stream.TactileStreamSystem`, whose ``stream_health`` output
the caller may read through the subsystem). Building the station opens both ports, checks every
servo (ping, model, hardware errors), configures them, turns the torque on and waits for a valid
sensor frame; :func:`close_hardware_station` releases them. Run it at real-time rate
(``Simulator.set_target_realtime_rate(1.0)``): the periodic updates poll real devices.
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder

from palpate.diagrams.contract import (ARM_POSITION_COMMAND, ARM_POSITION_MEASURED,
                                       SENSOR_PORTS, check_station)
from palpate.hardware.dynamixel_arm import DynamixelArm, DynamixelArmSystem
from palpate.hardware.tactile_stream import TactileStream, TactileStreamSystem

# Poll period of the sensor stream [s]: twice per frame at the module's 100 Hz, so a frame is
# at most 5 ms old when the outputs change.
_SENSOR_POLL_S = 0.005


def make_hardware_station(scenario, *, latency_timer_ms: int | None = None) -> Diagram:
    """Open the arm (``scenario.hardware.arm_port``) and the stream (``sensor_port``) as a Diagram.

    Args:
        scenario: a :class:`palpate.diagrams.scenario.Scenario` (only ``scenario.hardware``, a
            :class:`~palpate.hardware.config.HardwareConfig`, is used).
        latency_timer_ms: overrides ``scenario.hardware.latency_timer_ms``, dynamixel-sdk's
            LATENCY_TIMER (reply timeout 2x this + 2 ms).

    Raises:
        SafetyStop (ArmFault): a port cannot be opened, a servo is missing, has the wrong model
        or a hardware error, or the stream sends no valid frame. Nothing is left open then.
    """
    config = scenario.hardware
    arm = DynamixelArm(config, latency_timer_ms=latency_timer_ms)
    stream = None
    try:
        arm.open()
        stream = TactileStream(config.sensor_port, config.sensor_baudrate)
        first = stream.wait_for_sample(max(1.0, 5 * config.stream_timeout_s))
        builder = DiagramBuilder()
        sensors = builder.AddNamedSystem(
            "tactile_stream", TactileStreamSystem(stream, timeout_s=config.stream_timeout_s,
                                                  period_s=_SENSOR_POLL_S, first=first))
        arm_system = builder.AddNamedSystem(
            "dynamixel_arm", DynamixelArmSystem(
                arm, control_period_s=config.control_period_s,
                status_period_s=config.status_period_s))
        builder.Connect(sensors.GetOutputPort("sensor_fault"),
                        arm_system.GetInputPort("stop_request"))
        builder.Connect(sensors.GetOutputPort("sensor_fault_reason"),
                        arm_system.GetInputPort("stop_reason"))
        builder.ExportInput(arm_system.GetInputPort(ARM_POSITION_COMMAND),
                            ARM_POSITION_COMMAND)
        builder.ExportOutput(arm_system.GetOutputPort(ARM_POSITION_MEASURED),
                             ARM_POSITION_MEASURED)
        for name in SENSOR_PORTS:
            builder.ExportOutput(sensors.GetOutputPort(name), name)
        builder.ExportOutput(sensors.GetOutputPort("imu_frame"), "imu_frame")
        station = builder.Build()
        station.set_name("hardware_station")
        check_station(station, allow_sim=False)
        return station
    except BaseException:
        arm.stop()
        arm.close()
        if stream is not None:
            stream.close()
        raise


def close_hardware_station(station: Diagram, *, torque_off: bool = False) -> None:
    """Hold the arm (or, with ``torque_off``, let it go limp) and close both ports."""
    arm_system = station.GetSubsystemByName("dynamixel_arm")
    arm_system.arm.close(torque_off=torque_off)
    station.GetSubsystemByName("tactile_stream").stream.close()
