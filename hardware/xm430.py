"""The Dynamixel XM430-W350 servo's facts, once: control table, register units, position ticks.

ROBOTIS e-Manual, XM430-W350 (Protocol 2.0). The real driver
(:mod:`palpate.hardware.dynamixel_arm`), the emulated bus (:mod:`palpate.hardware.
dynamixel_emulator`) and the simulated position loop (:mod:`palpate.systems.servo`) all read
these; nothing here talks to a port or imports Drake.

- Control table fields are ``(address, size in bytes)``; addresses below :data:`EEPROM_END` are
  locked while the torque is on.
- Position ticks of joint angle q [rad]: ``ticks = round(q * 4096 / (2 pi)) + 2048``, so
  ``q = (ticks - 2048) * 2 pi / 4096`` (the OpenMANIPULATOR-X has no sign flips or offsets on
  joints 1-4).
- Profile Velocity (112) is in units of 0.229 rev/min, Profile Acceleration (108) in units of
  214.577 rev/min^2; 0 means unlimited. Present Current (126) is in 2.69 mA units.
"""

from __future__ import annotations

import math

import numpy as np

# Control table (address, size).
MODEL_NUMBER = (0, 2)
FIRMWARE_VERSION = (6, 1)
ID = (7, 1)
BAUD_RATE = (8, 1)
RETURN_DELAY_TIME = (9, 1)
OPERATING_MODE = (11, 1)
TEMPERATURE_LIMIT = (31, 1)
MAX_VOLTAGE_LIMIT = (32, 2)
MIN_VOLTAGE_LIMIT = (34, 2)
CURRENT_LIMIT = (38, 2)
VELOCITY_LIMIT = (44, 4)
MAX_POSITION_LIMIT = (48, 4)
MIN_POSITION_LIMIT = (52, 4)
SHUTDOWN = (63, 1)
TORQUE_ENABLE = (64, 1)
LED = (65, 1)
STATUS_RETURN_LEVEL = (68, 1)
HARDWARE_ERROR_STATUS = (70, 1)
POSITION_D_GAIN = (80, 2)
POSITION_I_GAIN = (82, 2)
POSITION_P_GAIN = (84, 2)
GOAL_CURRENT = (102, 2)
PROFILE_ACCELERATION = (108, 4)
PROFILE_VELOCITY = (112, 4)
GOAL_POSITION = (116, 4)
MOVING = (122, 1)
PRESENT_CURRENT = (126, 2)
PRESENT_VELOCITY = (128, 4)
PRESENT_POSITION = (132, 4)
PRESENT_INPUT_VOLTAGE = (144, 2)
PRESENT_TEMPERATURE = (146, 1)

MODEL = 1020  # Model Number of the XM430-W350
TABLE_SIZE = 147  # through Present Temperature; reads beyond it are data-range errors
EEPROM_END = 64  # addresses below are locked while torque is on
POSITION_CONTROL_MODE = 3  # Operating Mode (11) value of position control
# Read-only areas [start, end) (model info, hardware error status, everything "present").
READ_ONLY = ((0, 7), (70, 71), (120, 147))

# Hardware Error Status (70) bits.
HW_INPUT_VOLTAGE = 1 << 0
HW_OVERHEATING = 1 << 2
HW_ENCODER = 1 << 3
HW_ELECTRICAL_SHOCK = 1 << 4
HW_OVERLOAD = 1 << 5
HW_ERROR_NAMES = {
    HW_INPUT_VOLTAGE: "input voltage error",
    HW_OVERHEATING: "overheating",
    HW_ENCODER: "motor encoder error",
    HW_ELECTRICAL_SHOCK: "electrical shock",
    HW_OVERLOAD: "overload",
}

# Baud Rate (8) register values and their bit rates [bit/s].
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
              6: 4_000_000, 7: 4_500_000}

# Register units.
RPM_PER_UNIT = 0.229  # Profile Velocity, Present Velocity, Velocity Limit [rev/min per unit]
REV_PER_MIN2_PER_UNIT = 214.577  # Profile Acceleration [rev/min^2 per unit]
AMPERE_PER_UNIT = 2.69e-3  # Present Current [A per unit]
PROFILE_VELOCITY_UNIT_RAD_S = RPM_PER_UNIT * 2.0 * math.pi / 60.0
PROFILE_ACCELERATION_UNIT_RAD_S2 = REV_PER_MIN2_PER_UNIT * 2.0 * math.pi / 3600.0

# Position ticks.
TICKS_PER_REV = 4096
CENTER_TICKS = TICKS_PER_REV // 2  # q = 0


def rad_to_ticks(q, ticks_per_rev: int = TICKS_PER_REV) -> np.ndarray:
    """Joint angle(s) [rad] to position ticks (int64, nearest tick), ``ticks_per_rev / 2`` at
    q = 0."""
    return np.rint(np.asarray(q, dtype=float) * ticks_per_rev / (2.0 * math.pi)).astype(
        np.int64) + ticks_per_rev // 2


def ticks_to_rad(ticks, ticks_per_rev: int = TICKS_PER_REV) -> np.ndarray:
    """Position ticks to joint angle(s) [rad]: q = (ticks - ticks_per_rev / 2) 2 pi /
    ticks_per_rev."""
    return (np.asarray(ticks, dtype=float) - ticks_per_rev // 2) * (2.0 * math.pi
                                                                    / ticks_per_rev)


def quantise_position(q, ticks_per_rev: int = TICKS_PER_REV) -> np.ndarray:
    """What the encoder reports for the true joint angle ``q`` [rad]: the nearest tick [rad]."""
    return ticks_to_rad(rad_to_ticks(q, ticks_per_rev), ticks_per_rev)


def profile_limits(profile_velocity: int, profile_acceleration: int) -> tuple[float, float]:
    """(v_max [rad/s], a_max [rad/s^2]) of the Profile Velocity / Profile Acceleration register
    values; 0 means unlimited (inf)."""
    v = profile_velocity * PROFILE_VELOCITY_UNIT_RAD_S if profile_velocity > 0 else math.inf
    a = (profile_acceleration * PROFILE_ACCELERATION_UNIT_RAD_S2 if profile_acceleration > 0
         else math.inf)
    return v, a


def profile_limits_ticks(profile_velocity: int, profile_acceleration: int
                         ) -> tuple[float, float]:
    """(v_max [ticks/s], a_max [ticks/s^2]) of the profile registers as the servo's own motion
    uses them; 0 stays 0 (the caller decides what unlimited means)."""
    v = profile_velocity * RPM_PER_UNIT / 60.0 * TICKS_PER_REV
    a = profile_acceleration * REV_PER_MIN2_PER_UNIT / 3600.0 * TICKS_PER_REV
    return v, a


def velocity_units(v_ticks_s: float) -> int:
    """Present Velocity register value [0.229 rpm units] of a speed [ticks/s]."""
    return int(round(v_ticks_s / TICKS_PER_REV * 60.0 / RPM_PER_UNIT))


def describe_hardware_error(bits: int) -> str:
    """Hardware Error Status bits in words, e.g. ``"overload, overheating"`` (``"none"``)."""
    names = [name for bit, name in sorted(HW_ERROR_NAMES.items(), reverse=True) if bits & bit]
    unknown = bits & ~sum(HW_ERROR_NAMES)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02x}")
    return ", ".join(names) or "none"


__all__ = [name for name in dir() if name.isupper() and not name.startswith("_")] + [
    "describe_hardware_error", "profile_limits", "profile_limits_ticks", "quantise_position",
    "rad_to_ticks", "ticks_to_rad", "velocity_units",
]
