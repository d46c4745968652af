# palpate tactile module firmware, code.py (CircuitPython 9).
#
# Board: Adafruit Feather RP2040 (product 4884). Its STEMMA QT connector is the board's I2C
# bus (board.SDA = GP2, board.SCL = GP3, 3.3 V; board.I2C() at 100 kHz, opened here at
# I2C_FREQUENCY_HZ); the red LED on GP13 is board.LED. The two sensors of the pad
# (thesis 3.1) sit on that I2C bus: an LSM9DS0 MARG (accelerometer + magnetometer at 0x1D or
# 0x1E, gyroscope at 0x6B or 0x6A: both address pairs are tried) and an MPL115A2 barometer
# (0x60), read with Adafruit's own drivers (adafruit_lsm9ds0, adafruit_mpl115a2, which need
# adafruit_bus_device) copied into CIRCUITPY/lib. Wiring, flashing: docs/module.md.
#
# What it does: samples both chips on a fixed schedule from the monotonic clock (slot k at
# t0 + k / RATE_HZ: late slots never shift the ones after, so the rate never drifts), maps the
# chip axes onto the pad frame S (docs/ARCHITECTURE.md: z_S out of the pad face) and writes one
# 31-byte frame per slot to the USB data channel (boot.py enables it). The frame format is
# documented in docs/hardware.md:
#
#   A5 5A | seq u16 | t_us u32 | ranges u8 | accel 3 x i16 | gyro 3 x i16 | mag 3 x i16 |
#   pressure u16 | CRC-16/CCITT-FALSE u16 of bytes 2..28        (little-endian)
#
# seq is the schedule slot number (mod 2^16): a slot the firmware could not serve shows up on
# the host as a gap, like a frame lost on the wire. t_us is the clock when the slot's reads
# began. A chip that fails a read is sent as "no reading" (int16 -32768 for its axes, pressure
# 0xFFFF) and re-initialised every RETRY_S seconds; a chip missing at boot gives marked frames
# from the start. While a chip is missing the LED blinks at 2 Hz (lit steadily: all well). The
# loop never ends and never raises: it cannot crash-loop.

# ---- settings -------------------------------------------------------------------------------
RATE_HZ = 100  # frames per second (the MPL115A2 read takes ~5 ms: keep RATE_HZ <= 150)
ACCEL_RANGE_G = 2  # one of 2, 4, 6, 8, 16
GYRO_RANGE_DPS = 245  # one of 245, 500, 2000
MAG_RANGE_GAUSS = 2  # one of 2, 4, 8, 12
# Chip axis mapped onto each axis of S: ("+x", "+y", "+z") means x_S = +x_chip, ... Write e.g.
# ("-y", "+x", "+z") for a chip turned 90 deg about z_S. One tuple per sensor of the LSM9DS0.
ACCEL_AXES = ("+x", "+y", "+z")
GYRO_AXES = ("+x", "+y", "+z")
MAG_AXES = ("+x", "+y", "+z")
LSM9DS0_ADDRESSES = ((0x1D, 0x6B), (0x1E, 0x6A))  # (accel/mag, gyro): SDO pins high, low
MPL115A2_ADDRESS = 0x60
I2C_FREQUENCY_HZ = 400_000  # both chips allow 400 kHz; at board.I2C()'s 100 kHz a sample's
# transfers take ~3.3 ms instead of ~0.8 ms (plus the MPL115A2's 5 ms conversion wait)
RETRY_S = 1.0  # re-initialise a missing chip this often [s]
BLINK_S = 0.25  # LED half-period while a chip is missing [s]
# ----------------------------------------------------------------------------------------------

import struct
import time

import board
import busio
import digitalio
import usb_cdc

import adafruit_lsm9ds0
import adafruit_mpl115a2
from adafruit_bus_device.i2c_device import I2CDevice

SYNC = b"\xa5\x5a"
FRAME_SIZE = 31
NO_READING_I16 = -32768
NO_READING_U16 = 0xFFFF
# Range codes of the frame's ranges byte (docs/hardware.md) and the driver's register values.
_ACCEL = {2: (0, adafruit_lsm9ds0.ACCELRANGE_2G), 4: (1, adafruit_lsm9ds0.ACCELRANGE_4G),
          6: (2, adafruit_lsm9ds0.ACCELRANGE_6G), 8: (3, adafruit_lsm9ds0.ACCELRANGE_8G),
          16: (4, adafruit_lsm9ds0.ACCELRANGE_16G)}
