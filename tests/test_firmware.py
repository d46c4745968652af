"""The tactile module's firmware (firmware/code.py, boot.py), unchanged, under CPython: Adafruit's
real drivers over register-level fakes of the LSM9DS0 and MPL115A2 (palpate.hardware.module_sim),
frames parsed by palpate.hardware.tactile_stream."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from palpate.hardware import module_sim as ms
from palpate.hardware import tactile_stream as ts


def _samples(module):
    parser = ts.FrameParser()
    samples = parser.feed(bytes(module.frames_bytes))
    return samples, parser


def _raw_frames(module):
    data = bytes(module.frames_bytes)
    assert len(data) % ts.FRAME_SIZE == 0
    return [data[i:i + ts.FRAME_SIZE] for i in range(0, len(data), ts.FRAME_SIZE)]


def test_mpl115a2_fake_reproduces_the_datasheet_example_through_the_real_driver():
    # Datasheet example: a0 0x3ECE, b1 0xB3F9, b2 0xC517, c12 0x33C8, Padc 410, Tadc 507
    # -> Pcomp 733.2 -> 96.59 kPa.
    assert ms.mpl_pressure_kpa(410, 507) == pytest.approx(96.59, abs=0.01)
    module = ms.SimulatedModule()
    module.mpl.adc = lambda p, t: (410, 507)
    driver = module._sandbox._load("adafruit_mpl115a2")
    i2c = module._sandbox.fakes["busio"].I2C(None, None)
    sensor = driver.MPL115A2(i2c)
    assert sensor.pressure / 10 == pytest.approx(96.59, abs=0.01)  # the driver returns hPa
    # The firmware sends the compensated count: round(733.2) = 733.
    module.run(0.05)
    samples, _ = _samples(module)
    assert samples and all(s.pressure_kPa == pytest.approx(50 + 733 * 65 / 1023) for s in samples)
    # The fake's inverse: a physical pressure comes back within one Padc step.
    chip = ms.MPL115A2Chip()
    for p in (55.0, 80.0, 96.59, 101.325, 114.0):
        padc, tadc = chip.adc(p, 25.0)
        assert abs(ms.mpl_pressure_kpa(padc, tadc) - p) <= chip.step_kpa() / 2 + 1e-9


@pytest.mark.parametrize("accel_g, gyro_dps, mag_gauss", [
    (2, 245, 2), (4, 500, 4), (8, 2000, 8), (16, 2000, 12)])
def test_frames_carry_the_fakes_readings_within_one_quantisation_step(accel_g, gyro_dps,
                                                                      mag_gauss):
    module = ms.SimulatedModule(settings={"ACCEL_RANGE_G": accel_g, "GYRO_RANGE_DPS": gyro_dps,
                                          "MAG_RANGE_GAUSS": mag_gauss})
    rng = np.random.default_rng(accel_g)
    codes = (ts.ACCEL_RANGES_G.index(accel_g), ts.GYRO_RANGES_DPS.index(gyro_dps),
             ts.MAG_RANGES_GAUSS.index(mag_gauss))
    lsb = (ts.ACCEL_LSB[codes[0]], ts.GYRO_LSB[codes[1]], ts.MAG_LSB[codes[2]])
    for _ in range(5):
        reading = {"accel_S": rng.uniform(-0.9, 0.9, 3) * accel_g * ts.G,
                   "gyro_S": rng.uniform(-0.9, 0.9, 3) * math.radians(gyro_dps),
                   "mag_S": rng.uniform(-0.9, 0.9, 3) * mag_gauss * 100.0,
                   "pressure_kPa": rng.uniform(60.0, 110.0)}
        module.frames_bytes.clear()
        module.set_reading(**reading)
        module.run(0.05)
        samples, parser = _samples(module)
        assert len(samples) == 5 and parser.corrupt == 0
        frame = _raw_frames(module)[-1]
        # The ranges byte tells the truth: it is what the chip's registers are set to.
        assert frame[8] == ts.ranges_byte(*codes) == ts.ranges_byte(*module.lsm.ranges())
        s = samples[-1]
        for key, got, step in (("accel_S", s.accel_S, lsb[0]), ("gyro_S", s.gyro_S, lsb[1]),
                               ("mag_S", s.mag_S, lsb[2])):
            np.testing.assert_array_less(np.abs(got - reading[key]), step / 2 + 1e-12, key)
        step = module.mpl.step_kpa() / 2 + ts.PRESSURE_KPA_PER_COUNT / 2
        assert abs(s.pressure_kPa - reading["pressure_kPa"]) <= step + 1e-9


def test_the_axis_map_puts_chip_axes_onto_S():
    module = ms.SimulatedModule(settings={"ACCEL_AXES": ("-y", "+x", "+z"),
                                          "GYRO_AXES": ("+z", "-x", "-y"),
                                          "MAG_AXES": ("+y", "+z", "+x")})
    module.lsm.accel_C = np.array([1.0, 2.0, 9.0])
    module.lsm.gyro_C = np.array([0.1, 0.2, 0.3])
    module.lsm.mag_C = np.array([10.0, 20.0, 30.0])
    module.run(0.02)
    s = _samples(module)[0][-1]
    np.testing.assert_allclose(s.accel_S, [-2.0, 1.0, 9.0], atol=ts.ACCEL_LSB[0])
    np.testing.assert_allclose(s.gyro_S, [0.3, -0.1, -0.2], atol=ts.GYRO_LSB[0])
    np.testing.assert_allclose(s.mag_S, [20.0, 30.0, 10.0], atol=ts.MAG_LSB[0])
    # set_reading (in S) inverts the same map: S in, S out.
    module.frames_bytes.clear()
    module.set_reading(accel_S=[1.0, -3.0, 8.0])
    module.run(0.02)
    np.testing.assert_allclose(_samples(module)[0][-1].accel_S, [1.0, -3.0, 8.0],
                               atol=ts.ACCEL_LSB[0])


def test_the_schedule_holds_its_rate_without_drift_and_skips_late_slots():
    module = ms.SimulatedModule()
    clock = module.clock
    clock.at(3.0, lambda: clock.advance(0.035))  # one 35 ms stall (e.g. a USB hiccup)
    module.run(10.0)
    samples, parser = _samples(module)
    t_us = np.array([int(round(s.t_mcu_s * 1e6)) for s in samples])
    seq = np.array([s.seq for s in samples])
    t0 = t_us[0]
    # Every frame sits on the fixed grid t0 + seq * 10 ms (no drift; zero jitter on this
    # clock: reads start right at their slot) except the one served late by the stall; the
    # slots that passed meanwhile (301-304) are skipped, not crammed in: 4 dropped frames.
    late = (t_us - t0) != (seq - seq[0]) * 10_000
    assert late.sum() == 1 and t_us[late][0] - t0 == 3_035_000 and seq[late][0] == 300
    assert parser.dropped == 4 and parser.corrupt == 0 and len(samples) == 1000 - 4
    # The sample's work (bus transfers at 400 kHz, the MPL115A2's 5 ms conversion wait) fits
    # the period: every sleep is positive.
    sleeps = np.array(clock.sleeps)
    assert np.min(sleeps[sleeps > 0.004]) > 0.001


def test_a_rate_the_reads_cannot_keep_up_with_still_stays_on_the_grid():
    # At 200 Hz a sample takes longer than the 5 ms period (the MPL115A2 waits 5 ms alone):
    # slots are skipped, never crammed in, and the frames stay on the 5 ms grid.
    module = ms.SimulatedModule(settings={"RATE_HZ": 200})
    module.run(2.0)
    samples, parser = _samples(module)
    t_us = np.array([int(round(s.t_mcu_s * 1e6)) for s in samples])
    assert np.all((t_us - t_us[0]) % 5000 == 0)
    assert 180 <= len(samples) <= 210 and parser.dropped >= 190


@pytest.mark.parametrize("chip", ["lsm", "mpl"])
def test_a_chip_vanishing_mid_run_gives_marked_frames_then_recovers(chip):
    module = ms.SimulatedModule()
    target = module.lsm if chip == "lsm" else module.mpl
    module.clock.at(1.0, lambda: setattr(target, "present", False))
    module.clock.at(2.5, lambda: setattr(target, "present", True))
    module.run(5.0)
    samples, parser = _samples(module)
    assert parser.dropped == 0 and parser.corrupt == 0 and len(samples) == 500
    t = np.array([s.t_mcu_s for s in samples]) - samples[0].t_mcu_s
    imu_nan = np.array([np.isnan(s.accel_S).all() and np.isnan(s.gyro_S).all()
                        and np.isnan(s.mag_S).all() for s in samples])
    p_nan = np.array([math.isnan(s.pressure_kPa) for s in samples])
    lost = imu_nan if chip == "lsm" else p_nan
    other = p_nan if chip == "lsm" else imu_nan
    assert not other.any()  # the other chip's readings keep coming
    assert not lost[t < 1.0].any() and lost[(t > 1.01) & (t < 2.5)].all()
    # Re-initialised within RETRY_S (1 s) of coming back; valid from then on.
    first_back = t[(t > 2.5) & ~lost][0]
    assert first_back <= 2.5 + module.firmware["RETRY_S"] + 0.02
    assert not lost[t >= first_back].any()
    # The LED blinked while the chip was missing (4 transitions per second), lit steadily after.
    led = [(ns - module.clock.start_ns) * 1e-9 for ns, _ in module.led]
    assert sum(1.2 < x < 2.4 for x in led) >= 4
    assert module.led[-1][1] is True and all(x < first_back + 0.011 for x in led)
    assert any("retrying" in line for line in module.console)


def test_a_missing_chip_at_boot_gives_marked_frames_and_a_later_plug_in_recovers():
    module = ms.SimulatedModule(lsm_addresses=None)
    module.clock.at(2.0, lambda: (module.bus.add(module.lsm.xm), module.bus.add(module.lsm.g)))
    module.run(4.0)
    samples, parser = _samples(module)
    assert len(samples) == 400 and parser.dropped == 0
    t = np.array([s.t_mcu_s for s in samples]) - samples[0].t_mcu_s
    nan = np.array([np.isnan(s.accel_S).all() for s in samples])
    assert nan[t < 2.0].all() and not nan[t > 3.01].any()
    assert all(math.isfinite(s.pressure_kPa) for s in samples)
    # The frames before the chip answered still carry the configured ranges (valid frames).
    assert {f[8] for f in _raw_frames(module)} == {ts.ranges_byte(0, 0, 0)}


def test_the_second_address_pair_is_found():
    module = ms.SimulatedModule(lsm_addresses=(0x1E, 0x6A))
    module.set_reading(accel_S=[0.0, 1.0, 9.0])
    module.run(0.1)
    s = _samples(module)[0][-1]
    np.testing.assert_allclose(s.accel_S, [0.0, 1.0, 9.0], atol=ts.ACCEL_LSB[0])
    assert any("0x1e / 0x6a" in line for line in module.console)


def test_no_pull_ups_and_no_data_channel_never_crash_the_firmware():
    module = ms.SimulatedModule(pullups=False)
    module.run(2.0)
    samples, _ = _samples(module)
    assert len(samples) == 200 and not any(s.finite() for s in samples)
    assert all(math.isnan(s.pressure_kPa) for s in samples)
    assert any("No pull up found" in line for line in module.console)
    assert len(module.led) >= 7  # blinking
    module = ms.SimulatedModule(usb_data=False)  # boot.py was not copied
    module.run(1.0)
    assert any("usb_cdc.data is off" in line for line in module.console)
    assert len(module.led) >= 3  # blinks: the module cannot stream


def test_boot_enables_the_usb_data_channel(repo_root):
    calls = []
    module = ms.SimulatedModule()
    module._sandbox.fakes["usb_cdc"].enable = lambda **kw: calls.append(kw)
    path = repo_root / "firmware" / "boot.py"
    module._sandbox.run_file(path, path.read_text(), "boot")
    assert calls == [{"console": True, "data": True}]


def test_the_firmware_imports_only_what_circuitpython_has():
    import ast

    tree = ast.parse(ms.firmware_source())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom)}
    assert imported == {"struct", "time", "board", "busio", "digitalio", "usb_cdc",
                        "adafruit_lsm9ds0", "adafruit_mpl115a2", "adafruit_bus_device"}


@pytest.mark.realtime
def test_the_firmware_streams_on_a_pty_read_by_the_host_stream():
    with ms.FirmwareModule(seed=2) as module:
        module.set_reading(accel_S=[0.5, -0.5, 9.7], gyro_S=[0.01, 0.02, -0.03],
                           mag_S=[15.0, 3.0, -50.0], pressure_kPa=100.5)
        time.sleep(0.1)
        stream = ts.TactileStream(module.port)
        try:
            stream.wait_for_sample(2.0)
            t0 = time.monotonic()
            samples = []
            while time.monotonic() - t0 < 1.0:
                samples += stream.poll()
                time.sleep(0.01)
            rate = len(samples) / (time.monotonic() - t0)
            module.vanish("mpl", 0.3)
            time.sleep(0.2)
            marked = stream.poll()
        finally:
            stream.close()
    # The schedule holds 100 slots per second on the wall clock (seq counts slots); on a loaded
    # host CPython misses some (seen as drops), the module's own board would not.
    slots = (samples[-1].seq - samples[0].seq) / (samples[-1].t_mcu_s - samples[0].t_mcu_s)
    assert slots == pytest.approx(100.0, rel=0.02)
    assert 50 <= rate <= 110 and stream.parser.corrupt == 0
    s = samples[-1]
    np.testing.assert_allclose(s.accel_S, [0.5, -0.5, 9.7], atol=ts.ACCEL_LSB[0])
    assert s.pressure_kPa == pytest.approx(100.5, abs=0.13)
    assert marked and any(math.isnan(x.pressure_kPa) for x in marked)
