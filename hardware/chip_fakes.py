"""Register-level fakes of the tactile module's chips and of the I2C wire between them and the
firmware (:mod:`palpate.hardware.module_sim` runs the firmware over them).

- :class:`I2CDeviceModel` (a register-file target) and :class:`I2CBusModel` (targets by address,
  pull-ups, the wire time of each transfer on the module's clock; a missing or vanished device
  NACKs with ``OSError(19)``).
- :class:`LSM9DS0Chip`: both dies (accelerometer/magnetometer "XM" at 0x1D or 0x1E, gyroscope
  "G" at 0x6B or 0x6A), WHO_AM_I (0x49 / 0xD4), the control registers with their reset values,
  output registers computed at read time from the physical readings in the chip's axes with the
  sensitivity of the configured full scale (LSM9DS0 datasheet DocID024763, table 3).
- :class:`MPL115A2Chip`: the coefficient registers (default: the datasheet's example),
  START CONVERSION (0x12) latching Padc and Tadc computed by inverting the datasheet
  compensation (:func:`mpl_pressure_kpa`).

Units: the physical readings in SI (m/s^2, rad/s, uT, kPa) in each chip's own axes.
"""

from __future__ import annotations

import abc
import errno
import math

import numpy as np

G = 9.80665  # standard gravity [m/s^2]: the accelerometer's reading at rest
# Per-read noise standard deviations at noise = 1 (the stream emulator's orders of magnitude).
NOISE = {"accel": 0.02, "gyro": 0.003, "mag": 0.3, "pressure_kPa": 0.03}
# LSM9DS0 sensitivities per full-scale setting (datasheet DocID024763, table 3).
ACCEL_MG_PER_LSB = {0: 0.061, 1: 0.122, 2: 0.183, 3: 0.244, 4: 0.732}  # AFS (CTRL_REG2_XM 5:3)
GYRO_MDPS_PER_LSB = {0: 8.75, 1: 17.5, 2: 70.0, 3: 70.0}  # FS (CTRL_REG4_G 5:4)
MAG_MGAUSS_PER_LSB = {0: 0.08, 1: 0.16, 2: 0.32, 3: 0.48}  # MFS (CTRL_REG6_XM 6:5)
XM_WHO_AM_I, G_WHO_AM_I = 0x49, 0xD4
# The datasheet example coefficients of the MPL115A2 (Freescale AN3785 / datasheet 3.1).
MPL_DATASHEET_COEFFICIENTS = {"a0": 0x3ECE, "b1": 0xB3F9, "b2": 0xC517, "c12": 0x33C8}


def _s16(value: int) -> int:
    return value - 0x10000 if value & 0x8000 else value


# -- clocks ------------------------------------------------------------------------------------


# -- the I2C bus and the chips -----------------------------------------------------------------

class I2CDeviceModel(abc.ABC):
    """A register-file I2C target (the interface each chip model implements): a write sets the
    sub-address (and writes what follows), a read returns bytes from it. ``present = False``:
    it NACKs every transfer."""

    def __init__(self, address: int):
        self.address = address
        self.present = True
        self.pointer = 0

    @abc.abstractmethod
    def write(self, data: bytes) -> None:
        """A write transfer to this target: sub-address, then data."""

    @abc.abstractmethod
    def read(self, n: int) -> bytes:
        """A read transfer of ``n`` bytes from the current sub-address."""


class I2CBusModel:
    """The wire: targets by address, pull-ups, the clock that transfers cost time on."""

    def __init__(self, clock, *, pullups: bool = True):
        self.clock = clock
        self.pullups = pullups
        self.devices: dict[int, I2CDeviceModel] = {}
        self.transfers = 0
        self.nacks = 0

    def add(self, device: I2CDeviceModel) -> None:
        self.devices[device.address] = device

    def _target(self, address: int, nbytes: int, frequency: int) -> I2CDeviceModel:
        self.transfers += 1
        self.clock.advance((1 + nbytes) * 9 / frequency)
        device = self.devices.get(address)
        if device is None or not device.present:
            self.nacks += 1
            raise OSError(errno.ENODEV, "No such device")  # CircuitPython: [Errno 19]
        return device


def _counts(value: float, lsb: float) -> int:
    return int(np.clip(round(value / lsb), -32768, 32767))


