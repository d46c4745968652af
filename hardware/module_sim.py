"""The tactile module's hardware, simulated around its unchanged CircuitPython firmware.

``firmware/code.py`` runs under CPython with Adafruit's real drivers (``adafruit_lsm9ds0``,
``adafruit_mpl115a2``, ``adafruit_bus_device`` from PyPI) between it and register-level fakes of
the chips, and fake CircuitPython modules under it:

- ``board`` (``I2C()``, ``SCL``, ``SDA``, ``LED``), ``busio.I2C`` (``try_lock``, ``writeto``,
  ``readfrom_into``, ``writeto_then_readfrom``, ``scan``; a missing or vanished device NACKs with
  ``OSError(19)``; missing pull-ups raise CircuitPython's RuntimeError), ``digitalio``,
  ``usb_cdc`` (the data channel), ``micropython.const``, and ``time`` on a :class:`FakeClock`
  (or the wall clock, :class:`WallClock`). Each transfer costs its wire time at the bus
  frequency (9 bit times per byte, address byte included) on that clock.
- :class:`LSM9DS0Chip`: both dies (accelerometer/magnetometer "XM" at 0x1D or 0x1E, gyroscope
  "G" at 0x6B or 0x6A), WHO_AM_I (0x49 / 0xD4), the control registers with their reset values
  (CTRL_REG1_XM 0x07, CTRL_REG5_XM 0x18, CTRL_REG6_XM 0x20, CTRL_REG7_XM 0x02, CTRL_REG1_G 0x07:
  powered down until the driver configures them), output registers computed at read time from
  the physical readings in the chip's axes with the sensitivity of the configured full scale
  (LSM9DS0 datasheet DocID024763, table 3), sub-address auto-increment only with bit 7 set.
- :class:`MPL115A2Chip`: the coefficient registers (default: the datasheet's example, a0 0x3ECE,
  b1 0xB3F9, b2 0xC517, c12 0x33C8), START CONVERSION (0x12) latching Padc and Tadc (10 bit,
  left-aligned) computed by inverting the datasheet compensation
  ``Pcomp = a0 + (b1 + c12 Tadc) Padc + b2 Tadc``, ``kPa = 50 + Pcomp 65 / 1023``.
- :class:`SimulatedModule`: one module (chips, bus, clock, USB sink) and the firmware loaded into
  a sandbox of its own (its imports, and those of the drivers, resolve to this module's fakes),
  run for a while on the fake clock: frames go to ``frames_bytes``, console lines to ``console``.
- :class:`FirmwareModule`: the same firmware in a child process on the wall clock, writing to a
  pseudo-terminal (``.port``), with :meth:`~FirmwareModule.set_reading` in the pad frame S, like
  :class:`~palpate.hardware.tactile_emulator.EmulatedTactileModule`. Hardware in the loop uses it
  with ``sensor="firmware"``.

Readings are set in S (SI units: m/s^2, rad/s, uT, kPa) and mapped onto the chip axes by
inverting the firmware's own axis map (its ``ACCEL_AXES``, ``GYRO_AXES``, ``MAG_AXES``).
"""

from __future__ import annotations

import abc
import builtins
import errno
import importlib.util
import math
import os
import re
import select
import sys
import time
import tty
import types
from pathlib import Path

import numpy as np

from palpate.hardware.child_process import ChildServer

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
G = 9.80665

