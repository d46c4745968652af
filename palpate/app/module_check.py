"""Bring-up of the tactile module: is its stream there, healthy and plausible? (``palpate module
check``).

:func:`check_module` listens to the module's serial port for a few seconds, parses the frames
(:mod:`palpate.hardware.tactile_stream`) and returns a :class:`ModuleCheck`: frame rate (frames
received per second of host time, and schedule slots per second of the module's clock), dropped
and corrupt (CRC-failed) frames, the ranges byte in words, the live readings in SI units in the
pad frame S (mean and spread), the share of frames each chip marked as failed, and one plain
sentence per problem found:

- the port cannot be opened (wrong port, permissions);
- nothing arrives (not the module, code.py not running, or the REPL console port of a
  CircuitPython board instead of its data port: the console is silent until spoken to);
- text arrives (the console port, or boot.py missing so that code.py's messages are all there
  is), or bytes without a valid frame (a UART adapter at the wrong baud rate, other firmware);
- frames are missing or corrupt; a chip marks its readings as failed (wiring, power, address);
- readings implausible for a module at rest (gravity, the Earth's field, the air pressure).

:func:`plot_check` writes the recorded seconds as a PNG (accelerometer, gyroscope,
magnetometer, pressure against time).
"""

from __future__ import annotations

import dataclasses
import io
import math
import time
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import serial

from palpate.errors import input_error
from palpate.fileio import atomic_write_bytes
from palpate.hardware import tactile_stream as ts
from palpate.ports import hold_port

EXPECTED_RATE_HZ = ts.DEFAULT_RATE_HZ
# Plausibility at rest (frame S, SI units).
GRAVITY_TOLERANCE = 0.1  # |accel| within 10 % of g
EARTH_FIELD_UT = (20.0, 70.0)  # the geomagnetic field is 25-65 uT at the surface
AIR_PRESSURE_KPA = (70.0, 110.0)  # sea level to about 3000 m
STILL_GYRO_RAD_S = 0.1  # a module at rest reads less than this (bias included)


@dataclasses.dataclass
class ModuleCheck:
    """What :func:`check_module` found (frame S, SI units)."""

    port: str
    seconds: float
    bytes_received: int = 0
    frames: int = 0
    dropped: int = 0
    corrupt: int = 0
    discarded: int = 0
    restarts: int = 0
    rate_hz: float = 0.0  # valid frames per second of host time
    slot_rate_hz: float = float("nan")  # schedule slots per second of the module's clock
    ranges: str = ""
    failed_imu: float = 0.0  # share of frames with the LSM9DS0 marked as failed
    failed_pressure: float = 0.0  # share of frames with the MPL115A2 marked as failed
    mean: dict = dataclasses.field(default_factory=dict)
    std: dict = dataclasses.field(default_factory=dict)
    problems: list = dataclasses.field(default_factory=list)
    samples: list = dataclasses.field(default_factory=list, repr=False)
    host_t: list = dataclasses.field(default_factory=list, repr=False)

    @property
    def ok(self) -> bool:
        return not self.problems


def describe_ranges(byte: int) -> str:
    """The ranges byte in words, e.g. ``"+-2 g, +-245 dps, +-2 gauss"``."""
    a, g, m = byte & 0x7, (byte >> 3) & 0x3, (byte >> 5) & 0x3
    return (f"+-{ts.ACCEL_RANGES_G[a]} g, +-{ts.GYRO_RANGES_DPS[g]} dps, "
            f"+-{ts.MAG_RANGES_GAUSS[m]} gauss")


def _looks_like_text(data: bytes) -> bool:
    if not data:
        return False
    printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in data)
    return printable / len(data) > 0.9


def check_module(port: str, *, seconds: float = 3.0, baudrate: int = 115_200,
                 expected_rate_hz: float = EXPECTED_RATE_HZ, clock=time.monotonic,
                 sleep=time.sleep) -> ModuleCheck:
    """Listen to ``port`` for ``seconds`` and diagnose the module's stream (module docstring).
    ``baudrate`` and ``seconds`` are checked first: a sentence naming the range."""


    if isinstance(baudrate, bool) or not isinstance(baudrate, int) or \
            not 1200 <= baudrate <= 10_500_000:
        raise input_error(f"--baud is {baudrate!r}", where="--baud",
                          fix="give the stream's speed in bit/s from 1200 to 10500000 (the "
                              "module's firmware: 115200)")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds)
            and 0.2 <= seconds <= 600):
        raise input_error(f"--seconds is {seconds!r}", where="--seconds",
                          fix="listen for 0.2 to 600 s (3 is plenty)")


    with hold_port(port, what="the tactile module's stream"):  # never beside a running deploy
        return _check(serial, port, seconds, baudrate, expected_rate_hz, clock, sleep)