class _LSM9DS0Die(I2CDeviceModel):
    """One die of the LSM9DS0: 0x00-0x3F registers, outputs filled by ``refresh`` at read."""

    def __init__(self, address: int, who_am_i: int, resets: dict[int, int], refresh):
        super().__init__(address)
        self.who_am_i, self.resets, self._refresh = who_am_i, resets, refresh
        self.power_on_reset()

    def power_on_reset(self) -> None:
        self.regs = bytearray(0x40)
        self.regs[0x0F] = self.who_am_i
        for reg, value in self.resets.items():
            self.regs[reg] = value
        self.auto_increment = False

    def write(self, data: bytes) -> None:
        if not data:
            return
        self.pointer, self.auto_increment = data[0] & 0x7F, bool(data[0] & 0x80)
        for value in data[1:]:
            if self.pointer != 0x0F and 0x1F <= self.pointer <= 0x3F:
                self.regs[self.pointer] = value  # control registers; outputs are read-only
            if self.auto_increment:
                self.pointer = (self.pointer + 1) & 0x3F

    def read(self, n: int) -> bytes:
        self._refresh(self)
        out = bytearray()
        for _ in range(n):
            out.append(self.regs[self.pointer])
            if self.auto_increment:
                self.pointer = (self.pointer + 1) & 0x3F
        return bytes(out)


class LSM9DS0Chip:
    """The LSM9DS0 MARG (both dies). Physical readings in the CHIP's axes (frame C), SI units:
    ``accel_C`` specific force [m/s^2], ``gyro_C`` angular velocity [rad/s], ``mag_C`` field
    [uT]; optional chip errors ``gyro_bias_C`` [rad/s], ``mag_hard_iron_C`` [uT] and
    ``mag_soft_iron`` (3x3: measured = soft @ true + hard) for calibration tests."""

    def __init__(self, *, xm_address: int = 0x1D, g_address: int = 0x6B, noise: float = 0.0,
                 seed: int = 0):
        self.accel_C = np.array([0.0, 0.0, G])
        self.gyro_C = np.zeros(3)
        self.mag_C = np.array([16.4, 0.0, -53.6])
        self.gyro_bias_C = np.zeros(3)
        self.mag_hard_iron_C = np.zeros(3)
        self.mag_soft_iron = np.eye(3)
        self.temperature_C = 25.0
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)
        # Reset values (datasheet section 8): outputs powered down until configured.
        self.xm = _LSM9DS0Die(xm_address, XM_WHO_AM_I,
                              {0x20: 0x07, 0x24: 0x18, 0x25: 0x20, 0x26: 0x02}, self._refresh_xm)
        self.g = _LSM9DS0Die(g_address, G_WHO_AM_I, {0x20: 0x07}, self._refresh_g)

    @property
    def present(self) -> bool:
        return self.xm.present and self.g.present

    @present.setter
    def present(self, value: bool) -> None:
        """Vanish (False) or come back (True): coming back is a power-on reset."""
        if value and not self.present:
            self.xm.power_on_reset()
            self.g.power_on_reset()
        self.xm.present = self.g.present = bool(value)

    def _noisy(self, v, key):
        v = np.asarray(v, dtype=float)
        return v + self.rng.normal(0.0, self.noise * NOISE[key], 3) if self.noise else v

    def ranges(self) -> tuple[int, int, int]:
        """(AFS, FS, MFS) codes as configured in the registers."""
        return ((self.xm.regs[0x21] >> 3) & 0x7, (self.g.regs[0x23] >> 4) & 0x3,
                (self.xm.regs[0x25] >> 5) & 0x3)

    def lsb(self) -> tuple[float, float, float]:
        """Sensitivities [m/s^2, rad/s, uT per count] of the configured full scales."""
        afs, fs, mfs = self.ranges()
        return (ACCEL_MG_PER_LSB.get(afs, 0.732) * 1e-3 * G,
                math.radians(GYRO_MDPS_PER_LSB[fs] * 1e-3),
                MAG_MGAUSS_PER_LSB[mfs] * 1e-3 * 100.0)

    def _refresh_xm(self, die) -> None:
        a_lsb, _, m_lsb = self.lsb()
        r = die.regs
        accel = np.zeros(3, dtype=int)
        if r[0x20] >> 4:  # AODR != 0: accelerometer on
            a = self._noisy(self.accel_C, "accel")
            accel = [_counts(a[k], a_lsb) if r[0x20] & (1 << k) else 0 for k in range(3)]
        mag = np.zeros(3, dtype=int)
        if r[0x26] & 0x03 == 0:  # MD = 00: continuous conversion
            m = self.mag_soft_iron @ self._noisy(self.mag_C, "mag") + self.mag_hard_iron_C
            mag = [_counts(v, m_lsb) for v in m]
        for k in range(3):
            r[0x28 + 2 * k:0x2A + 2 * k] = int(accel[k]).to_bytes(2, "little", signed=True)
            r[0x08 + 2 * k:0x0A + 2 * k] = int(mag[k]).to_bytes(2, "little", signed=True)
        temp = int(round((self.temperature_C - 21.0) * 8)) & 0x0FFF if r[0x24] & 0x80 else 0
        r[0x05:0x07] = (temp << 4).to_bytes(2, "little")

    def _refresh_g(self, die) -> None:
        _, g_lsb, _ = self.lsb()
        r = die.regs
        gyro = [0, 0, 0]
        if r[0x20] & 0x08:  # PD = 1: normal mode
            w = self._noisy(self.gyro_C, "gyro") + self.gyro_bias_C
            gyro = [_counts(w[k], g_lsb) if r[0x20] & (1 << k) else 0 for k in range(3)]
        for k in range(3):
            r[0x28 + 2 * k:0x2A + 2 * k] = int(gyro[k]).to_bytes(2, "little", signed=True)