# LSM9DS0 sensitivities per full-scale setting (datasheet DocID024763, table 3).
ACCEL_MG_PER_LSB = {0: 0.061, 1: 0.122, 2: 0.183, 3: 0.244, 4: 0.732}  # AFS (CTRL_REG2_XM 5:3)
GYRO_MDPS_PER_LSB = {0: 8.75, 1: 17.5, 2: 70.0, 3: 70.0}  # FS (CTRL_REG4_G 5:4)
MAG_MGAUSS_PER_LSB = {0: 0.08, 1: 0.16, 2: 0.32, 3: 0.48}  # MFS (CTRL_REG6_XM 6:5)
XM_WHO_AM_I, G_WHO_AM_I = 0x49, 0xD4
# The datasheet example coefficients of the MPL115A2 (Freescale AN3785 / datasheet 3.1).
MPL_DATASHEET_COEFFICIENTS = {"a0": 0x3ECE, "b1": 0xB3F9, "b2": 0xC517, "c12": 0x33C8}
# Per-read noise standard deviations at noise = 1 (the stream emulator's orders of magnitude).
NOISE = {"accel": 0.02, "gyro": 0.003, "mag": 0.3, "pressure_kPa": 0.03}
_SANDBOXED = ("adafruit_lsm9ds0", "adafruit_mpl115a2", "adafruit_bus_device")


class StopFirmware(BaseException):
    """Raised by the clock to end a firmware run (a BaseException: the firmware's own
    ``except Exception`` does not swallow it)."""


def _s16(value: int) -> int:
    return value - 0x10000 if value & 0x8000 else value


# -- clocks ------------------------------------------------------------------------------------

class FakeClock:
    """A simulated monotonic clock [ns]; ``sleep`` and bus transfers advance it.

    ``stop_ns``: a sleep or transfer reaching it raises :class:`StopFirmware`. ``at(t_s, fn)``
    runs ``fn()`` once the clock passes ``t_s`` (events of a test: a chip vanishing, ...).
    """

    def __init__(self, start_ns: int = 1_000_000_000):
        self.ns = int(start_ns)
        self.start_ns = int(start_ns)
        self.stop_ns: int | None = None
        self._events: list[tuple[int, object]] = []
        self.sleeps: list[float] = []

    def monotonic_ns(self) -> int:
        return self.ns

    def monotonic(self) -> float:
        return self.ns * 1e-9

    def at(self, t_s: float, fn) -> None:
        """Run ``fn()`` when the clock passes ``t_s`` seconds after its start."""
        self._events.append((self.start_ns + int(t_s * 1e9), fn))
        self._events.sort(key=lambda e: e[0])

    def advance(self, dt_s: float) -> None:
        target = self.ns + max(0, int(round(dt_s * 1e9)))
        while self._events and self._events[0][0] <= target:
            t, fn = self._events.pop(0)
            self.ns = max(self.ns, t)
            fn()
        target = max(target, self.ns)  # an event may itself have advanced the clock (a stall)
        if self.stop_ns is not None and target >= self.stop_ns:
            self.ns = self.stop_ns
            raise StopFirmware()
        self.ns = target

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(float(seconds))
        self.advance(max(0.0, float(seconds)))


class WallClock:
    """The wall clock; ``sleep`` waits on ``conn`` (the child's command pipe) and lets
    ``on_command`` handle what arrives while the firmware sleeps."""

    def __init__(self, conn=None, on_command=None):
        self._conn, self._on_command = conn, on_command

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def monotonic(self) -> float:
        return time.monotonic()

    def advance(self, dt_s: float) -> None:  # bus transfers: the wall clock moves by itself
        pass

    def sleep(self, seconds: float) -> None:
        deadline = time.monotonic() + max(0.0, float(seconds))
        while True:
            left = deadline - time.monotonic()
            if self._conn is None:
                if left > 0:
                    time.sleep(left)
                return
            ready, _, _ = select.select([self._conn], [], [], max(0.0, left))
            if ready:
                self._on_command()
            elif left <= 0:
                return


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


