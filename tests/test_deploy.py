"""``palpate deploy``: options and preflight against the emulated devices (the recorded rows:
tests/test_recorded_rows.py; the arm's safeties: tests/test_arm_session.py; full surveys in the
loop: tests/test_deploy_hil.py)."""

from __future__ import annotations

import math

import pytest

from palpate.cli import main
from palpate.diagrams.scenario import Scenario, scenario_to_yaml
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware.tactile_emulator import EmulatedTactileModule

# Emulated devices on the wall clock: run apart from CPU-heavy tests (Makefile's second phase).
pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def devices():
    with emu.EmulatedDynamixelBus([11, 12, 13, 14], seed=7) as bus, \
            EmulatedTactileModule(seed=8) as module:
        yield bus, module


@pytest.fixture
def ports(devices):
    bus, module = devices
    bus.reset()
    module.clear()
    return ["--arm-port", bus.port, "--sensor-port", module.port]


def test_dry_run_checks_the_devices_and_moves_nothing(ports, devices, tmp_path, capsys):
    bus, _ = devices
    out = tmp_path / "run"
    assert main(["deploy", *ports, "--grid", "2x3", "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "servos [11, 12, 13, 14] answer (model 1020)" in text
    assert "6 probes planned, all reachable" in text
    assert text.count("  line ") == 6
    assert not out.exists()
    for dxl_id in (11, 12, 13, 14):
        assert bus.read(dxl_id, emu.TORQUE_ENABLE) == 0


def test_preflight_names_a_dead_servo(ports, devices, tmp_path, capsys):
    bus, _ = devices
    bus.set_fault(13, "dead")
    assert main(["deploy", *ports, "--out", str(tmp_path / "r"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "servo ID 13 (joint3): missing: no reply" in err


def test_preflight_names_a_servo_outside_its_limits(ports, devices, tmp_path, capsys):
    bus, _ = devices
    bus.set_external(True)  # the servo stays where it is put
    bus.exchange({14: 4000.0})  # joint4 at +2.994 rad, beyond +1.97
    try:
        assert main(["deploy", *ports, "--out", str(tmp_path / "r"), "--dry-run"]) == 2
    finally:
        bus.set_external(False)
    assert "servo ID 14 (joint4): present position 2.994 rad is outside the limits" in \
        capsys.readouterr().err


def test_preflight_needs_a_live_stream(ports, devices, tmp_path, capsys):
    _, module = devices
    module.inject("stale", 3.0)
    assert main(["deploy", *ports, "--out", str(tmp_path / "r"), "--dry-run"]) == 2
    assert "no valid frame within" in capsys.readouterr().err


def test_an_unreachable_region_is_refused_before_any_motion(ports, tmp_path, capsys):
    assert main(["deploy", *ports, "--region", "0.30,-0.02,0.34,0.02", "--grid", "2x2",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "probe line 0, index 0 at (0.3000, -0.0200) m" in err and "--region" in err
    # True: (0.30, -0.02) is beyond the face's reach pointing down at any height, by forward
    # kinematics of the arm model (tests/reach_truth.py: its largest reach, at the floor).
    from tests.reach_truth import fk_reach

    assert math.hypot(0.30 - 0.012, -0.02) > fk_reach(0.003, 0.003)[1] + 0.02, err
    assert not (tmp_path / "r").exists()


def test_resume_keeps_the_recorded_scenario(ports, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "scenario.yaml").write_text(scenario_to_yaml(Scenario()))
    assert main(["deploy", *ports, "--resume", str(out), "--grid", "3x3"]) == 2
    assert "--grid cannot change a survey being resumed" in capsys.readouterr().err
    assert main(["deploy", *ports, "--resume", str(tmp_path / "none")]) == 2
    assert "scenario.yaml does not exist" in capsys.readouterr().err


def test_an_existing_survey_is_not_overwritten(ports, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "contacts.csv").write_text("line,index,x,y,z,nx,ny,nz,t\n")
    assert main(["deploy", *ports, "--grid", "2x2", "--out", str(out)]) == 2
    assert f"continue it with --resume {out}" in capsys.readouterr().err


def test_a_second_writer_or_a_bad_out_is_refused_before_the_devices_are_touched(
        ports, devices, tmp_path, capsys):
    from palpate.outputs import LOCK_NAME

    bus, _ = devices
    requests = bus.stats()["requests"]
    out = tmp_path / "run"
    out.mkdir()
    from tests.test_fileio import hold_lock

    other = hold_lock(out, "palpate deploy")
    try:
        assert main(["deploy", *ports, "--grid", "2x2", "--out", str(out)]) == 2
        assert f"is being written by process {other.pid} (palpate deploy)" in \
            capsys.readouterr().err
    finally:
        other.kill()
        other.wait()
    (tmp_path / "file").write_text("x")
    assert main(["deploy", *ports, "--grid", "2x2", "--out", str(tmp_path / "file")]) == 2
    assert "is an existing file, not a directory" in capsys.readouterr().err
    assert bus.stats()["requests"] == requests  # not a packet was sent
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_bad_options_are_named_before_anything_runs(ports, capsys, tmp_path):
    assert main(["deploy", *ports, "--real-time-rate", "2"]) == 2
    assert "--real-time-rate is 2.0" in capsys.readouterr().err
    assert main(["deploy", *ports, "--method", "nope", "--out", str(tmp_path / "r")]) == 2
    assert "--method is 'nope'" in capsys.readouterr().err
    assert main(["deploy", *ports, "--grid", "1x5", "--out", str(tmp_path / "r")]) == 2
    assert "--grid" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()