def mpl_coefficients(raw: dict[int, int] | dict[str, int]) -> tuple[float, float, float, float]:
    """(a0, b1, b2, c12) from the coefficient registers (datasheet: a0 Q12.3 -> /8, b1 Q2.13
    -> /8192, b2 Q1.14 -> /16384, c12 a 14-bit value in the top of 16 bits, Q0.13 x 2^-9)."""
    return (_s16(raw["a0"]) / 8.0, _s16(raw["b1"]) / 8192.0, _s16(raw["b2"]) / 16384.0,
            (_s16(raw["c12"]) >> 2) / 4194304.0)


def mpl_pressure_kpa(padc: int, tadc: int, coefficients=MPL_DATASHEET_COEFFICIENTS) -> float:
    """The datasheet's compensated pressure [kPa] from the 10-bit Padc and Tadc."""
    a0, b1, b2, c12 = mpl_coefficients(coefficients)
    pcomp = a0 + (b1 + c12 * tadc) * padc + b2 * tadc
    return 50.0 + pcomp * 65.0 / 1023.0


class MPL115A2Chip(I2CDeviceModel):
    """The MPL115A2 barometer at 0x60. ``pressure_kPa`` and ``temperature_C`` are the physical
    values; a START CONVERSION latches the ADC counts that the datasheet compensation turns
    back into them (to the ADCs' 10-bit resolution)."""

    def __init__(self, *, address: int = 0x60, coefficients=None, noise: float = 0.0,
                 seed: int = 1):
        super().__init__(address)
        self.coefficients = dict(coefficients or MPL_DATASHEET_COEFFICIENTS)
        self.pressure_kPa = 101.325
        self.temperature_C = 25.0
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)
        self.conversions = 0
        self.regs = bytearray(0x13)
        for k, name in enumerate(("a0", "b1", "b2", "c12")):
            self.regs[4 + 2 * k:6 + 2 * k] = self.coefficients[name].to_bytes(2, "big")

    def adc(self, pressure_kPa: float, temperature_C: float) -> tuple[int, int]:
        """(Padc, Tadc) for a physical pressure and temperature (10 bit each, clamped)."""
        a0, b1, b2, c12 = mpl_coefficients(self.coefficients)
        tadc = int(np.clip(round(498.0 - 5.35 * (temperature_C - 25.0)), 0, 1023))
        pcomp = (pressure_kPa - 50.0) * 1023.0 / 65.0
        padc = (pcomp - a0 - b2 * tadc) / (b1 + c12 * tadc)
        return int(np.clip(round(padc), 0, 1023)), tadc

    def step_kpa(self) -> float:
        """The pressure of one Padc count at the present temperature [kPa]."""
        a0, b1, b2, c12 = mpl_coefficients(self.coefficients)
        tadc = self.adc(self.pressure_kPa, self.temperature_C)[1]
        return abs(b1 + c12 * tadc) * 65.0 / 1023.0

    def write(self, data: bytes) -> None:
        if not data:
            return
        self.pointer = data[0]
        if data[0] == 0x12:  # START CONVERSIONS (both)
            p = self.pressure_kPa
            if self.noise:
                p += self.rng.normal(0.0, self.noise * NOISE["pressure_kPa"])
            padc, tadc = self.adc(p, self.temperature_C)
            self.regs[0:2] = (padc << 6).to_bytes(2, "big")
            self.regs[2:4] = (tadc << 6).to_bytes(2, "big")
            self.conversions += 1

    def read(self, n: int) -> bytes:
        out = bytes(self.regs[self.pointer + k] if self.pointer + k < 0x12 else 0
                    for k in range(n))
        self.pointer += n
        return out


# -- the other CircuitPython modules -----------------------------------------------------------
