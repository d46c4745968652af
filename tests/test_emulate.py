"""``palpate emulate``: its fault options, its touch counter, and (realtime, slow) the hardware path
of docs/hardware.md walked end to end against it as a subprocess: arm scan, module check,
calibrate, deploy --scout, texture record, then Ctrl-C (exit 0, the ports gone)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from palpate.app.emulate import (HW_BITS, RELEASE_FORCE_N, TOUCH_FORCE_N, Fault, TouchCounter,
                                 parse_fault)
from palpate.errors import InputError


def test_fault_forms_parse_to_the_hil_injection():
    f = parse_fault("servo-error:12:overload+overheating@touch:2")
    assert (f.target, f.kind, f.args) == ("arm", "hardware_error",
                                          (12, HW_BITS["overload"] | HW_BITS["overheating"]))
    assert (f.touch, f.after_s) == (2, None)
    assert parse_fault("servo-error:13").args == (13, 0x20)
    assert parse_fault("servo-error:13").touch == 1
    assert parse_fault("servo-error:13:0x04").args == (13, 4)
    assert parse_fault("servo-timeout:12@5s") == Fault("servo-timeout:12@5s", "arm", "no_reply",
                                                       (12,), touch=None, after_s=5.0)
    assert parse_fault("servo-unplug:14").kind == "dead"
    assert (parse_fault("arm-unplug@2.5").target, parse_fault("arm-unplug@2.5").after_s) == \
        ("arm", 2.5)
    assert parse_fault("sensor-unplug").args == () and parse_fault("sensor-unplug").kind == "unplug"
    assert parse_fault("sensor-stale:0.5").args == (0.5,)
    assert parse_fault("sensor-nan").args == (1,) and parse_fault("sensor-drop:7").args == (7,)


@pytest.mark.parametrize("text,words", [
    ("servo-melt:12", "is not a fault"),
    ("servo-error", "has 0 value(s) after servo-error, not 1 to 2"),
    ("servo-error:300", "servo ID '300' is not a whole number from 0 to 252"),
    ("servo-error:12:sparks", "Hardware Error Status bits 'sparks'"),
    ("arm-unplug:3", "has 1 value(s) after arm-unplug, not 0"),
    ("sensor-stale:-1", "'-1' is not a number of seconds"),
    ("servo-timeout:12@touch:0", "touch number '0'"),
    ("servo-timeout:12@soon", "'soon' is not a number of seconds"),
])
def test_a_bad_fault_is_a_sentence_naming_the_value_and_the_forms(text, words):
    with pytest.raises(InputError) as error:
        parse_fault(text)
    assert str(error.value).startswith("--fault: ") and words in str(error.value)
    assert "servo-error:ID[:BITS]" in str(error.value)


def test_touches_are_counted_once_each_with_hysteresis():
    counter = TouchCounter()
    above, between, below = TOUCH_FORCE_N + 0.5, (TOUCH_FORCE_N + RELEASE_FORCE_N) / 2, 0.0
    # Noise around the threshold during one press is still one touch; a release re-arms.
    forces = [0, above, between, above, between, above, below, between, above, below]
    assert [counter.update(f) for f in forces] == [0, 1, 1, 1, 1, 1, 1, 1, 2, 2]


def test_fault_due_by_touch_or_by_seconds_after_torque_on():
    by_touch, by_time = parse_fault("sensor-nan@touch:2"), parse_fault("sensor-nan@3")
    assert not by_touch.due(1, 100.0) and by_touch.due(2, None)
    assert not by_time.due(99, None) and not by_time.due(99, 2.9) and by_time.due(0, 3.0)


# -- end to end against the command ------------------------------------------------------------

RATE = 0.5   # a shared 2-core machine: the physics and the host both at half the wall clock


def _palpate(*args, timeout_s=900):
    return subprocess.run([sys.executable, "-m", "palpate", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout_s)


def _scenario(path: Path) -> Path:
    from palpate.diagrams.scenario import Scenario, scenario_to_yaml

    s = Scenario()
    # A smooth ramp: the slide of texture record follows a 2x2 survey's estimate of it (over
    # the default convex peak, four corner contacts miss the peak and the slide presses too
    # hard: a true force-limit stop, but not this test's path).
    s.surface.name = "curved_ramp"
    s.surface.mesh_cells = 16                    # a cheaper physics step (tests/test_deploy_hil)
    s.hardware.latency_timer_ms = 32             # replies late on a loaded host
    s.hardware.read_retries = 3
    s.hardware.stream_timeout_s = 1.0            # a frame can come late from a busy bridge
    path.write_text(scenario_to_yaml(s))
    return path


class Emulator:
    """``palpate emulate`` as a subprocess: its two ports read from its first two lines."""

    def __init__(self, *args):
        self.proc = subprocess.Popen([sys.executable, "-m", "palpate", "emulate", *map(str, args)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ports = {}
        deadline = time.monotonic() + 300
        while len(ports) < 2 and time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            key, _, value = line.strip().partition(": ")
            ports[key] = value
        assert set(ports) == {"arm port", "sensor port"}, (ports, self.stop())
        self.arm, self.sensor = ports["arm port"], ports["sensor port"]

    def stop(self, sig=signal.SIGINT):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return self.proc.returncode, err


@pytest.mark.slow
@pytest.mark.realtime
def test_the_hardware_path_of_docs_hardware_md_runs_against_palpate_emulate(tmp_path):
    scenario = _scenario(tmp_path / "scenario.yaml")
    emulator = Emulator("--scenario", scenario, "--real-time-rate", RATE)
    try:
        scan = _palpate("arm", "scan", "--arm-port", emulator.arm)
        assert scan.returncode == 0, scan.stdout + scan.stderr
        assert "ready: IDs 11-15 answer at 1,000,000 bit/s" in scan.stdout
        assert "to do" not in scan.stdout and "ID  15 at 1,000,000 bit/s" in scan.stdout

        check = _palpate("module", "check", "--sensor-port", emulator.sensor,
                         "--plot", tmp_path / "module_check.png")
        assert check.returncode == 0, check.stdout + check.stderr
        assert "all well" in check.stdout and (tmp_path / "module_check.png").is_file()

        cal = tmp_path / "calibration.yaml"
        calibrate = _palpate("calibrate", "--arm-port", emulator.arm, "--sensor-port",
                             emulator.sensor, "--scenario", scenario, "--out", cal,
                             "--rest", 2, "--dwell", 0.3, "--real-time-rate", RATE)
        assert calibrate.returncode == 0, calibrate.stdout + calibrate.stderr
        assert cal.is_file() and f"calibration: {cal}" in calibrate.stdout

        out = tmp_path / "arm"
        deploy = _palpate("deploy", "--arm-port", emulator.arm, "--sensor-port", emulator.sensor,
                          "--scenario", scenario, "--scout", "--grid", "2x2", "--out", out,
                          "--calibration", cal, "--real-time-rate", RATE)
        assert deploy.returncode == 0, deploy.stdout + deploy.stderr
        status = json.loads((out / "deploy.json").read_text())
        assert status["result"] == "complete" and status["scout"]["contacts"] >= 4
        assert "scout touch" in deploy.stdout and "scout: the object's top is at z" in deploy.stdout

        record = _palpate("texture", "record", "--arm-port", emulator.arm, "--sensor-port",
                          emulator.sensor, "--survey", out, "--label", "smooth", "--repeats", 1,
                          "--out", tmp_path / "set", "--real-time-rate", RATE)
        assert record.returncode == 0, record.stdout + record.stderr
        assert (tmp_path / "set" / "smooth" / "slide_000.csv").is_file()
    finally:
        rc, err = emulator.stop()
    assert rc == 0, err
    assert "stopped by SIGINT; the emulated ports are closed and gone" in err
    assert "Traceback" not in err
    assert not os.path.exists(emulator.arm) and not os.path.exists(emulator.sensor)


@pytest.mark.slow
@pytest.mark.realtime
def test_an_injected_servo_error_stops_deploy_with_the_servo_named_and_sigterm_ends_it(tmp_path):
    scenario = _scenario(tmp_path / "scenario.yaml")
    emulator = Emulator("--scenario", scenario, "--real-time-rate", RATE,
                        "--fault", "servo-error:12:overload@touch:1")
    try:
        out = tmp_path / "arm"
        deploy = _palpate("deploy", "--arm-port", emulator.arm, "--sensor-port", emulator.sensor,
                          "--scenario", scenario, "--grid", "2x2", "--out", out,
                          "--real-time-rate", RATE)
    finally:
        rc, err = emulator.stop(signal.SIGTERM)
    assert deploy.returncode == 2, deploy.stdout + deploy.stderr
    assert "servo ID 12 (joint2)" in deploy.stderr and "overload" in deploy.stderr
    assert "--resume" in deploy.stderr
    assert rc == 0 and "fault servo-error:12:overload@touch:1 injected at touch 1" in err
    assert "stopped by SIGTERM" in err


def test_the_ports_wait_for_the_physics_to_keep_pace(monkeypatch):
    """settle: a simulation still catching up (simulated time far behind the wall clock) is
    waited for; one keeping 80 % of the rate ends the wait."""
    import palpate.app.emulate as em

    clock = {"wall": 0.0}
    monkeypatch.setattr(em.time, "monotonic", lambda: clock["wall"])
    monkeypatch.setattr(em.time, "sleep", lambda s: clock.__setitem__("wall", clock["wall"] + s))

    class Hil:
        def __init__(self, pace_after_s):
            self.pace_after_s = pace_after_s

        def truth(self):      # behind (10 % of real time) until pace_after_s of wall time
            w = clock["wall"]
            return {"t": 0.1 * min(w, self.pace_after_s) + max(0.0, w - self.pace_after_s)}

    assert em.settle(Hil(pace_after_s=5.0), rate=1.0)
    assert 5.0 <= clock["wall"] <= 7.0
    clock["wall"] = 0.0
    assert not em.settle(Hil(pace_after_s=1e9), rate=1.0)          # never: gives up
    assert clock["wall"] == pytest.approx(em.SETTLE_MAX_S, abs=em.SETTLE_WINDOW_S)


@pytest.mark.realtime
def test_an_unplugged_emulator_hangs_up_its_port():
    import serial

    from palpate.hardware.dynamixel_emulator import EmulatedDynamixelBus
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    with EmulatedDynamixelBus([11]) as bus, EmulatedTactileModule(seed=1) as module:
        host = serial.Serial(module.port, 115200, timeout=0.5)
        assert len(host.read(62)) == 62                          # two frames
        bus.unplug()
        module.unplug()
        assert not os.path.exists(bus.port) and not os.path.exists(module.port)
        with pytest.raises((serial.SerialException, OSError)):  # EOF or EIO: a hung-up tty
            for _ in range(10):
                host.read(4096)
        host.close()
        assert bus.read(11, (7, 1)) == 11                        # the process still answers
