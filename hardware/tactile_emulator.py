"""An emulated tactile module: frames of :mod:`palpate.hardware.tactile_stream` on a pty.

A child process writes one frame every 1 / rate_hz seconds (like the module's microcontroller,
which streams whether or not anyone listens: when the pty buffer is full, frames are lost, as on
a UART). Readings come from :meth:`EmulatedTactileModule.set_reading` (hardware in the loop:
the simulated station's sensors) or default to the pad at rest, flat: accelerometer +g along
z_S, gyroscope 0, an earth field of 56 uT at 73 deg dip, 101.325 kPa, each with seeded white
noise.

Fault injection (:meth:`~EmulatedTactileModule.inject`): ``drop`` (skip frames: sequence gaps),
``corrupt`` (flip a byte in frames: CRC failures), ``garbage`` (random bytes between frames),
``nan`` (no-reading sentinels in frames) and ``stale`` (stop sending for a while).
"""

from __future__ import annotations

import math
import os
import select
import time
import tty

import numpy as np

from palpate.hardware import tactile_stream as ts
from palpate.hardware.child_process import ChildServer, next_command

_DIP = math.radians(73.0)
DEFAULT_READING = {
    "accel_S": [0.0, 0.0, ts.G],
    "gyro_S": [0.0, 0.0, 0.0],
    "mag_S": [56.0 * math.cos(_DIP), 0.0, -56.0 * math.sin(_DIP)],
    "pressure_kPa": 101.325,
}
# Per-sample noise standard deviations (LSM9DS0 / MPL115A2 orders of magnitude).
NOISE = {"accel_S": 0.02, "gyro_S": 0.003, "mag_S": 0.3, "pressure_kPa": 0.03}
FAULT_KINDS = ("drop", "corrupt", "garbage", "nan", "stale")


def _serve(conn, rate_hz: float, seed: int, noise: float):
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    conn.send(os.ttyname(slave))
    rng = np.random.default_rng(seed)
    reading = {k: np.array(v, dtype=float) for k, v in DEFAULT_READING.items()}
    faults: dict[str, int] = {}
    stale_until = 0.0
    period = 1.0 / rate_hz
    seq = 0
    t0 = time.monotonic()
    next_t = t0
    sent = lost = 0
    try:
        while True:
            timeout = max(0.0, next_t - time.monotonic())
            ready, _, _ = select.select([conn], [], [], timeout)
            if ready:
                received = next_command(conn)
                if received is None:
                    return
                command, args = received
                if command == "reading":  # one-way (no reply): hardware in the loop sends 100/s
                    for key, value in args[0].items():
                        reading[key] = np.array(value, dtype=float)
                    continue
                elif command == "inject":
                    kind, count = args
                    if kind == "stale":
                        stale_until = time.monotonic() + count
                    else:
                        faults[kind] = faults.get(kind, 0) + count
                elif command == "clear":
                    faults.clear()
                    stale_until = 0.0
                    reading = {k: np.array(v, dtype=float) for k, v in DEFAULT_READING.items()}
                elif command == "stats":
                    conn.send({"sent": sent, "lost": lost, "seq": seq})
                    continue
                elif command == "unplug":  # the USB cable pulled: the pty hangs up for good
                    if master is not None:
                        os.close(master)
                        os.close(slave)
                        master = slave = None
                conn.send(None)
                continue
            now = time.monotonic()
            if now < next_t:
                continue
            next_t += period
            if next_t < now - 10 * period:  # we were descheduled: do not burst to catch up
                next_t = now + period
            if now < stale_until or master is None:
                continue
            values = {}
            for key, value in reading.items():
                extra = rng.normal(0.0, noise * NOISE[key], np.shape(value)) if noise else 0.0
                values[key] = value + extra
            if faults.get("nan"):
                faults["nan"] -= 1
                values["gyro_S"] = np.array([np.nan, 0.0, 0.0])
            frame = ts.encode_frame(seq, int((now - t0) * 1e6), values["accel_S"],
                                    values["gyro_S"], values["mag_S"],
                                    float(values["pressure_kPa"]))
            seq = (seq + 1) & 0xFFFF
            if faults.get("drop"):
                faults["drop"] -= 1
                continue
            if faults.get("corrupt"):
                faults["corrupt"] -= 1
                i = int(rng.integers(2, ts.FRAME_SIZE))
                frame = frame[:i] + bytes([frame[i] ^ 0x41]) + frame[i + 1:]
            if faults.get("garbage"):
                faults["garbage"] -= 1
                frame = bytes(rng.integers(0, 256, 13, dtype=np.uint8).tolist()) + frame
            try:
                os.write(master, frame)
                sent += 1
            except BlockingIOError:
                lost += 1  # nobody reading and the pty buffer is full: the frame is lost
            except OSError:
                lost += 1
    finally:
        if master is not None:
            os.close(master)
            os.close(slave)


class EmulatedTactileModule(ChildServer):
    """The module's stream served on a pty by a child process; ``port`` is the slave path."""

    def __init__(self, *, rate_hz: float = ts.DEFAULT_RATE_HZ, seed: int = 0, noise: float = 1.0):
        """``noise`` scales the per-sample noise of :data:`NOISE` (0: none)."""
        super().__init__(_serve, (rate_hz, seed, float(noise)), name="tactile-module emulator")
        self.port: str = self.hello
        self.rate_hz = rate_hz

    def set_reading(self, **reading) -> None:
        """Set the readings sent from now on: accel_S, gyro_S, mag_S (3,), pressure_kPa."""
        unknown = set(reading) - set(DEFAULT_READING)
        if unknown:
            raise ValueError(f"unknown readings {sorted(unknown)}; use {sorted(DEFAULT_READING)}")
        self._conn.send(("reading", ({k: np.asarray(v, dtype=float).tolist()
                                      for k, v in reading.items()},)))

    def inject(self, kind: str, count: float = 1) -> None:
        """Inject ``count`` frames of ``kind`` ("stale": ``count`` seconds without frames)."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {kind!r} is not one of {FAULT_KINDS}")
        self._call("inject", kind, count)

    def clear(self) -> None:
        """No faults, default readings."""
        self._call("clear")

    def unplug(self) -> None:
        """Pull the module's cable: the pty hangs up for good (the host reads EOF, its writes
        fail with EIO, the port's path disappears)."""
        self._call("unplug")

    def stats(self) -> dict:
        return self._call("stats")

