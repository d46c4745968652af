"""``palpate module check``: the stream diagnosis on bytes made by the firmware itself (on the fake
clock, fed through a pty at 100 frames per simulated second) and the command against the
emulators, including each failure it must name."""

from __future__ import annotations

import os
import select
import tty

import numpy as np
import pytest

from palpate.cli import main
from palpate.hardware import module_sim as ms
from palpate.hardware import tactile_stream as ts
from palpate.app.module_check import check_module

READING = {"accel_S": [0.2, -0.1, 9.78], "gyro_S": [0.004, -0.002, 0.001],
           "mag_S": [18.0, 2.0, -47.0], "pressure_kPa": 100.8}


def _firmware_bytes(seconds: float = 2.0, **module_options) -> bytes:
    module = ms.SimulatedModule(**module_options)
    module.set_reading(**READING)
    module.run(seconds)
    return bytes(module.frames_bytes)


def _check(data: bytes, *, seconds: float = 2.0, chunk: int = ts.FRAME_SIZE):
    """check_module on a pty whose other end receives ``chunk`` bytes of ``data`` per 10 ms
    of a simulated host clock."""
    master, slave = os.openpty()
    tty.setraw(slave)
    now = [0.0]
    pos = [0]

    def sleep(dt):
        now[0] += 0.01
        if pos[0] < len(data):
            os.write(master, data[pos[0]:pos[0] + chunk])
            pos[0] += chunk
            select.select([slave], [], [], 1.0)  # the pty hands bytes over asynchronously

    try:
        return check_module(os.ttyname(slave), seconds=seconds, clock=lambda: now[0],
                            sleep=sleep)
    finally:
        os.close(master)
        os.close(slave)


def test_a_healthy_module_passes_with_its_rate_ranges_and_live_values():
    r = _check(_firmware_bytes())
    assert r.ok, r.problems
    assert r.frames >= 195 and r.dropped == 0 and r.corrupt == 0
    assert r.rate_hz == pytest.approx(100, rel=0.03)
    assert r.slot_rate_hz == pytest.approx(100, rel=1e-6)
    assert r.ranges == "+-2 g, +-245 dps, +-2 gauss"
    np.testing.assert_allclose(r.mean["accel_S"], READING["accel_S"], atol=ts.ACCEL_LSB[0])
    np.testing.assert_allclose(r.mean["mag_S"], READING["mag_S"], atol=ts.MAG_LSB[0])
    assert r.mean["pressure_kPa"][0] == pytest.approx(100.8, abs=0.13)


def test_a_chip_reporting_failures_is_named():
    r = _check(_firmware_bytes(lsm_addresses=None))
    assert len(r.problems) == 1 and "the LSM9DS0 reported failures in 100 %" in r.problems[0]
    r = _check(_firmware_bytes(mpl=False))
    assert len(r.problems) == 1 and "the MPL115A2 reported failures in 100 %" in r.problems[0]


def test_lost_and_corrupt_frames_are_counted_and_named():
    data = _firmware_bytes()
    frames = [data[i:i + ts.FRAME_SIZE] for i in range(0, len(data), ts.FRAME_SIZE)]
    lossy = b"".join(f for k, f in enumerate(frames) if k % 10 != 5)
    r = _check(lossy)
    assert r.dropped == 20 and any("20 of 200" in p and "lost" in p for p in r.problems)
    noisy = b"".join(f[:12] + bytes([f[12] ^ 0x10]) + f[13:] if k % 8 == 3 else f
                     for k, f in enumerate(frames))
    r = _check(noisy)
    assert r.corrupt == 25 and any("25 corrupt frames" in p for p in r.problems)


def test_the_console_port_a_wrong_baud_and_silence_are_told_apart():
    text = (b"Adafruit CircuitPython 9.1.4 on 2024-09-17; Adafruit Feather RP2040 with rp2040\r\n"
            b">>> ") * 4
    r = _check(text, chunk=40)
    assert len(r.problems) == 1 and "sends text, not frames" in r.problems[0]
    assert "console (REPL) port" in r.problems[0]
    # A UART at the wrong rate: the same frames reach the host as other bytes.
    rng = np.random.default_rng(0)
    garbage = bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tolist())
    r = _check(garbage)
    assert len(r.problems) == 1 and "but no valid frame: wrong baud rate" in r.problems[0]
    r = _check(b"")
    assert len(r.problems) == 1 and r.problems[0].startswith("no data on")


def test_implausible_readings_at_rest_are_named():
    module = ms.SimulatedModule()
    module.set_reading(**{**READING, "accel_S": [0.0, 0.0, 4.0], "mag_S": [150.0, 0.0, 0.0]})
    module.run(2.0)
    r = _check(bytes(module.frames_bytes))
    assert any("|a| = 4.00 m/s^2 at rest" in p for p in r.problems)
    assert any("magnetometer reads 150.0 uT" in p for p in r.problems)


def test_a_port_that_does_not_exist_is_a_sentence(tmp_path, capsys):
    assert main(["module", "check", "--sensor-port", str(tmp_path / "ttyACM9"),
                 "--seconds", "0.3"]) == 2
    out = capsys.readouterr().out
    assert "problem: cannot open" in out and "Wrong port?" in out
    assert main(["module", "check", "--sensor-port", "x", "--seconds", "0"]) == 2
    assert "--seconds is 0.0" in capsys.readouterr().err


@pytest.mark.realtime
def test_the_command_against_the_stream_emulator_and_the_firmware(tmp_path, capsys):
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    png = tmp_path / "check.png"
    with EmulatedTactileModule(seed=3) as module:
        rc = main(["module", "check", "--sensor-port", module.port, "--seconds", "1.5",
                   "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "all well" in out and "ranges +-2 g, +-245 dps, +-2 gauss" in out
    assert png.stat().st_size > 10_000
    with ms.FirmwareModule(seed=4) as module:
        module.vanish("mpl", 30.0)
        rc = main(["module", "check", "--sensor-port", module.port, "--seconds", "1.0",
                   "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 2 and "problem: the MPL115A2 reported failures in 100 %" in out