_GYRO = {245: (0, adafruit_lsm9ds0.GYROSCALE_245DPS), 500: (1, adafruit_lsm9ds0.GYROSCALE_500DPS),
         2000: (2, adafruit_lsm9ds0.GYROSCALE_2000DPS)}
_MAG = {2: (0, adafruit_lsm9ds0.MAGGAIN_2GAUSS), 4: (1, adafruit_lsm9ds0.MAGGAIN_4GAUSS),
        8: (2, adafruit_lsm9ds0.MAGGAIN_8GAUSS), 12: (3, adafruit_lsm9ds0.MAGGAIN_12GAUSS)}
_I2C_ERRORS = (OSError, RuntimeError, ValueError)  # NACK / bus error, bad WHO_AM_I, no device


def _crc_table():
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return table


_CRC = _crc_table()


def crc16_ccitt(data, start, end):
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of data[start:end]."""
    crc = 0xFFFF
    for i in range(start, end):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC[((crc >> 8) ^ data[i]) & 0xFF]
    return crc


def parse_axes(spec):
    """("+x", "-z", ...) -> ((chip index, sign), ...) for the S axes x, y, z."""
    out = []
    for item in spec:
        sign = -1 if item[0] == "-" else 1
        out.append(("xyz".index(item[-1]), sign))
    if sorted(i for i, _ in out) != [0, 1, 2]:
        raise ValueError("an axis map must use each chip axis once: " + repr(spec))
    return tuple(out)


def map_axes(raw, axes, out, at):
    """Chip counts ``raw`` -> S counts written to out[at:at + 3] (saturating, never the
    no-reading value for a real reading)."""
    for k in range(3):
        index, sign = axes[k]
        v = sign * raw[index]
        out[at + k] = 32767 if v > 32767 else (-32767 if v < -32767 else v)


class _LSM9DS0(adafruit_lsm9ds0.LSM9DS0_I2C):
    """Adafruit's LSM9DS0 I2C driver at a chosen address pair (its own __init__ uses only the
    default pair 0x1D / 0x6B)."""

    def __init__(self, i2c, xm_address, g_address):  # pylint: disable=super-init-not-called
        self._gyro_device = I2CDevice(i2c, g_address)
        self._xm_device = I2CDevice(i2c, xm_address)
        adafruit_lsm9ds0.LSM9DS0.__init__(self)


class Module:
    """The sensors, their state and the frame being built."""

    def __init__(self):
        self.accel_axes = parse_axes(ACCEL_AXES)
        self.gyro_axes = parse_axes(GYRO_AXES)
        self.mag_axes = parse_axes(MAG_AXES)
        self.i2c = None
        self.lsm = None
        self.mpl = None
        self.ranges = _ACCEL[ACCEL_RANGE_G][0] | _GYRO[GYRO_RANGE_DPS][0] << 3 \
            | _MAG[MAG_RANGE_GAUSS][0] << 5
        self.next_retry_ns = 0
        self.failures = 0  # failed chip reads and initialisations since boot
        self.counts = [0] * 10  # accel, gyro, mag (S, counts), pressure count
        self.frame = bytearray(FRAME_SIZE)

    def ok(self):
        return self.lsm is not None and self.mpl is not None

    def connect(self, now_ns):
        """(Re)initialise whatever is missing; at most once per RETRY_S."""
        if self.ok() or now_ns < self.next_retry_ns:
            return
        self.next_retry_ns = now_ns + int(RETRY_S * 1e9)
        try:
            if self.i2c is None:
                self.i2c = busio.I2C(board.SCL, board.SDA, frequency=I2C_FREQUENCY_HZ)
        except _I2C_ERRORS as error:  # e.g. "No pull up found on SDA or SCL"
            self._report("I2C bus", error)
            return
        if self.lsm is None:
            for xm, g in LSM9DS0_ADDRESSES:
                try:
                    lsm = _LSM9DS0(self.i2c, xm, g)
                    lsm.accel_range = _ACCEL[ACCEL_RANGE_G][1]
                    lsm.gyro_scale = _GYRO[GYRO_RANGE_DPS][1]
                    lsm.mag_gain = _MAG[MAG_RANGE_GAUSS][1]
                    self.ranges = self._read_ranges(lsm)
                    self.lsm = lsm
                    print("LSM9DS0 at 0x%02x / 0x%02x, ranges 0x%02x" % (xm, g, self.ranges))
                    break
                except _I2C_ERRORS as error:
                    last = error
            else:
                self._report("LSM9DS0", last)
        if self.mpl is None:
            try:
                self.mpl = adafruit_mpl115a2.MPL115A2(self.i2c, address=MPL115A2_ADDRESS)
                print("MPL115A2 at 0x%02x" % MPL115A2_ADDRESS)
            except _I2C_ERRORS as error:
                self._report("MPL115A2", error)

    def _read_ranges(self, lsm):
        """The ranges byte from the chip's own registers (what it really measures with)."""
        accel = [code for code, reg in _ACCEL.values() if reg == lsm.accel_range]
        gyro = [code for code, reg in _GYRO.values() if reg == lsm.gyro_scale]
        mag = [code for code, reg in _MAG.values() if reg == lsm.mag_gain]
        if not (accel and gyro and mag):
            raise RuntimeError("LSM9DS0 range registers read back an unknown setting")
        return accel[0] | gyro[0] << 3 | mag[0] << 5

    def _report(self, what, error):
        self.failures += 1
        print("%s: %s (retrying every %g s)" % (what, error, RETRY_S))

    def sample(self):
        """Read every chip into self.counts; a failed chip gives its no-reading values."""
        c = self.counts
        if self.lsm is not None:
            try:
                map_axes(self.lsm.read_accel_raw(), self.accel_axes, c, 0)
                map_axes(self.lsm.read_gyro_raw(), self.gyro_axes, c, 3)
                map_axes(self.lsm.read_mag_raw(), self.mag_axes, c, 6)
            except _I2C_ERRORS as error:
                self.lsm = None
                self._report("LSM9DS0 read", error)
        if self.lsm is None:
            for k in range(9):
                c[k] = NO_READING_I16
        if self.mpl is not None:
            try:
                p_kpa = self.mpl.pressure / 10.0  # the driver returns hPa
                # Back to the compensated count Pcomp: kPa = 50 + Pcomp * 65 / 1023.
                count = int(round((p_kpa - 50.0) * 1023.0 / 65.0))
                c[9] = 0 if count < 0 else (1023 if count > 1023 else count)
            except _I2C_ERRORS as error:
                self.mpl = None
                self._report("MPL115A2 read", error)
        if self.mpl is None:
            c[9] = NO_READING_U16

    def encode(self, seq, t_us):
        """The 31-byte frame of the last sample (docs/hardware.md)."""
        f = self.frame
        c = self.counts
        struct.pack_into("<BBHIB9hH", f, 0, 0xA5, 0x5A, seq & 0xFFFF, t_us & 0xFFFFFFFF,
                         self.ranges, c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8],
                         c[9])
        struct.pack_into("<H", f, FRAME_SIZE - 2, crc16_ccitt(f, 2, FRAME_SIZE - 2))
        return f


