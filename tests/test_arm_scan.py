"""``palpate arm scan`` and the preflight's messages, against the emulated Dynamixel bus with its
bit-rate check on (a servo answers only at the rate of its Baud Rate register)."""

from __future__ import annotations

import os

import pytest

from palpate.app.arm_scan import (EXPECTED_BAUD, ArmScan, FoundServo, advise, latency_timer_ms,
                              scan_arm)
from palpate.cli import main
from palpate.hardware import dynamixel_emulator as emu

pytestmark = pytest.mark.realtime  # emulated devices on the wall clock

FAST = ["--baud", "1000000", "--baud", "57600"]


def test_a_ready_arm_is_found_and_named(capsys):
    with emu.EmulatedDynamixelBus([11, 12, 13, 14, 15], check_baud=True) as bus:
        assert main(["arm", "scan", "--arm-port", bus.port, *FAST]) == 0
    out = capsys.readouterr().out
    for dxl_id, role in ((11, "joint1"), (14, "joint4"), (15, "gripper")):
        assert f"ID  {dxl_id} at 1,000,000 bit/s: XM430-W350 (model 1020), firmware v46  " \
               f"[{role}]" in out
    assert "ready: IDs 11-15 answer at 1,000,000 bit/s" in out and "to do" not in out


@pytest.mark.slow
def test_factory_servos_and_missing_ids_are_found_at_every_rate_with_instructions(capsys):
    # Two servos fresh from the box (ID 1 at 57600) and one left at 115200 among three set up.
    bauds = {1: 1, 2: 1, 13: 2}
    with emu.EmulatedDynamixelBus([1, 2, 11, 12, 13, 14], check_baud=True, bauds=bauds) as bus:
        result = scan_arm(bus.port)
    found = {(s.dxl_id, s.baud) for s in result.servos}
    assert found == {(1, 57_600), (2, 57_600), (11, EXPECTED_BAUD), (12, EXPECTED_BAUD),
                     (13, 115_200), (14, EXPECTED_BAUD)}
    assert set(result.bauds_scanned) >= {9_600, 57_600, 115_200, 1_000_000, 4_000_000}
    text = "\n".join(result.advice)
    assert "ID 1 at 57,600 bit/s (the factory setting): XM430-W350" in text
    assert "ID 13 at 115,200 bit/s: XM430-W350" in text
    assert "missing at 1,000,000 bit/s: ID 13 (joint3), ID 15 (gripper)" in text
    assert "write ID (address 7) = 11..14" in text and "Baud Rate (address 8) = 3" in text
    assert not result.ready


def test_a_silent_bus_names_power_and_cable(capsys):
    with emu.EmulatedDynamixelBus([11], check_baud=True) as bus:
        bus.set_fault(11, "dead")
        assert main(["arm", "scan", "--arm-port", bus.port, *FAST]) == 2
    out = capsys.readouterr().out
    assert "to do: no servo answered on" in out and "12 V through the U2D2 Power Hub" in out


def test_a_wrong_model_and_the_latency_timer_are_named(tmp_path):
    with emu.EmulatedDynamixelBus([11, 12, 13, 14, 15], model_number=1060,
                                  check_baud=True) as bus:
        sysfs = tmp_path / "sysfs"
        (sysfs / os.path.basename(bus.port)).mkdir(parents=True)
        (sysfs / os.path.basename(bus.port) / "latency_timer").write_text("16\n")
        assert latency_timer_ms(bus.port, sysfs) == 16
        result = scan_arm(bus.port, bauds=(1_000_000,), sysfs=sysfs)
    text = "\n".join(result.advice)
    assert "ID 11 (joint1) is a XL430-W250" in text
    assert "latency timer is 16 ms" in text and "latency_timer" in text


def test_duplicate_ids_show_as_corrupt_replies():
    scan = ArmScan(port="/dev/ttyUSB0", servos=[FoundServo(EXPECTED_BAUD, i, 1020, 46)
                                                 for i in (11, 12, 13, 14, 15)],
                   bauds_scanned=[EXPECTED_BAUD], corrupt_bauds=[EXPECTED_BAUD])
    assert advise(scan) == ["replies at 1,000,000 bit/s were corrupt: two servos may share an "
                            "ID (connect them one at a time), or the cable is poor."]


