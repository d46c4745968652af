"""The tactile module's serial stream: the frame format, its parser, the reader and a LeafSystem.

The module's microcontroller samples the LSM9DS0 MARG and the MPL115A2 barometer (thesis 3.2)
and sends one frame per sample set over its serial port. The format (documented with units in
docs/hardware.md) is 31 bytes, little-endian::

    offset size field
     0     2    sync          0xA5 0x5A
     2     2    seq           uint16, +1 per frame (wraps); a gap is a dropped frame
     4     4    t_us          uint32, the microcontroller's clock [us] (wraps after 71.6 min)
     8     1    ranges        bits 0-2 accelerometer range (0: +-2, 1: +-4, 2: +-6, 3: +-8,
                              4: +-16 g), bits 3-4 gyroscope (0: +-245, 1: +-500, 2: +-2000 dps),
                              bits 5-6 magnetometer (0: +-2, 1: +-4, 2: +-8, 3: +-12 gauss),
                              bit 7 zero
     9     6    accel x,y,z   int16 counts, specific force in S
    15     6    gyro x,y,z    int16 counts, w_WS_S
    21     6    mag x,y,z     int16 counts, field in S
    27     2    pressure      uint16: the compensated 10-bit count 0..1023 over 50..115 kPa
    29     2    crc           CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2..28

The firmware maps the chip axes onto S (docs/ARCHITECTURE.md). A failed chip read is sent as
the "no reading" sentinel (int16 -32768, pressure 0xFFFF) and decodes to NaN. Scales are the
LSM9DS0 datasheet sensitivities (DocID024763, table 3) and the MPL115A2 transfer function
(kPa = 50 + count * 65 / 1023).

- :func:`encode_frame` / :class:`FrameParser` (pure): the parser resynchronises on the sync
  bytes after garbage, counts dropped frames (sequence gaps) and corrupt frames (CRC or field
  check failed) and never passes either on.
- :class:`TactileStream`: the serial port reader (pyserial, non-blocking).
- :class:`TactileStreamSystem`: the LeafSystem with the simulated sensors' output ports
  ``imu_accel_S`` [m/s^2], ``imu_gyro_S`` [rad/s], ``imu_mag_S`` [uT], ``pressure_kPa`` [kPa],
  plus ``stream_health`` and the watchdog ``sensor_fault``.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import termios
import time

import numpy as np
import serial
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from palpate.errors import SafetyStop
from palpate.hardware.crc import crc16_table, crc16_update
from palpate.hardware.framing import seek_marker
from palpate.ports import acquire_port, release_port

SYNC = b"\xa5\x5a"
FRAME_SIZE = 31
_BODY = struct.Struct("<HIB9hH")  # seq, t_us, ranges, accel/gyro/mag counts, pressure
NO_READING_I16 = -32768
NO_READING_U16 = 0xFFFF

G = 9.80665
# LSM9DS0 sensitivities per range code: [m/s^2 per LSB], [rad/s per LSB], [uT per LSB].
ACCEL_RANGES_G = (2, 4, 6, 8, 16)
ACCEL_LSB = tuple(x * 1e-3 * G for x in (0.061, 0.122, 0.183, 0.244, 0.732))
GYRO_RANGES_DPS = (245, 500, 2000)
GYRO_LSB = tuple(x * 1e-3 * math.pi / 180 for x in (8.75, 17.50, 70.0))
MAG_RANGES_GAUSS = (2, 4, 8, 12)
MAG_LSB = tuple(x * 1e-3 * 100.0 for x in (0.08, 0.16, 0.32, 0.48))  # 1 gauss = 100 uT
# MPL115A2 (10-bit): 50..115 kPa.
PRESSURE_MIN_KPA = 50.0
PRESSURE_KPA_PER_COUNT = 65.0 / 1023.0
DEFAULT_RATE_HZ = 100.0


_CRC_TABLE = crc16_table(0x1021)


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, init 0xFFFF, no reflection, no final XOR."""
    return crc16_update(_CRC_TABLE, data, 0xFFFF)


def ranges_byte(accel: int = 0, gyro: int = 0, mag: int = 0) -> int:
    """The ``ranges`` field from the three range codes (see the module docstring)."""
    return (accel & 0x7) | (gyro & 0x3) << 3 | (mag & 0x3) << 5


