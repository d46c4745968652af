"""Configuration of the real (or emulated) hardware, one dataclass loaded from the scenario YAML.

Facts (ROBOTIS e-Manual, OpenMANIPULATOR-X and XM430-W350): Protocol 2.0, joint IDs 11-14,
gripper 15, 1,000,000 bps through a U2D2 at /dev/ttyUSB0; model number 1020 (XM430-W350);
position ticks: q = (ticks - 2048) * 2 pi / 4096 rad.
"""

import dataclasses

from palpate.hardware.xm430 import MODEL as XM430_MODEL


@dataclasses.dataclass
class HardwareConfig:
    # Serial device of the Dynamixel bus (U2D2).
    arm_port: str = "/dev/ttyUSB0"
    # Bus speed [bit/s].
    arm_baudrate: int = 1_000_000
    # Dynamixel IDs of joint1..joint4 (the gripper, ID 15, holds the module and is not driven).
    joint_ids: list[int] = dataclasses.field(default_factory=lambda: [11, 12, 13, 14])
    # Expected model number of every joint servo (the XM430-W350-T's, hardware/xm430.py).
    model_number: int = XM430_MODEL
    # Period of goal-position writes and present-position reads [s].
    control_period_s: float = 0.01
    # Period of the slower status reads (present current, hardware error status) [s].
    status_period_s: float = 0.1
    # Dynamixel Profile Velocity [units of 0.229 rpm]; 0 means unlimited.
    profile_velocity: int = 60
    # Dynamixel Profile Acceleration [units of 214.577 rev/min^2]; 0 means unlimited.
    profile_acceleration: int = 20
    # Position P, I, D gains (Dynamixel units, control table 84/82/80).
    position_p_gain: int = 800
    position_i_gain: int = 0
    position_d_gain: int = 0
    # dynamixel-sdk's LATENCY_TIMER [ms]: its reply timeout is 2x this + 2 ms. The U2D2's FTDI
    # latency is 1 ms (ROBOTIS's udev rule); the SDK's conservative default is 16.
    latency_timer_ms: int = 16
    # Extra attempts of a failed read before it counts as a fault (a dead servo still faults
    # within (1 + read_retries) reply timeouts while the servos hold their last goal).
    read_retries: int = 2
    # What a fault does to the arm: "hold" (keep torque, goal = present) or "torque_off".
    on_fault: str = "hold"
    # Serial device of the tactile module's microcontroller stream.
    sensor_port: str = "/dev/ttyACM0"
    # Stream speed [bit/s].
    sensor_baudrate: int = 115_200
    # No valid sensor frame for this long trips the stale-sensor watchdog [s].
    stream_timeout_s: float = 0.2