def test_bad_options_and_ports_are_sentences(tmp_path, capsys):
    assert main(["arm", "scan", "--arm-port", "/dev/null", "--baud", "12345"]) == 2
    assert "--baud 12345 is not a Dynamixel rate" in capsys.readouterr().err
    assert main(["arm", "scan", "--arm-port", str(tmp_path / "ttyUSB7")]) == 2
    assert "cannot open the Dynamixel port" in capsys.readouterr().err


def test_the_preflight_names_servo_port_rate_and_the_likely_cause(tmp_path, capsys):
    # The servos are still at the factory rate: deploy's preflight says where to look.
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    with emu.EmulatedDynamixelBus([11, 12, 13, 14], check_baud=True,
                                  bauds={i: 1 for i in (11, 12, 13, 14)}) as bus, \
            EmulatedTactileModule(seed=1) as module:
        rc = main(["deploy", "--arm-port", bus.port, "--sensor-port", module.port,
                   "--dry-run", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2
    assert (f"servo ID 11 (joint1): missing: no reply (timeout) to PING on {bus.port} at "
            "1000000 bit/s") in err
    assert f"palpate arm scan --arm-port {bus.port}" in err


def test_a_port_that_ignores_the_rate_is_judged_at_1_mbit_only():
    # The same five servos at all seven rates: no real bus (a servo hears one rate); a pty or an
    # emulator without the rate check. Judged at 1 Mbit/s: ready, with one note saying why.
    rates = [1_000_000, 57_600, 115_200, 2_000_000, 3_000_000, 4_000_000, 9_600]
    servos = [FoundServo(b, i, 1020, 46) for b in rates for i in (11, 12, 13, 14, 15)]
    scan = ArmScan(port="/dev/pts/3", servos=servos, bauds_scanned=rates)
    from palpate.app.arm_scan import format_scan, notes

    scan.notes, scan.advice = notes(scan), advise(scan)
    assert scan.advice == [] and scan.ready
    assert len(scan.notes) == 1 and "ignores the bit rate" in scan.notes[0]
    assert "judged at 1,000,000 bit/s only" in scan.notes[0]
    assert "ready: IDs 11-15" in format_scan(scan)
    # Rate-blind without the gripper: the one true fix, not 24 false ones.
    scan = ArmScan(port="/dev/pts/3", bauds_scanned=rates,
                   servos=[s for s in servos if s.dxl_id != 15])
    assert [a for a in advise(scan) if a.startswith("ID ")] == []
    assert "missing at 1,000,000 bit/s: ID 15 (gripper)." in advise(scan)
    # A real bus with a servo at another rate is not rate-blind: it is advice as before.
    scan = ArmScan(port="/dev/ttyUSB0", bauds_scanned=rates[:2],
                   servos=[FoundServo(EXPECTED_BAUD, i, 1020, 46) for i in (11, 12, 13, 14)]
                   + [FoundServo(57_600, 15, 1020, 46)])
    assert notes(scan) == [] and "ID 15 at 57,600 bit/s" in advise(scan)[0]


@pytest.mark.slow
def test_hardware_in_the_loop_bus_is_ready_for_arm_scan(capsys):
    # The bus of the simulated arm (palpate emulate): joints 11-14 and the gripper 15, each at
    # 1 Mbit/s only, as on the arm: the scan says ready with nothing to do.
    from palpate.diagrams.hil import HardwareInTheLoop
    from palpate.diagrams.scenario import Scenario

    with HardwareInTheLoop(Scenario(), seed=1) as hil:
        assert main(["arm", "scan", "--arm-port", hil.arm_port, *FAST]) == 0
    out = capsys.readouterr().out
    assert "ID  15 at 1,000,000 bit/s" in out and "57,600 bit/s:" not in out
    assert "to do" not in out and "note:" not in out