@dataclasses.dataclass(frozen=True)
class TactileSample:
    """One decoded frame, in SI units and the sensor frame S (NaN: no reading)."""

    seq: int
    t_mcu_s: float  # the microcontroller's clock [s]
    accel_S: np.ndarray  # specific force [m/s^2], (3,)
    gyro_S: np.ndarray  # w_WS_S [rad/s], (3,)
    mag_S: np.ndarray  # magnetic field [uT], (3,)
    pressure_kPa: float
    ranges: int = 0  # the frame's ranges byte (range codes, see the module docstring)

    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.accel_S)) and np.all(np.isfinite(self.gyro_S))
                    and np.all(np.isfinite(self.mag_S)) and math.isfinite(self.pressure_kPa))


def _counts(values, lsb: float) -> list[int]:
    out = []
    for v in values:
        if not math.isfinite(v):
            out.append(NO_READING_I16)
        else:
            out.append(int(np.clip(round(v / lsb), -32767, 32767)))
    return out


def encode_frame(seq: int, t_us: int, accel_S, gyro_S, mag_S, pressure_kPa: float, *,
                 accel_range: int = 0, gyro_range: int = 0, mag_range: int = 0) -> bytes:
    """One frame from readings in SI units (NaN becomes the no-reading sentinel); saturates."""
    if math.isfinite(pressure_kPa):
        count = int(np.clip(round((pressure_kPa - PRESSURE_MIN_KPA) / PRESSURE_KPA_PER_COUNT),
                            0, 1023))
    else:
        count = NO_READING_U16
    body = _BODY.pack(seq & 0xFFFF, int(t_us) & 0xFFFFFFFF,
                      ranges_byte(accel_range, gyro_range, mag_range),
                      *_counts(accel_S, ACCEL_LSB[accel_range]),
                      *_counts(gyro_S, GYRO_LSB[gyro_range]),
                      *_counts(mag_S, MAG_LSB[mag_range]), count)
    crc = crc16_ccitt(body)
    return SYNC + body + crc.to_bytes(2, "little")


def decode_body(body: bytes) -> TactileSample | None:
    """Decode bytes 2..28 of a frame whose CRC passed; None if a field is invalid."""
    seq, t_us, ranges, *rest = _BODY.unpack(body)
    a, g, m = ranges & 0x7, (ranges >> 3) & 0x3, (ranges >> 5) & 0x3
    if ranges & 0x80 or a >= len(ACCEL_LSB) or g >= len(GYRO_LSB) or m >= len(MAG_LSB):
        return None
    pressure = rest[9]
    if pressure == NO_READING_U16:
        p_kPa = float("nan")
    elif pressure > 1023:
        return None
    else:
        p_kPa = PRESSURE_MIN_KPA + pressure * PRESSURE_KPA_PER_COUNT
    raw = np.array(rest[:9], dtype=float)
    raw[raw == NO_READING_I16] = np.nan
    return TactileSample(seq=seq, t_mcu_s=t_us * 1e-6, accel_S=raw[0:3] * ACCEL_LSB[a],
                         gyro_S=raw[3:6] * GYRO_LSB[g], mag_S=raw[6:9] * MAG_LSB[m],
                         pressure_kPa=p_kPa, ranges=ranges)


class FrameParser:
    """Byte stream -> :class:`TactileSample` list. Pure; keeps counters.

    Counters: ``frames`` (valid frames returned), ``dropped`` (frames missing by their sequence
    numbers), ``corrupt`` (candidate frames at a sync pair whose CRC or fields failed; they are
    skipped one byte at a time so the next real frame is found), ``discarded`` (bytes skipped),
    ``restarts`` (a sequence jump backwards: the microcontroller restarted, not counted as drops).
    """

    def __init__(self):
        self._buf = bytearray()
        self.frames = 0
        self.dropped = 0
        self.corrupt = 0
        self.discarded = 0
        self.restarts = 0
        self.last_seq: int | None = None

    def feed(self, data: bytes) -> list[TactileSample]:
        self._buf.extend(data)
        buf = self._buf
        out: list[TactileSample] = []
        while True:
            self.discarded += seek_marker(buf, SYNC)  # at a sync pair, or at most its 1st byte
            if len(buf) < FRAME_SIZE:
                break
            body = bytes(buf[2:FRAME_SIZE - 2])
            crc = buf[FRAME_SIZE - 2] | buf[FRAME_SIZE - 1] << 8
            sample = decode_body(body) if crc16_ccitt(body) == crc else None
            if sample is None:
                self.corrupt += 1
                self.discarded += 1
                del buf[0]
                continue
            del buf[:FRAME_SIZE]
            if self.last_seq is not None:
                gap = (sample.seq - self.last_seq - 1) & 0xFFFF
                if gap >= 0x8000:
                    self.restarts += 1
                else:
                    self.dropped += gap
            self.last_seq = sample.seq
            self.frames += 1
            out.append(sample)
        return out