def _fake_busio(bus: I2CBusModel):
    busio = types.ModuleType("busio")

    class I2C:
        """CircuitPython's busio.I2C on the simulated bus."""

        def __init__(self, scl, sda, *, frequency: int = 100_000, timeout: int = 255):
            if not bus.pullups:
                raise RuntimeError("No pull up found on SDA or SCL; check your wiring")
            self.frequency = int(frequency)
            self._locked = False

        def try_lock(self) -> bool:
            if self._locked:
                return False
            self._locked = True
            return True

        def unlock(self) -> None:
            self._locked = False

        def deinit(self) -> None:
            pass

        def scan(self) -> list[int]:
            return sorted(a for a, d in bus.devices.items() if d.present)

        def writeto(self, address, buffer, *, start=0, end=None):
            data = bytes(buffer[start:end])
            bus._target(address, len(data), self.frequency).write(data)

        def readfrom_into(self, address, buffer, *, start=0, end=None):
            end = len(buffer) if end is None else end
            data = bus._target(address, end - start, self.frequency).read(end - start)
            buffer[start:end] = data

        def writeto_then_readfrom(self, address, out_buffer, in_buffer, *, out_start=0,
                                  out_end=None, in_start=0, in_end=None):
            self.writeto(address, out_buffer, start=out_start, end=out_end)
            self.readfrom_into(address, in_buffer, start=in_start, end=in_end)

    busio.I2C = I2C
    return busio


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

class UsbData:
    """``usb_cdc.data``: the frames go to ``sink(bytes)``."""

    def __init__(self, sink):
        self._sink = sink
        self.connected = True
        self.write_timeout = None
        self.timeout = 1.0

    def write(self, buffer) -> int:
        data = bytes(buffer)
        self._sink(data)
        return len(data)

    @property
    def in_waiting(self) -> int:
        return 0

    def read(self, n: int = 1) -> bytes:
        return b""

    def reset_input_buffer(self) -> None:
        pass


class Pin:
    def __init__(self, name: str):
        self.name = name

    def __repr__(self) -> str:
        return f"board.{self.name}"


def _fake_modules(clock, bus: I2CBusModel, usb: UsbData | None, led_log: list):
    """The CircuitPython modules the firmware and the drivers import, for one module."""
    t = types.ModuleType("time")
    t.monotonic_ns = clock.monotonic_ns
    t.monotonic = clock.monotonic
    t.sleep = clock.sleep
    t.time = time.time

    busio = _fake_busio(bus)
    board = types.ModuleType("board")
    board.SCL, board.SDA, board.LED = Pin("SCL"), Pin("SDA"), Pin("LED")
    singleton: list = []

    def board_i2c():
        """board.I2C(): the STEMMA QT bus, created once (CircuitPython's singleton)."""
        if not singleton:
            singleton.append(busio.I2C(board.SCL, board.SDA))
        return singleton[0]

    board.I2C = board_i2c
    board.STEMMA_I2C = board_i2c

    digitalio = types.ModuleType("digitalio")

    class Direction:
        INPUT, OUTPUT = "INPUT", "OUTPUT"

    class DigitalInOut:
        def __init__(self, pin):
            self.pin = pin
            self.direction = Direction.INPUT
            self._value = False

        @property
        def value(self):
            return self._value

        @value.setter
        def value(self, v):
            v = bool(v)
            if v != self._value or not led_log:
                led_log.append((clock.monotonic_ns(), v))
            self._value = v

    digitalio.Direction, digitalio.DigitalInOut = Direction, DigitalInOut
    usb_cdc = types.ModuleType("usb_cdc")
    usb_cdc.data = usb
    usb_cdc.console = None
    usb_cdc.enable = lambda **kwargs: None
    micropython = types.ModuleType("micropython")
    micropython.const = lambda x: x
    return {"time": t, "busio": busio, "board": board, "digitalio": digitalio,
            "usb_cdc": usb_cdc, "micropython": micropython}


