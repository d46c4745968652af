"""The tactile module's frame format, parser, watchdog, and the LeafSystem against the emulator."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from palpate.errors import SafetyStop
from palpate.hardware import tactile_stream as ts
from palpate.hardware.tactile_emulator import DEFAULT_READING, EmulatedTactileModule

# Emulated devices on the wall clock: run apart from CPU-heavy tests (Makefile's second phase).
pytestmark = pytest.mark.realtime

G = ts.G


def frame(seq=0, accel=(0.1, -0.2, G), gyro=(0.01, 0.0, -0.02), mag=(16.0, 3.0, -53.0),
          p=101.3, **ranges):
    return ts.encode_frame(seq, 1234567, accel, gyro, mag, p, **ranges)


# -- the format ----------------------------------------------------------------------------------

def test_frame_layout_and_crc():
    f = frame(seq=0x0102)
    assert len(f) == ts.FRAME_SIZE == 31
    assert f[:2] == b"\xa5\x5a" and f[2:4] == b"\x02\x01"
    assert int.from_bytes(f[4:8], "little") == 1234567
    # CRC-16/CCITT-FALSE check value of "123456789" is 0x29B1 (the catalogue's reference).
    assert ts.crc16_ccitt(b"123456789") == 0x29B1
    assert int.from_bytes(f[-2:], "little") == ts.crc16_ccitt(f[2:-2])


def test_decode_scales_within_one_lsb():
    [s] = ts.FrameParser().feed(frame())
    assert s.seq == 0 and s.t_mcu_s == pytest.approx(1.234567)
    np.testing.assert_allclose(s.accel_S, [0.1, -0.2, G], atol=ts.ACCEL_LSB[0] / 2)
    np.testing.assert_allclose(s.gyro_S, [0.01, 0.0, -0.02], atol=ts.GYRO_LSB[0] / 2)
    np.testing.assert_allclose(s.mag_S, [16.0, 3.0, -53.0], atol=ts.MAG_LSB[0] / 2)
    assert abs(s.pressure_kPa - 101.3) <= ts.PRESSURE_KPA_PER_COUNT / 2
    # LSM9DS0 +-2 g: 0.061 mg per LSB; +-245 dps: 8.75 mdps; +-2 gauss: 0.08 mgauss = 0.008 uT.
    assert ts.ACCEL_LSB[0] == pytest.approx(0.061e-3 * G)
    assert ts.GYRO_LSB[0] == pytest.approx(math.radians(8.75e-3))
    assert ts.MAG_LSB[0] == pytest.approx(0.008)


def test_ranges_select_the_scale():
    [s] = ts.FrameParser().feed(frame(accel=(0, 0, 6 * G), gyro=(0, 0, 8.0), accel_range=3,
                                      gyro_range=2, mag_range=1))
    assert s.accel_S[2] == pytest.approx(6 * G, abs=ts.ACCEL_LSB[3])
    assert s.gyro_S[2] == pytest.approx(8.0, abs=ts.GYRO_LSB[2])
    # At +-2 g the same reading saturates at the int16 limit.
    [s2] = ts.FrameParser().feed(frame(accel=(0, 0, 6 * G)))
    assert s2.accel_S[2] == pytest.approx(32767 * ts.ACCEL_LSB[0])


def test_no_reading_sentinel_decodes_to_nan():
    [s] = ts.FrameParser().feed(frame(gyro=(float("nan"), 0, 0), p=float("nan")))
    assert math.isnan(s.gyro_S[0]) and math.isnan(s.pressure_kPa) and not s.finite()


def test_sequence_gaps_count_as_dropped_and_wrap():
    parser = ts.FrameParser()
    out = parser.feed(frame(65534) + frame(65535) + frame(0) + frame(3) + frame(4))
    assert [s.seq for s in out] == [65534, 65535, 0, 3, 4]
    assert parser.dropped == 2 and parser.corrupt == 0
    parser.feed(frame(1))  # the microcontroller restarted
    assert parser.restarts == 1 and parser.dropped == 2


def test_resynchronises_after_garbage_split_anywhere():
    stream = b"\x5a\xa5\x00\xa5" + frame(0) + b"\xa5\x5a\x01\x02" + frame(1) + frame(2)
    for cut in range(len(stream)):
        parser = ts.FrameParser()
        out = parser.feed(stream[:cut]) + parser.feed(stream[cut:])
        assert [s.seq for s in out] == [0, 1, 2], cut
        assert parser.dropped == 0


def test_a_frame_with_a_bad_field_is_corrupt_even_with_a_valid_crc():
    body = bytearray(frame()[2:-2])
    body[6] = 0x80  # ranges bit 7 set
    bad = ts.SYNC + bytes(body) + ts.crc16_ccitt(bytes(body)).to_bytes(2, "little")
    parser = ts.FrameParser()
    assert parser.feed(bad) == [] and parser.corrupt >= 1


@given(st.integers(0, ts.FRAME_SIZE - 1), st.integers(1, 255), st.integers(0, 65535))
def test_parser_never_accepts_a_corrupted_frame(where, flip, seq):
    bad = bytearray(frame(seq))
    bad[where] ^= flip
    parser = ts.FrameParser()
    out = parser.feed(bytes(bad) + frame((seq + 1) & 0xFFFF))
    # Only the good frame after it is accepted (CRC-16 detects every single-byte error).
    assert [s.seq for s in out] == [(seq + 1) & 0xFFFF]


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=80), max_size=10))
def test_parser_never_crashes_and_only_returns_valid_frames(chunks):
    parser = ts.FrameParser()
    for chunk in chunks:
        for s in parser.feed(chunk):
            assert isinstance(s, ts.TactileSample)
            again = ts.encode_frame(s.seq, round(s.t_mcu_s * 1e6), s.accel_S, s.gyro_S, s.mag_S,
                                    s.pressure_kPa)
            assert len(again) == ts.FRAME_SIZE
    assert parser.frames + parser.corrupt <= sum(len(c) for c in chunks) // 2 + 1


def test_watchdog_trips_on_stale_and_on_nan_and_latches():
    w = ts.WatchdogState(timeout_s=0.2, last_valid_wall_s=0.0)
    [good] = ts.FrameParser().feed(frame())
    assert w.update([good], 0.1) == [good] and not w.tripped
    w.update([], 0.25)
    assert not w.tripped  # 0.15 s since the last valid frame
    w.update([], 0.31)
    assert w.tripped and "no valid frame for 0.210 s" in w.reason
    w.update([good], 0.32)
    assert w.tripped  # latched
    w2 = ts.WatchdogState(timeout_s=0.2, last_valid_wall_s=0.0)
    [nan] = ts.FrameParser().feed(frame(gyro=(float("nan"), 0, 0)))
    assert w2.update([nan], 0.01) == [] and w2.tripped and "NaN" in w2.reason


# -- against the emulated module -----------------------------------------------------------------

@pytest.fixture(scope="module")
def module():
    with EmulatedTactileModule(rate_hz=200.0, seed=5) as m:
        yield m


@pytest.fixture
def emulated(module):
    module.clear()
    return module


def _collect(stream, seconds):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        out += stream.poll()
        time.sleep(0.003)
    return out


def test_reader_receives_the_stream_at_its_rate(emulated):
    stream = ts.TactileStream(emulated.port)
    try:
        stream.wait_for_sample(2.0)
        t0 = time.monotonic()
        samples = _collect(stream, 0.5)
        elapsed = time.monotonic() - t0
        # 200 Hz for 0.5 s: about 100 frames (scheduling on a loaded machine: wide margin).
        assert 0.6 * 200 * elapsed <= len(samples) <= 1.2 * 200 * elapsed + 5
        assert stream.parser.dropped == 0 and stream.parser.corrupt == 0
        accel = np.mean([s.accel_S for s in samples], axis=0)
        np.testing.assert_allclose(accel, DEFAULT_READING["accel_S"], atol=0.02)
        emulated.set_reading(pressure_kPa=104.0)
        time.sleep(0.05)
        later = _collect(stream, 0.1)
        assert abs(np.mean([s.pressure_kPa for s in later]) - 104.0) < 0.1
    finally:
        stream.close()


def test_drops_and_corruption_are_counted_and_never_passed_on(emulated):
    stream = ts.TactileStream(emulated.port)
    try:
        stream.wait_for_sample(2.0)
        emulated.inject("drop", 3)
        emulated.inject("corrupt", 2)
        emulated.inject("garbage", 2)
        samples = _collect(stream, 0.3)
        assert stream.parser.dropped >= 3 + 2  # corrupt frames also leave sequence gaps
        assert stream.parser.corrupt >= 2
        seqs = [s.seq for s in samples]
        assert len(set(seqs)) == len(seqs) and all(s.finite() for s in samples)
    finally:
        stream.close()


def test_bad_port_is_a_clear_error():
    with pytest.raises(SafetyStop, match="cannot open the tactile module's port /dev/palpate-nx"):
        ts.TactileStream("/dev/palpate-nx")


def _run(system, seconds):
    simulator = Simulator(system)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    simulator.AdvanceTo(seconds)
    return simulator.get_context()


def test_system_outputs_the_stream_and_health(emulated):
    stream = ts.TactileStream(emulated.port)
    try:
        system = ts.TactileStreamSystem(stream, timeout_s=0.1)
        context = _run(system, 0.3)
        accel = system.GetOutputPort("imu_accel_S").Eval(context)
        assert abs(accel[2] - G) < 0.1
        mag = system.GetOutputPort("imu_mag_S").Eval(context)
        np.testing.assert_allclose(mag, DEFAULT_READING["mag_S"], atol=1.5)
        assert abs(system.GetOutputPort("pressure_kPa").Eval(context)[0] - 101.325) < 0.2
        health = dict(zip(ts.HEALTH_FIELDS, system.GetOutputPort("stream_health").Eval(context)))
        assert health["frames"] >= 30 and health["tripped"] == 0 and health["age_s"] < 0.1
        assert system.GetOutputPort("sensor_fault").Eval(context)[0] == 0
    finally:
        stream.close()


@pytest.mark.parametrize("kind, amount, reason", [("stale", 0.4, "no valid frame"),
                                                  ("nan", 1, "NaN")])
def test_watchdog_trips_on_a_stale_stream_or_nan(emulated, kind, amount, reason):
    stream = ts.TactileStream(emulated.port)
    try:
        system = ts.TactileStreamSystem(stream, timeout_s=0.1)
        simulator = Simulator(system)
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        simulator.AdvanceTo(0.05)
        gyro_before = system.GetOutputPort("imu_gyro_S").Eval(simulator.get_context()).copy()
        emulated.inject(kind, amount)
        simulator.AdvanceTo(0.35)
        context = simulator.get_context()
        assert system.GetOutputPort("sensor_fault").Eval(context)[0] == 1
        assert reason in system.watchdog(context).reason
        assert system.GetOutputPort("sensor_fault_reason").Eval(context) == \
            f"{emulated.port}: {system.watchdog(context).reason}"
        assert not system.watchdog(system.CreateDefaultContext()).tripped
        # The held outputs stay finite: the NaN never reaches them.
        assert np.all(np.isfinite(system.GetOutputPort("imu_gyro_S").Eval(context)))
        assert np.all(np.abs(gyro_before) < 0.05)
    finally:
        stream.close()


def unplug(serial_port) -> None:
    """Make an open pyserial port behave as a device that vanished: its descriptor now refers
    to a pty whose other side is closed (a hung-up tty: EIO on every call, like a USB adapter
    pulled out)."""
    import os

    master, slave = os.openpty()
    os.dup2(slave, serial_port.fileno())
    os.close(slave)
    os.close(master)


def test_an_unplugged_port_trips_the_watchdog_naming_the_port(emulated):
    stream = ts.TactileStream(emulated.port)
    try:
        system = ts.TactileStreamSystem(stream, timeout_s=0.1)
        simulator = Simulator(system)
        simulator.Initialize()
        simulator.AdvanceTo(0.05)
        unplug(stream.serial)
        with pytest.raises(ts.StreamPortError, match=f"{emulated.port}: the port failed"):
            stream.poll()
        simulator.AdvanceTo(0.1)  # no exception out of the system: its watchdog trips
        context = simulator.get_context()
        assert system.GetOutputPort("sensor_fault").Eval(context)[0] == 1
        assert "the port failed (OSError" in system.watchdog(context).reason
        assert "unplugged" in system.watchdog(context).reason
    finally:
        stream.close()  # never raises on a vanished port
