"""The XM430-W350 facts (palpate.hardware.xm430) that the driver, the emulator and the simulated
servo share: ticks, profile units, and that the driver does not need the emulator."""

import math
import subprocess
import sys

import numpy as np
import pytest

from palpate.hardware import xm430
from palpate.hardware.dynamixel_emulator import ServoModel

TICK = 2 * math.pi / xm430.TICKS_PER_REV


def test_ticks_of_the_robotis_convention():
    # q = (ticks - 2048) * 2 pi / 4096: a quarter turn is 1024 ticks either side of the centre.
    np.testing.assert_array_equal(xm430.rad_to_ticks([0.0, math.pi / 2, -math.pi / 2]),
                                  [2048, 3072, 1024])
    np.testing.assert_allclose(xm430.ticks_to_rad([0, 2048, 4095]),
                               [-math.pi, 0.0, math.pi - TICK], atol=1e-15)
    q = np.random.default_rng(3).uniform(-3.0, 3.0, 1000)
    assert np.max(np.abs(xm430.quantise_position(q) - q)) <= TICK / 2 + 1e-12


def test_profile_units_agree_in_radians_and_ticks():
    v_rad, a_rad = xm430.profile_limits(60, 20)
    v_tick, a_tick = xm430.profile_limits_ticks(60, 20)
    # 60 x 0.229 rev/min = 0.229 rev/s; 20 x 214.577 rev/min^2 = 1.192 rev/s^2.
    assert v_rad == pytest.approx(60 * 0.229 / 60 * 2 * math.pi, rel=1e-12)
    assert a_rad == pytest.approx(20 * 214.577 / 3600 * 2 * math.pi, rel=1e-12)
    assert v_tick * TICK == pytest.approx(v_rad, rel=1e-12)
    assert a_tick * TICK == pytest.approx(a_rad, rel=1e-12)
    assert xm430.profile_limits(0, 0) == (math.inf, math.inf)


def test_emulated_servo_moves_at_the_profile_velocity():
    # The emulator's trapezoid cruises at the Profile Velocity the simulated servo uses.
    servo = ServoModel(11)
    servo.write(xm430.PROFILE_VELOCITY[0], (60).to_bytes(4, "little"))
    servo.write(xm430.PROFILE_ACCELERATION[0], (20).to_bytes(4, "little"))
    servo.write(xm430.TORQUE_ENABLE[0], bytes([1]))
    servo.write(xm430.GOAL_POSITION[0], (4000).to_bytes(4, "little"))
    for _ in range(1000):  # 1 s: past the 0.19 s ramp, short of the 2.1 s move
        servo.step(0.001)
    v_rad, _ = xm430.profile_limits(60, 20)
    assert servo.velocity * TICK == pytest.approx(v_rad, rel=1e-9)
    # Present Velocity reads back in the Profile Velocity's unit.
    assert servo.get(xm430.PRESENT_VELOCITY) == 60


def test_driver_does_not_import_the_emulator():
    code = ("import sys, palpate.hardware.dynamixel_arm; "
            "print('palpate.hardware.dynamixel_emulator' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