class _Sandbox:
    """Loads the firmware and the Adafruit drivers with their imports resolved to ``fakes``
    (fresh copies of the drivers per sandbox, so several modules can live in one process)."""

    def __init__(self, fakes: dict, console: list):
        self.fakes = fakes
        self.modules: dict[str, types.ModuleType] = {}
        self.builtins = dict(vars(builtins))
        self.builtins["__import__"] = self._import

        def _print(*args, sep=" ", end="\n", **_):
            console.append(sep.join(str(a) for a in args))

        self.builtins["print"] = _print

    def _import(self, name, globals=None, locals=None, fromlist=(), level=0):
        if level == 0 and name in self.fakes:
            return self.fakes[name]
        if level == 0 and name.split(".")[0] in _SANDBOXED:
            module = self._load(name)
            if fromlist:
                for item in fromlist:
                    if not hasattr(module, item) and f"{name}.{item}" not in self.modules:
                        spec = importlib.util.find_spec(f"{name}.{item}")
                        if spec is not None:
                            setattr(module, item, self._load(f"{name}.{item}"))
                return module
            return self._load(name.split(".")[0])
        return builtins.__import__(name, globals, locals, fromlist, level)

    def _load(self, name: str) -> types.ModuleType:
        if name in self.modules:
            return self.modules[name]
        if "." in name:
            parent = self._load(name.rsplit(".", 1)[0])
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ImportError(f"no module named {name!r} (pip install the Adafruit drivers: "
                              "the [test] extras)")
        module = types.ModuleType(name)
        module.__file__ = spec.origin
        module.__builtins__ = self.builtins
        if spec.submodule_search_locations is not None:
            module.__path__ = list(spec.submodule_search_locations)
            module.__package__ = name
        else:
            module.__package__ = name.rpartition(".")[0]
        self.modules[name] = module
        source = Path(spec.origin).read_text(encoding="utf-8")
        exec(compile(source, spec.origin, "exec"), module.__dict__)
        if "." in name:
            setattr(parent, name.rsplit(".", 1)[1], module)
        return module

    def run_file(self, path: Path, source: str, name: str) -> dict:
        namespace = {"__name__": name, "__file__": str(path), "__builtins__": self.builtins}
        exec(compile(source, str(path), "exec"), namespace)
        return namespace


def firmware_source(settings: dict | None = None, firmware_dir: Path = FIRMWARE_DIR) -> str:
    """code.py's text, with ``settings`` (constant name -> Python literal value) written into
    its settings block the way a user edits it (e.g. ``{"RATE_HZ": 50}``)."""
    source = (Path(firmware_dir) / "code.py").read_text(encoding="utf-8")
    for key, value in (settings or {}).items():
        source, n = re.subn(rf"^{key} = .*$", f"{key} = {value!r}", source, count=1,
                            flags=re.MULTILINE)
        if n != 1:
            raise KeyError(f"code.py has no setting {key}")
    return source


def axis_inverse(spec) -> list[tuple[int, int]]:
    """For an axis map ("+x", "-z", ...) of S axis k: (chip index, sign) pairs to go from S
    back to the chip: chip[index] = sign * s[k]."""
    out = []
    for item in spec:
        out.append(("xyz".index(item[-1]), -1 if item[0] == "-" else 1))
    return out


def s_to_chip(v_S, spec) -> np.ndarray:
    """A vector in S -> the chip's axes C under the firmware's axis map ``spec``."""
    v_S = np.asarray(v_S, dtype=float)
    chip = np.zeros(3)
    for k, (index, sign) in enumerate(axis_inverse(spec)):
        chip[index] = sign * v_S[k]
    return chip