class TactileStream:
    """The module's serial port (pyserial, non-blocking): :meth:`poll` returns new samples."""

    def __init__(self, port: str, baudrate: int = 115_200):
        self.port = port
        self._held = False
        # One palpate process per stream: "PORT is in use by palpate (pid N)".
        acquire_port(port, what="the tactile module's stream")
        try:
            self.serial = serial.Serial(port=port, baudrate=baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as error:
            release_port(port)
            raise SafetyStop(f"cannot open the tactile module's port {port}: {error}; check "
                             "--sensor-port and that the module is plugged in") from error
        self._held = True
        try:
            self.serial.reset_input_buffer()
        except (OSError, termios.error, ValueError) as error:
            self.close()
            raise StreamPortError(f"tactile module on {port}: the port failed ({error}; "
                                  "unplugged or without power?)") from error
        self.parser = FrameParser()

    def poll(self) -> list[TactileSample]:
        """New valid samples; a failed port (unplugged) raises :class:`StreamPortError`."""
        try:
            n = self.serial.in_waiting
            data = self.serial.read(n) if n else b""
        except (OSError, termios.error, ValueError) as error:
            raise StreamPortError(f"tactile module on {self.port}: the port failed "
                                  f"({type(error).__name__}: {error}; unplugged or without "
                                  "power?)") from error
        return self.parser.feed(data) if data else []

    def wait_for_sample(self, timeout_s: float) -> TactileSample:
        """Block until a valid frame arrives (preflight: the stream is alive)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            samples = self.poll()
            if samples:
                return samples[-1]
            time.sleep(0.002)
        p = self.parser
        raise SafetyStop(f"tactile module on {self.port}: no valid frame within {timeout_s:g} s "
                         f"({p.corrupt} corrupt, {p.discarded} bytes discarded); check the "
                         "--sensor-port, the baud rate and the module's power")

    def close(self) -> None:
        """Close the port; never raises (a vanished port has nothing more to say)."""
        try:
            self.serial.close()
        except Exception:
            pass
        if self._held:
            self._held = False
            release_port(self.port)


class StreamPortError(SafetyStop):
    """The tactile module's serial port itself failed (unplugged, no power)."""


@dataclasses.dataclass
class WatchdogState:
    """The watchdog's pure core: stale or non-finite readings trip it; it stays tripped."""

    timeout_s: float
    last_valid_wall_s: float
    tripped: bool = False
    reason: str = ""
    nan_frames: int = 0

    def update(self, samples: list[TactileSample], now_s: float) -> list[TactileSample]:
        """Return the finite samples; trip on a non-finite one or on staleness."""
        good = []
        for s in samples:
            if s.finite():
                good.append(s)
                self.last_valid_wall_s = now_s
            else:
                self.nan_frames += 1
                self._trip(f"frame {s.seq} holds a NaN reading (a sensor read failed)")
        if now_s - self.last_valid_wall_s > self.timeout_s:
            self._trip(f"no valid frame for {now_s - self.last_valid_wall_s:.3f} s "
                       f"(stream_timeout_s = {self.timeout_s:g})")
        return good

    def _trip(self, reason: str) -> None:
        if not self.tripped:
            self.tripped = True
            self.reason = reason


HEALTH_FIELDS = ("frames", "dropped", "corrupt", "nan_frames", "age_s", "tripped")


class TactileStreamSystem(LeafSystem):
    """Drake shell over a :class:`TactileStream`, polled every ``period_s`` (wall clock).

    Outputs (sample-and-hold of the newest valid frame): ``imu_accel_S`` (3,) [m/s^2],
    ``imu_gyro_S`` (3,) [rad/s], ``imu_mag_S`` (3,) [uT], ``pressure_kPa`` (1,) [kPa];
    ``stream_health`` (6,): frames, dropped, corrupt, NaN frames, age of the newest valid frame
    [s], tripped (0/1); ``imu_frame`` (2,): the sequence number and the microcontroller's time
    stamp [s] of the newest valid frame (freshness is judged by these, never by the values: a
    healthy sensor at rest may read the same counts frame after frame); ``sensor_fault`` (1,):
    1 once the watchdog tripped (stale for longer
    than ``timeout_s`` or a NaN reading), latched; ``sensor_fault_reason`` (str, abstract): why
    it tripped, prefixed by the port ("" while it has not). Dropped, corrupt and NaN frames
    never reach the outputs: they hold the last valid reading.

    State in the Context: the readings and health (discrete) and the :class:`WatchdogState`
    (abstract; :meth:`watchdog`), both written by one periodic unrestricted update. The serial
    port and its frame parser are the device, not state.
    """

    def __init__(self, stream: TactileStream, *, timeout_s: float, period_s: float = 0.005,
                 first: TactileSample | None = None, clock=time.monotonic):
        super().__init__()
        self.stream = stream
        self._clock = clock
        if first is None:
            first = stream.wait_for_sample(max(1.0, 5 * timeout_s))
        initial = np.concatenate([first.accel_S, first.gyro_S, first.mag_S,
                                  [first.pressure_kPa], np.zeros(len(HEALTH_FIELDS))])
        self._state = self.DeclareDiscreteState(BasicVector(initial))
        self._frame = self.DeclareDiscreteState(BasicVector([float(first.seq), first.t_mcu_s]))
        self._watchdog = self.DeclareAbstractState(AbstractValue.Make(
            WatchdogState(timeout_s=timeout_s, last_valid_wall_s=clock())))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        for name, lo, hi in (("imu_accel_S", 0, 3), ("imu_gyro_S", 3, 6), ("imu_mag_S", 6, 9),
                             ("pressure_kPa", 9, 10),
                             ("stream_health", 10, 10 + len(HEALTH_FIELDS))):
            self.DeclareVectorOutputPort(name, hi - lo, self._slice(lo, hi),
                                         prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "imu_frame", 2, lambda ctx, out: out.SetFromVector(
                ctx.get_discrete_state(self._frame).value()),
            prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("sensor_fault", 1, self._fault,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareAbstractOutputPort(
            "sensor_fault_reason", lambda: AbstractValue.Make(""), self._reason,
            prerequisites_of_calc={self.xa_ticket()})

    def watchdog(self, context) -> WatchdogState:
        """The watchdog's state in this system's ``context`` (read only)."""
        return context.get_abstract_state(self._watchdog).get_value()

    def _slice(self, lo: int, hi: int):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state).value()[lo:hi])
        return calc

    def _fault(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state).value()[-1])

    def _reason(self, context, output):
        reason = self.watchdog(context).reason
        output.set_value(f"{self.stream.port}: {reason}" if reason else "")

    def _update(self, context, state):
        x = context.get_discrete_state(self._state).value().copy()
        watchdog = dataclasses.replace(self.watchdog(context))
        now = self._clock()
        try:
            samples = self.stream.poll()
        except StreamPortError as error:  # a vanished port trips the watchdog, named
            watchdog._trip(str(error).split(": ", 1)[1])
            samples = []
        good = watchdog.update(samples, now)
        if good:
            s = good[-1]
            x[0:10] = np.concatenate([s.accel_S, s.gyro_S, s.mag_S, [s.pressure_kPa]])
            state.get_mutable_discrete_state(self._frame).SetFromVector([float(s.seq),
                                                                         s.t_mcu_s])
        p = self.stream.parser
        x[10:] = [p.frames, p.dropped, p.corrupt, watchdog.nan_frames,
                  now - watchdog.last_valid_wall_s, float(watchdog.tripped)]
        state.get_mutable_discrete_state(self._state).SetFromVector(x)
        state.get_mutable_abstract_state(self._watchdog).set_value(watchdog)