def main():
    led = None
    try:
        led = digitalio.DigitalInOut(board.LED)
        led.direction = digitalio.Direction.OUTPUT
    except Exception as error:  # pylint: disable=broad-except
        print("no status LED:", error)
    port = usb_cdc.data
    if port is None:
        print("usb_cdc.data is off: copy boot.py to CIRCUITPY and reset the board")
    else:
        port.write_timeout = 0  # never block when the host does not read: the frame is lost
    module = Module()
    period_ns = int(round(1e9 / RATE_HZ))
    t0 = time.monotonic_ns()
    slot = 0
    while True:
        try:
            now = time.monotonic_ns()
            module.connect(now)
            module.sample()
            frame = module.encode(slot, now // 1000)
            if port is not None and port.connected:
                port.write(frame)
            if led is not None:
                led.value = module.ok() and port is not None or (now // int(BLINK_S * 1e9)) % 2
        except Exception as error:  # pylint: disable=broad-except
            module.failures += 1
            print("loop:", error)
        # The next slot on the fixed grid; slots already past are skipped, not crammed in.
        now = time.monotonic_ns()
        slot += 1
        if now >= t0 + slot * period_ns:
            slot = (now - t0) // period_ns + 1
        wait_ns = t0 + slot * period_ns - now
        time.sleep(wait_ns / 1e9)


if __name__ == "__main__":
    main()