class SimulatedModule:
    """One tactile module: chips on a simulated bus, the fake CircuitPython modules, and
    ``firmware/code.py`` loaded (unchanged, or with ``settings``) into its own sandbox.

    Args:
        clock: a :class:`FakeClock` (default) or :class:`WallClock`.
        lsm_addresses: (XM, G) I2C addresses of the LSM9DS0 (SDO pins), None: not fitted.
        mpl: fit the MPL115A2.
        pullups: the bus has pull-up resistors (without them busio.I2C raises, as on the board).
        usb_sink: where ``usb_cdc.data`` writes (default: ``frames_bytes``); None-channel with
            ``usb_data=False`` (boot.py not copied).
        noise, seed: per-read sensor noise (fraction of :data:`NOISE`) and its seed.
    """

    def __init__(self, *, clock=None, lsm_addresses=(0x1D, 0x6B), mpl: bool = True,
                 pullups: bool = True, usb_data: bool = True, usb_sink=None,
                 noise: float = 0.0, seed: int = 0, settings: dict | None = None,
                 firmware_dir: Path = FIRMWARE_DIR):
        self.clock = clock or FakeClock()
        self.bus = I2CBusModel(self.clock, pullups=pullups)
        self.lsm = LSM9DS0Chip(xm_address=(lsm_addresses or (0x1D, 0x6B))[0],
                               g_address=(lsm_addresses or (0x1D, 0x6B))[1], noise=noise,
                               seed=seed)
        self.mpl = MPL115A2Chip(noise=noise, seed=seed + 1)
        if lsm_addresses:
            self.bus.add(self.lsm.xm)
            self.bus.add(self.lsm.g)
        if mpl:
            self.bus.add(self.mpl)
        self.frames_bytes = bytearray()
        self.console: list[str] = []
        self.led: list[tuple[int, bool]] = []
        self.usb = UsbData(usb_sink or self.frames_bytes.extend) if usb_data else None
        self._sandbox = _Sandbox(_fake_modules(self.clock, self.bus, self.usb, self.led),
                                 self.console)
        path = Path(firmware_dir) / "code.py"
        self.firmware = self._sandbox.run_file(path, firmware_source(settings, firmware_dir),
                                               "code")
        self.axes = {k: self.firmware[f"{k.upper()}_AXES"] for k in ("accel", "gyro", "mag")}

    def set_reading(self, *, accel_S=None, gyro_S=None, mag_S=None, pressure_kPa=None,
                    temperature_C=None) -> None:
        """Physical readings in S (m/s^2, rad/s, uT, kPa), mapped onto the chip axes."""
        if accel_S is not None:
            self.lsm.accel_C = s_to_chip(accel_S, self.axes["accel"])
        if gyro_S is not None:
            self.lsm.gyro_C = s_to_chip(gyro_S, self.axes["gyro"])
        if mag_S is not None:
            self.lsm.mag_C = s_to_chip(mag_S, self.axes["mag"])
        if pressure_kPa is not None:
            self.mpl.pressure_kPa = float(pressure_kPa)
        if temperature_C is not None:
            self.mpl.temperature_C = self.lsm.temperature_C = float(temperature_C)

    def run(self, seconds: float) -> None:
        """Run the firmware's main() for ``seconds`` of the fake clock (from now)."""
        if not isinstance(self.clock, FakeClock):
            raise TypeError("run(seconds) needs the FakeClock; the wall clock runs forever")
        self.clock.stop_ns = self.clock.ns + int(seconds * 1e9)
        try:
            self.firmware["main"]()
        except StopFirmware:
            pass

    def run_forever(self) -> None:
        try:
            self.firmware["main"]()
        except StopFirmware:
            pass


# -- the firmware on a pseudo-terminal ---------------------------------------------------------

def _serve(conn, settings: dict, noise: float, seed: int, chip_errors: dict | None = None):
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    stats = {"sent": 0, "lost": 0}

    def sink(data: bytes) -> None:
        try:
            os.write(master, data)
            stats["sent"] += 1
        except (BlockingIOError, OSError):
            stats["lost"] += 1  # nobody reading, the pty buffer is full: lost, as on a UART

    restore: dict[str, float] = {}

    def on_command():
        try:
            command, args = conn.recv()
        except EOFError:
            raise StopFirmware() from None
        if command == "close":
            conn.send(None)
            raise StopFirmware()
        if command == "reading":  # one-way: hardware in the loop sends 100 per second
            module.set_reading(**args[0])
            return
        try:
            if command == "vanish":
                chip, seconds = args
                getattr(module, chip).present = False
                restore[chip] = time.monotonic() + seconds
                conn.send(None)
            elif command == "stats":
                conn.send({**stats, "console": list(module.console[-20:])})
            else:
                conn.send(ValueError(f"unknown command {command!r}"))
        except Exception as error:  # returned to the caller, who raises it
            conn.send(error)

    class Clock(WallClock):
        def sleep(self, seconds):
            super().sleep(seconds)
            now = time.monotonic()
            for chip, t in list(restore.items()):
                if now >= t:
                    getattr(module, chip).present = True
                    del restore[chip]

    module = SimulatedModule(clock=Clock(conn, on_command), usb_sink=sink, noise=noise,
                             seed=seed, settings=settings)
    for key, value in (chip_errors or {}).items():
        setattr(module.lsm, key, np.asarray(value, dtype=float))
    conn.send(os.ttyname(slave))
    try:
        module.run_forever()
    finally:
        os.close(master)
        os.close(slave)