def _check(serial, port, seconds, baudrate, expected_rate_hz, clock, sleep) -> ModuleCheck:
    report = ModuleCheck(port=port, seconds=float(seconds))
    try:
        link = serial.Serial(port=port, baudrate=baudrate, timeout=0)
    except (serial.SerialException, OSError, ValueError) as error:
        report.problems.append(
            f"cannot open {port}: {error}. Wrong port? The module is a USB serial device "
            "(on Linux /dev/ttyACM*, the data port is usually the second one; `ls "
            "/dev/serial/by-id` names them); you may need to be in the dialout group.")
        return report
    parser = ts.FrameParser()
    head = bytearray()  # the first bytes, to tell text from noise
    try:
        link.reset_input_buffer()
        t0 = clock()
        while clock() - t0 < seconds:
            n = link.in_waiting
            data = link.read(n) if n else b""
            if data:
                report.bytes_received += len(data)
                if len(head) < 4096:
                    head.extend(data[:4096 - len(head)])
                now = clock() - t0
                for s in parser.feed(data):
                    report.samples.append(s)
                    report.host_t.append(now)
            sleep(0.005)
        elapsed = max(clock() - t0, 1e-9)
    finally:
        link.close()
    report.frames, report.dropped, report.corrupt = parser.frames, parser.dropped, parser.corrupt
    report.discarded, report.restarts = parser.discarded, parser.restarts
    report.rate_hz = report.frames / elapsed
    _diagnose(report, bytes(head), baudrate, expected_rate_hz)
    return report


def _diagnose(r: ModuleCheck, head: bytes, baudrate: int, expected_rate_hz: float) -> None:
    p = r.problems
    if r.bytes_received == 0:
        p.append(f"no data on {r.port} in {r.seconds:g} s: the module is not streaming. Check "
                 "the USB cable, that boot.py, code.py and lib/ are on the CIRCUITPY drive (the "
                 "LED lights when code.py runs), and that this is the DATA port: the console "
                 "port of the same board is silent (try the other /dev/ttyACM*).")
        return
    if r.frames == 0:
        if _looks_like_text(head):
            text = head.decode("ascii", "replace").strip().splitlines()
            p.append(f"{r.port} sends text, not frames ({text[-1][:60]!r}): this is the "
                     "CircuitPython console (REPL) port; use the board's data port (usually "
                     "the next /dev/ttyACM number). If there is no second port, boot.py is "
                     "missing from CIRCUITPY: copy it and reset the board.")
        else:
            p.append(f"{r.bytes_received} bytes from {r.port} but no valid frame: wrong baud "
                     f"rate (a USB-serial adapter must run at {baudrate} bit/s; the "
                     "module's USB port ignores the rate) or not the palpate firmware.")
        return
    samples = r.samples
    if len(samples) >= 2 and samples[-1].t_mcu_s > samples[0].t_mcu_s:
        span = (samples[-1].seq - samples[0].seq) & 0xFFFF or len(samples) - 1
        r.slot_rate_hz = span / (samples[-1].t_mcu_s - samples[0].t_mcu_s)
    r.ranges = describe_ranges(samples[-1].ranges)
    imu_failed = [not (np.all(np.isfinite(s.accel_S)) and np.all(np.isfinite(s.gyro_S))
                       and np.all(np.isfinite(s.mag_S))) for s in samples]
    p_failed = [not math.isfinite(s.pressure_kPa) for s in samples]
    r.failed_imu, r.failed_pressure = float(np.mean(imu_failed)), float(np.mean(p_failed))
    channels = {"accel_S": np.array([s.accel_S for s in samples]),
                "gyro_S": np.array([s.gyro_S for s in samples]),
                "mag_S": np.array([s.mag_S for s in samples]),
                "pressure_kPa": np.array([[s.pressure_kPa] for s in samples])}
    for key, values in channels.items():
        good = values[np.all(np.isfinite(values), axis=1)]
        r.mean[key] = good.mean(axis=0).tolist() if len(good) else [float("nan")] * values.shape[1]
        r.std[key] = good.std(axis=0).tolist() if len(good) else [float("nan")] * values.shape[1]
    expected = r.seconds * expected_rate_hz
    received = r.frames + r.dropped
    if r.dropped > max(2, 0.02 * received):
        p.append(f"{r.dropped} of {received} frames were lost ({100 * r.dropped / received:.0f} "
                 "%): a USB hub or cable dropping data, a host too busy to read, or the "
                 "firmware missing its slots (RATE_HZ too high for the reads).")
    if r.corrupt > max(2, 0.01 * received):
        p.append(f"{r.corrupt} corrupt frames (CRC check failed): electrical noise on a UART "
                 "link or a wrong baud rate; over USB this points to other firmware writing to "
                 "the data port.")
    if r.rate_hz < 0.8 * expected_rate_hz and r.dropped <= max(2, 0.02 * received):
        p.append(f"{r.rate_hz:.0f} frames/s, expected {expected_rate_hz:g}: the firmware's "
                 "RATE_HZ is set lower, or the stream stalls (see the LED).")
    del expected
    if r.failed_imu > 0:
        p.append(f"the LSM9DS0 reported failures in {100 * r.failed_imu:.0f} % of the frames "
                 "(no reading): it does not answer on I2C at 0x1D/0x6B or 0x1E/0x6A. Check "
                 "SDA/SCL, 3.3 V and GND on its STEMMA QT cable, the pull-ups, and its SDO "
                 "address pins.")
    if r.failed_pressure > 0:
        p.append(f"the MPL115A2 reported failures in {100 * r.failed_pressure:.0f} % of the "
                 "frames (no reading): it does not answer on I2C at 0x60. Check its wiring, "
                 "3.3 V, and that its SHDN pin is not pulled low.")
    a = np.asarray(r.mean["accel_S"])
    if np.all(np.isfinite(a)) and abs(np.linalg.norm(a) - ts.G) > GRAVITY_TOLERANCE * ts.G:
        p.append(f"the accelerometer reads |a| = {np.linalg.norm(a):.2f} m/s^2 at rest, "
                 f"expected {ts.G:.2f}: keep the module still during the check; otherwise the "
                 "chip or its range setting is wrong.")
    w = np.asarray(r.mean["gyro_S"])
    if np.all(np.isfinite(w)) and np.linalg.norm(w) > STILL_GYRO_RAD_S:
        p.append(f"the gyroscope reads {np.linalg.norm(w):.3f} rad/s at rest: keep the module "
                 "still during the check, or its bias is large (run palpate calibrate).")
    m = np.linalg.norm(np.asarray(r.mean["mag_S"]))
    if math.isfinite(m) and not EARTH_FIELD_UT[0] <= m <= EARTH_FIELD_UT[1]:
        p.append(f"the magnetometer reads {m:.1f} uT, the Earth's field is 25-65 uT: a "
                 "magnet, motor or steel nearby, or a hard-iron offset (run palpate "
                 "calibrate).")
    pk = r.mean["pressure_kPa"][0]
    if math.isfinite(pk) and not AIR_PRESSURE_KPA[0] <= pk <= AIR_PRESSURE_KPA[1]:
        p.append(f"the barometer reads {pk:.1f} kPa, outside the air pressure range "
                 f"{AIR_PRESSURE_KPA[0]:g}-{AIR_PRESSURE_KPA[1]:g} kPa: the pad is pressed, "
                 "or the chip is damaged.")


