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
The chips and the wire are register-level fakes in :mod:`palpate.hardware.chip_fakes`
(re-exported here):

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

import builtins
import importlib.util
import os
import re
import select
import sys
import time
import tty
import types
from pathlib import Path

import numpy as np

from palpate.hardware.child_process import ChildServer, next_command
# The chips and the wire are in chip_fakes; re-exported here, where the tests and the firmware
# sandbox have always found them.
from palpate.hardware.chip_fakes import (ACCEL_MG_PER_LSB, G_WHO_AM_I, GYRO_MDPS_PER_LSB,  # noqa: F401
                                         MAG_MGAUSS_PER_LSB, MPL_DATASHEET_COEFFICIENTS, NOISE,
                                         G, XM_WHO_AM_I, I2CBusModel, I2CDeviceModel,
                                         LSM9DS0Chip, MPL115A2Chip, mpl_coefficients,
                                         mpl_pressure_kpa)

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
_SANDBOXED = ("adafruit_lsm9ds0", "adafruit_mpl115a2", "adafruit_bus_device")


class StopFirmware(BaseException):
    """Raised by the clock to end a firmware run (a BaseException: the firmware's own
    ``except Exception`` does not swallow it)."""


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
        received = next_command(conn)
        if received is None:
            raise StopFirmware()
        command, args = received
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