class FirmwareModule(ChildServer):
    """``firmware/code.py`` on the wall clock in a child process, streaming to a pty (``port``).

    Same use as :class:`~palpate.hardware.tactile_emulator.EmulatedTactileModule`:
    :meth:`set_reading` sets the physical readings in S; :meth:`vanish` makes a chip stop
    answering for a while (``"lsm"`` or ``"mpl"``).
    """

    def __init__(self, *, rate_hz: float = 100.0, seed: int = 0, noise: float = 0.0,
                 settings: dict | None = None, chip_errors: dict | None = None):
        """``chip_errors``: LSM9DS0 errors to inject (``gyro_bias_C`` [rad/s],
        ``mag_hard_iron_C`` [uT], ``mag_soft_iron`` 3x3; see :class:`LSM9DS0Chip`)."""
        settings = dict(settings or {})
        if rate_hz != 100.0:
            settings.setdefault("RATE_HZ", float(rate_hz))
        errors = {k: np.asarray(v, dtype=float).tolist() for k, v in (chip_errors or {}).items()}
        unknown = set(errors) - {"gyro_bias_C", "mag_hard_iron_C", "mag_soft_iron"}
        if unknown:
            raise ValueError(f"unknown chip errors {sorted(unknown)}")
        super().__init__(_serve, (settings, float(noise), seed, errors),
                         name="tactile-module firmware")
        self.port: str = self.hello
        self.rate_hz = rate_hz

    def set_reading(self, **reading) -> None:
        """Readings from now on: accel_S, gyro_S, mag_S (3,), pressure_kPa, temperature_C."""
        self._conn.send(("reading", ({k: (np.asarray(v, dtype=float).tolist()
                                          if np.ndim(v) else float(v))
                                      for k, v in reading.items()},)))

    def vanish(self, chip: str, seconds: float) -> None:
        """Chip ``"lsm"`` or ``"mpl"`` stops answering for ``seconds`` (then power-on reset)."""
        if chip not in ("lsm", "mpl"):
            raise ValueError(f"chip {chip!r} is not 'lsm' or 'mpl'")
        self._call("vanish", chip, float(seconds))

    def inject(self, kind: str, count: float = 1) -> None:
        """The stream emulator's faults that a real module can have: ``"nan"`` (a failed read:
        the LSM9DS0 stops answering for ``count`` frames' worth of time) and ``"stale"``
        (both chips missing for ``count`` seconds still sends marked frames; the host sees NaN
        frames, which its watchdog treats as a fault)."""
        if kind == "nan":
            self.vanish("lsm", count / self.rate_hz)
        elif kind == "stale":
            self.vanish("lsm", count)
        else:
            raise ValueError(f"fault kind {kind!r}: the firmware module supports 'nan', 'stale'")

    def stats(self) -> dict:
        return self._call("stats")


def _main_check():  # pragma: no cover - a manual look: python -m palpate.hardware.module_sim
    module = SimulatedModule()
    module.run(0.05)
    print(len(module.frames_bytes), "bytes;", "\n".join(module.console))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main_check())