def format_check(r: ModuleCheck) -> str:
    """The report as lines for a person."""
    lines = [f"module on {r.port}: {r.bytes_received} bytes in {r.seconds:g} s, "
             f"{r.frames} valid frames ({r.rate_hz:.1f} /s), {r.dropped} dropped, "
             f"{r.corrupt} corrupt (CRC), {r.restarts} restarts"]
    if r.frames:
        lines.append(f"  schedule: {r.slot_rate_hz:.2f} slots/s on the module's clock; ranges "
                     f"{r.ranges}; chip failures: LSM9DS0 {100 * r.failed_imu:.0f} %, MPL115A2 "
                     f"{100 * r.failed_pressure:.0f} %")
        for key, unit in (("accel_S", "m/s^2"), ("gyro_S", "rad/s"), ("mag_S", "uT"),
                          ("pressure_kPa", "kPa")):
            mean = ", ".join(f"{v:+.3f}" for v in r.mean[key])
            std = ", ".join(f"{v:.3f}" for v in r.std[key])
            lines.append(f"  {key:13s} mean ({mean}) {unit}, std ({std})")
    if r.problems:
        lines += [f"problem: {text}" for text in r.problems]
    else:
        lines.append("all well: the module streams valid frames at the expected rate")
    return "\n".join(lines)


def plot_check(r: ModuleCheck, path: Path) -> Path:
    """The recorded seconds as a PNG: the three MARG sensors in S and the pressure, over host
    time [s]."""
    matplotlib.use("Agg")


    t = np.asarray(r.host_t)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    series = (("accel_S", "specific force [m/s$^2$]"), ("gyro_S", "angular velocity [rad/s]"),
              ("mag_S", "magnetic field [uT]"))
    for ax, (key, label) in zip(axes, series):
        v = np.array([getattr(s, key) for s in r.samples]) if r.samples else np.zeros((0, 3))
        for k, name in enumerate("xyz"):
            ax.plot(t, v[:, k] if len(v) else [], label=f"{name}$_S$", lw=0.8)
        ax.set_ylabel(label)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[3].plot(t, [s.pressure_kPa for s in r.samples], color="k", lw=0.8)
    axes[3].set_ylabel("pressure [kPa]")
    axes[3].set_xlabel("host time [s]")
    axes[3].grid(alpha=0.3)
    axes[0].set_title(f"tactile module on {r.port}: {r.frames} frames, {r.dropped} dropped, "
                      f"{r.corrupt} corrupt")
    fig.tight_layout()

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path
