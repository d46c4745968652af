"""``palpate deploy``: options, preflight, and (slow) full surveys through dynamixel-sdk against the
emulators driven by the simulated station (hardware in the loop), with a fault and --resume."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from palpate.cli import main
from palpate.io.recorded_rows import read_recorded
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
    import subprocess
    import sys

    from palpate.outputs import LOCK_NAME

    bus, _ = devices
    requests = bus.stats()["requests"]
    out = tmp_path / "run"
    out.mkdir()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (out / LOCK_NAME).write_text(f"{other.pid} palpate deploy\n")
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


def _log(path, header, rows):
    from palpate.io.append_log import AppendLog

    with AppendLog(path, header=header, checked=True) as log:
        for row in rows:
            log.write_line(row)


def _grid(lines, points):
    from types import SimpleNamespace

    # The targets of CONTACT_ROWS: x = 0.1 + 0.1 index, y = 0.02 line [m].
    return [SimpleNamespace(line=a, index=i, x=0.1 + 0.1 * i, y=0.02 * a)
            for a in range(lines) for i in range(points)]


# line,index,x,y,z,nx,ny,nz,t,settle_s,quality (the crc column is added by the log)
CONTACT_ROWS = ["0,0,0.100000,0.000000,0.020000,0.000000,0.000000,1.000000,3.000,0.200,ok",
                "0,1,0.200000,0.000000,0.020000,0.000000,0.000000,1.000000,5.000,0.210,ok",
                "1,0,0.100000,0.020000,0.021000,0.000000,0.000000,1.000000,7.000,0.200,ok",
                "1,1,0.200000,0.020000,0.021000,0.000000,0.000000,1.000000,9.000,0.230,ok"]


def test_read_recorded_counts_contacts_and_misses(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER, MISS_HEADER

    _log(tmp_path / "contacts.csv", CONTACT_HEADER, CONTACT_ROWS[:2])
    _log(tmp_path / "misses.csv", MISS_HEADER, ["1,0,no contact,9.0"])
    rows, done = read_recorded(tmp_path, _grid(2, 2))
    assert len(rows) == 2 and done == {(0, 0), (0, 1), (1, 0)}
    assert rows[0][:3] == ("0", "0", "0.100000")  # the check column is not a data cell


def test_a_directory_recorded_before_the_quality_column_resumes_in_its_own_layout(tmp_path):
    from palpate.io.recorded_rows import LEGACY_CONTACT_HEADER, contact_header
    from palpate.io.contacts import read_contacts

    assert contact_header(tmp_path) == "line,index,x,y,z,nx,ny,nz,t,settle_s,quality,crc"
    _log(tmp_path / "contacts.csv", LEGACY_CONTACT_HEADER,
         [r.rsplit(",", 1)[0] for r in CONTACT_ROWS])
    assert contact_header(tmp_path) == LEGACY_CONTACT_HEADER
    rows, done = read_recorded(tmp_path, _grid(2, 2))
    assert len(rows) == 4 and done == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert list(read_contacts(tmp_path / "contacts.csv", quality=True)[5]) == ["ok"] * 4


def test_a_torn_last_row_is_cut_kept_aside_and_its_probe_redone(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.io.append_log import with_crc

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS[:2])
    whole = path.read_bytes()
    # Every way a crash can tear the third row: any prefix of it, with or without its newline
    # cut off (but not the complete row).
    third = (with_crc(CONTACT_ROWS[2]) + "\n").encode()
    for cut in range(1, len(third) - 1):
        path.write_bytes(whole + third[:cut])
        rows, done = read_recorded(tmp_path, _grid(2, 2), cut=True)
        assert done == {(0, 0), (0, 1)} and len(rows) == 2, cut
        assert path.read_bytes() == whole  # cut back to the last whole row
        assert (tmp_path / "contacts.csv.torn").read_bytes().endswith(third[:cut] + b"\n")
    # Without cut (a dry run) the torn row is not counted and the file is left alone.
    path.write_bytes(whole + third[:10])
    assert read_recorded(tmp_path, _grid(2, 2))[1] == {(0, 0), (0, 1)}
    assert path.read_bytes() == whole + third[:10]


def test_damaged_foreign_or_duplicate_rows_are_refused_with_the_row_named(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.errors import InputError
    from palpate.io.append_log import with_crc

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS[:3])
    text = path.read_text()
    # A digit changed in a middle row (not a crash: the file was edited or the disk failed).
    path.write_text(text.replace("0.200000,0.000000,0.020000", "0.200000,0.000000,0.030000"))
    with pytest.raises(InputError, match=r"contacts.csv line 3: .*fails its check column"):
        read_recorded(tmp_path, _grid(2, 2))
    # A whole, valid row of a probe this survey never planned (another survey's).
    path.write_text(text + with_crc("7,3,0.1,0.0,0.02,0,0,1,3.0") + "\n")
    with pytest.raises(InputError, match=r"line 5: probe line 7, index 3 is not in this survey"):
        read_recorded(tmp_path, _grid(2, 2))
    # A valid row of a planned probe, but far from its target (another region's survey).
    path.write_text(text + with_crc("1,1,0.25,0.06,0.02,0,0,1,3.0") + "\n")
    with pytest.raises(InputError, match=r"line 5: the contact at \(0.2500, 0.0600\) m lies 64 mm"):
        read_recorded(tmp_path, _grid(2, 2))
    # The same probe twice.
    path.write_text(text + with_crc(CONTACT_ROWS[0]) + "\n")
    with pytest.raises(InputError, match=r"line 5: probe line 0, index 0 is recorded twice"):
        read_recorded(tmp_path, _grid(2, 2))
    # A file of another format (an older deploy, another program).
    path.write_text("line,index,x,y,z,nx,ny,nz,t\n0,0,0.1,0,0.02,0,0,1,3.0\n")
    with pytest.raises(InputError, match=r"line 1: the header is"):
        read_recorded(tmp_path, _grid(2, 2))
    path.write_bytes(text.encode() + b"0,1,\xff\xfe,0\n0,1\n")
    with pytest.raises(InputError, match="not UTF-8"):
        read_recorded(tmp_path, _grid(2, 2))


def test_estimate_reads_deploys_checked_rows_and_refuses_a_torn_one(tmp_path, capsys):
    from palpate.io.recorded_rows import CONTACT_HEADER

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS)
    assert main(["estimate", str(path), "--method", "thesis-highest", "--out",
                 str(tmp_path / "e")]) == 0
    assert (tmp_path / "e" / "surface.obj").exists()
    path.write_text(path.read_text()[:-7])  # the last row torn by a crash
    assert main(["estimate", str(path), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "contacts.csv line 5: the row is incomplete" in err and "--resume" in err
    assert not (tmp_path / "f").exists()


def _after_first_contact(out: Path, act, timeout_s: float = 120.0) -> threading.Thread:
    """Start a thread that calls ``act()`` once ``out/contacts.csv`` holds a recorded row (or
    gives up after ``timeout_s``): the fault injector of the mid-survey tests."""
    def wait_then_act():
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            path = out / "contacts.csv"
            if path.exists() and len(path.read_text().splitlines()) >= 2:
                act()
                return
            time.sleep(0.05)

    thread = threading.Thread(target=wait_then_act, daemon=True)
    thread.start()
    return thread


# -- hardware in the loop ------------------------------------------------------------------------

# The physics and the survey share this machine's 2 cores with the tests of others: pace both
# at half the wall clock so neither falls behind (the survey times scale with it).
HIL_RATE = 0.5


def _hil_scenario(path: Path) -> Scenario:
    scenario = Scenario()
    scenario.survey.lines, scenario.survey.points = 2, 2
    # A coarser surface mesh: fewer contact polygons, a physics step cheap enough to keep pace.
    scenario.surface.mesh_cells = 16
    # A loaded CI host can delay the emulator's replies past the SDK's default 34 ms timeout.
    scenario.hardware.latency_timer_ms = 32
    scenario.hardware.read_retries = 3
    path.write_text(scenario_to_yaml(scenario))
    return scenario


def _contacts(out: Path) -> np.ndarray:
    """The recorded contacts (line, index, x, y, z, nx, ny, nz, t), every row's check column
    verified."""
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.io.append_log import read_checked_rows

    checked = read_checked_rows(out / "contacts.csv", header=CONTACT_HEADER)
    q = CONTACT_HEADER.split(",").index("quality")
    rows = []
    for _, cells in checked.rows:
        assert cells[q] in ("ok", "edge", "bridged", "tainted"), cells   # issue 25's classes
        rows.append([float(v) for j, v in enumerate(cells) if j != q])
    return np.array(rows)


@pytest.mark.slow
def test_deploy_surveys_the_simulated_arm_end_to_end_and_matches_simulate(tmp_path, capsys):
    from palpate.diagrams.station import surface_from_config
    from palpate.diagrams.survey import run_survey
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=3) as hil:
        rc = main(["deploy", "--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                   "--scenario", str(tmp_path / "scenario.yaml"), "--out", str(out),
                   "--real-time-rate", str(HIL_RATE)])
        truth = hil.truth()
    assert rc == 0, (f"bridge steps {truth['steps']}, late {truth['late']}",
                     capsys.readouterr().err)
    for name in ("contacts.csv", "surface.obj", "patches.json", "summary.json", "deploy.json",
                 "streams/arm.csv", "streams/imu.csv", "streams/README.md",
                 "report/std_map.png"):
        assert (out / name).exists(), name
    assert not (out / "report" / "error_maps.png").exists()      # no truth on the real arm
    from mcap.reader import make_reader

    with open(out / "survey.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    assert counts["/contacts"] == 4 and counts["/surface_estimate"] == 1
    assert counts["/imu"] > 100 and counts["/tf"] == counts["/joint_states"] > 100
    assert json.loads((out / "deploy.json").read_text())["mcap_messages"] == counts
    got = _contacts(out)
    assert len(got) == 4
    # Against the truth: the pad-face point on the surface and the outward normal.
    surface = surface_from_config(scenario.surface)
    for row in got:
        x, y, z, n = row[2], row[3], row[4], row[5:8]
        assert abs(z - surface.height(x, y)) < 0.002
        angle = math.degrees(math.acos(np.clip(n @ surface.normal(x, y), -1, 1)))
        assert angle < 3.0
    # Against the simulation of the same scenario (what `palpate simulate` runs).
    sim = run_survey(scenario)
    ref = {(c.line, c.index): c for c in sim.contacts}
    assert len(ref) == 4
    for row in got:
        c = ref[(int(row[0]), int(row[1]))]
        assert np.linalg.norm(row[2:5] - c.p_W) < 0.002
        assert math.degrees(math.acos(np.clip(row[5:8] @ c.n_W, -1, 1))) < 3.0


@pytest.mark.slow
def test_deploy_surveys_with_the_module_firmware_as_the_sensor_side(tmp_path, capsys):
    """The sensor side is firmware/code.py itself (CPython, Adafruit's drivers, the chip fakes
    of palpate.hardware.module_sim fed the simulated physics), streaming on a pty."""
    from palpate.diagrams.station import surface_from_config
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=4, sensor="firmware") as hil:
        rc = main(["deploy", "--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                   "--scenario", str(tmp_path / "scenario.yaml"), "--out", str(out),
                   "--real-time-rate", str(HIL_RATE)])
        truth = hil.truth()
    assert rc == 0, (f"bridge steps {truth['steps']}, late {truth['late']}",
                     capsys.readouterr().err)
    got = _contacts(out)
    assert len(got) == 4
    surface = surface_from_config(scenario.surface)
    for row in got:
        x, y, z, n = row[2], row[3], row[4], row[5:8]
        assert abs(z - surface.height(x, y)) < 0.002
        angle = math.degrees(math.acos(np.clip(n @ surface.normal(x, y), -1, 1)))
        assert angle < 3.0
    health = (out / "deploy.json").read_text()
    assert '"corrupt": 0.0' in health and '"nan_frames": 0.0' in health


@pytest.mark.slow
def test_a_servo_fault_mid_survey_stops_safely_keeps_the_data_and_resumes(tmp_path, capsys):
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=5) as hil:
        common = ["--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                  "--real-time-rate", str(HIL_RATE)]

        injector = _after_first_contact(out, lambda: hil.fault("arm", "no_reply", 12))
        rc = main(["deploy", *common, "--scenario", str(tmp_path / "scenario.yaml"),
                   "--out", str(out)])
        injector.join(5)
        err = capsys.readouterr().err
        assert rc == 2
        assert "servo ID 12 (joint2): no reply (timeout)" in err
        assert "the arm was stopped (holding at the last measured position)" in err
        assert f"--resume {out}" in err
        first = (out / "contacts.csv").read_text()
        kept = _contacts(out)
        assert 1 <= len(kept) < 4
        assert '"result": "stopped"' in (out / "deploy.json").read_text()

        hil.fault("arm", None, 12)  # the cable is fixed
        rc = main(["deploy", *common, "--resume", str(out)])
        assert rc == 0, capsys.readouterr().err
    text = (out / "contacts.csv").read_text()
    assert text.startswith(first)  # nothing recorded before the fault was lost or rewritten
    done = _contacts(out)
    assert sorted((int(r[0]), int(r[1])) for r in done) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert (out / "surface.obj").exists()


def test_lift_path_rises_straight_up_only_from_a_probing_posture():
    from palpate.app.arm_session import lift_path
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.models import tactile_module as tm

    kin = ArmProbeKinematics()
    start = np.array([0.15, 0.01, 0.03])
    q0 = kin.solve(start, None)
    path = lift_path(q0, 0.07, kin=kin, speed_mps=0.02, dt=0.01)
    assert len(path) == 200  # 40 mm at 20 mm/s, one goal per 10 ms
    faces = []
    for q in path:
        R, p = kin.forward(q)
        faces.append(p + R @ np.asarray(tm.P_EF))
    faces = np.array(faces)
    np.testing.assert_allclose(faces[:, :2], np.tile(start[:2], (200, 1)), atol=1e-6)
    np.testing.assert_allclose(faces[-1, 2], 0.07, atol=1e-6)
    assert np.all(np.diff(faces[:, 2]) > 0)
    assert np.max(np.abs(np.diff(np.array(path), axis=0))) < 0.01  # small joint steps
    # Already at the travel height, or not pointing down (q = 0: x_E horizontal): nothing.
    assert lift_path(kin.solve(np.array([0.15, 0.0, 0.068]), None), 0.07, kin=kin) == []
    assert lift_path(np.zeros(4), 0.3, kin=kin) == []


@pytest.mark.slow
@pytest.mark.parametrize("fault, count, message", [
    ("stale", 2.0, "no valid frame"),
    ("nan", 3, "holds a NaN reading"),
])
def test_a_failed_sensor_stream_mid_survey_stops_safely_and_keeps_the_data(
        tmp_path, capsys, fault, count, message):
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=6) as hil:

        injector = _after_first_contact(out, lambda: hil.fault("sensor", fault, count))
        rc = main(["deploy", "--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                   "--real-time-rate", str(HIL_RATE), "--scenario",
                   str(tmp_path / "scenario.yaml"), "--out", str(out)])
        injector.join(5)
        time.sleep(1.0)  # the servos decelerate onto the hold goal (profile acceleration)
        q_held = hil.truth()["q_true"]
        time.sleep(0.5)
        q_later = hil.truth()["q_true"]
    err = capsys.readouterr().err
    assert rc == 2
    assert f"the tactile sensor stream failed its watchdog ({hil.sensor_port}:" in err
    assert message in err
    assert "the arm was stopped (holding" in err and f"--resume {out}" in err
    # The simulated arm is at rest after the stop (within two encoder ticks).
    assert np.max(np.abs(np.subtract(q_held, q_later))) < 2 * 2 * math.pi / 4096
    kept = _contacts(out)
    assert 1 <= len(kept) < 4 and np.all(np.isfinite(kept))
    status = (out / "deploy.json").read_text()
    assert '"result": "stopped"' in status and '"tripped": 1.0' in status


def test_pacer_sleeps_when_ahead_and_slips_instead_of_racing_when_behind():
    from palpate.app.arm_session import Pacer

    now = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    pacer = Pacer(0.5, max_lag_s=0.05, clock=lambda: now[0], sleep=sleep)
    pacer.start(1.0)
    pacer.wait(1.01)  # 0.01 s simulated at rate 0.5: 0.02 s of wall clock
    assert slept == [pytest.approx(0.02)] and now[0] == pytest.approx(100.02)
    now[0] += 0.5  # descheduled for half a second
    pacer.wait(1.02)
    assert pacer.slips == 1 and pacer.slipped_s == pytest.approx(0.48)
    pacer.wait(1.03)  # the schedule moved: the next step waits its 0.02 s, no burst
    assert slept[-1] == pytest.approx(0.02)
    now[0] += 0.03  # 30 ms late: within max_lag, kept (no slip, no sleep)
    n = len(slept)
    pacer.wait(1.04)
    assert pacer.slips == 1 and len(slept) == n


@pytest.mark.slow
def test_kill_9_at_random_moments_always_resumes_to_every_probe_exactly_once(tmp_path):
    """A HIL deploy killed with SIGKILL at several random moments (seeded), each time resumed:
    the survey ends complete with every planned probe recorded exactly once, whole rows only."""
    import os
    import signal
    import subprocess
    import sys

    from palpate.io.recorded_rows import CONTACT_HEADER, MISS_HEADER
    from palpate.io.append_log import read_checked_rows
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    rng = np.random.default_rng(12)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    kills = []
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=9) as hil:
        common = ["--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                  "--real-time-rate", str(HIL_RATE)]
        first = ["--scenario", str(tmp_path / "scenario.yaml"), "--out", str(out)]
        stops = []
        for attempt in range(8):
            argv = [sys.executable, "-m", "palpate", "deploy", *common,
                    *(["--resume", str(out)] if (out / "scenario.yaml").exists() else first)]
            proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            # Three kills at random moments of the run (start-up, preflight, lift-off, probing,
            # writing a row), then a run left to finish.
            delay = float(rng.uniform(4.0, 30.0)) if attempt < 3 else None
            try:
                log, _ = proc.communicate(timeout=delay if delay is not None else 400)
                if delay is not None:  # finished before its kill
                    kills.append(None)
                if proc.returncode == 0:
                    break
                # A safety stop (on a loaded host: a servo reply late past its retries, the
                # controller's stale-IMU limit) is a safe outcome too; it must say how to resume.
                assert proc.returncode == 2 and "continue with: palpate deploy --resume" in log, log
                stops.append(log.strip().splitlines()[-1])
            except subprocess.TimeoutExpired:
                if delay is None:
                    proc.kill()
                    raise
                proc.send_signal(signal.SIGKILL)
                proc.communicate()
                kills.append(delay)
        else:
            raise AssertionError(f"the survey did not finish: kills {kills}, stops {stops}")
    assert len([k for k in kills if k]) >= 2, kills  # at least two runs really were killed
    keys = []
    for name, header in (("contacts.csv", CONTACT_HEADER), ("misses.csv", MISS_HEADER)):
        if (out / name).exists():
            checked = read_checked_rows(out / name, header=header)
            assert checked.torn is None
            keys += [(int(c[0]), int(c[1])) for _, c in checked.rows]
    assert sorted(keys) == [(0, 0), (0, 1), (1, 0), (1, 1)], (kills, stops, keys)
    assert '"result": "complete"' in (out / "deploy.json").read_text() or \
        '"result": "nothing left to probe"' in (out / "deploy.json").read_text()
    assert not (out / ".palpate.lock").exists()


def _unplug_path(port: str) -> int:
    """Every descriptor of this process open on ``port`` now refers to a hung-up pty (EIO on
    every call: the device pulled out). Returns how many were unplugged."""
    import os

    target = os.path.realpath(port)
    n = 0
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}") != target:
                continue
        except OSError:
            continue
        master, slave = os.openpty()
        os.dup2(slave, int(name))
        os.close(slave)
        os.close(master)
        n += 1
    return n


@pytest.mark.slow
@pytest.mark.parametrize("which", ["sensor", "both"])
def test_an_unplugged_device_mid_survey_is_a_named_safe_stop_with_everything_written(
        tmp_path, capsys, which):
    from palpate.diagrams.hil import HardwareInTheLoop

    scenario = _hil_scenario(tmp_path / "scenario.yaml")
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=HIL_RATE, seed=6) as hil:
        pulled = []

        def unplug():
            pulled.append(_unplug_path(hil.sensor_port))
            if which == "both":
                pulled.append(_unplug_path(hil.arm_port))

        injector = _after_first_contact(out, unplug, timeout_s=150)
        rc = main(["deploy", "--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                   "--real-time-rate", str(HIL_RATE), "--scenario",
                   str(tmp_path / "scenario.yaml"), "--out", str(out)])
        injector.join(5)
    err = capsys.readouterr().err
    assert pulled and all(pulled), pulled
    assert rc == 2, err
    assert "Traceback" not in err
    if which == "sensor":
        assert f"the tactile sensor stream failed its watchdog ({hil.sensor_port}: the port " \
            "failed (OSError" in err, err
    else:  # whichever is noticed first is named; the stop path itself did not raise
        assert "the port failed" in err and "unplugged or without power?" in err, err
    assert f"continue with: palpate deploy --resume {out}" in err
    kept = _contacts(out)
    assert 1 <= len(kept) < 4 and np.all(np.isfinite(kept))
    status = json.loads((out / "deploy.json").read_text())
    assert status["result"] == "stopped" and "the port failed" in status["stop_reason"]
    assert (out / "streams" / "arm.csv").exists() and (out / "streams" / "imu.csv").exists()
    assert not (out / ".palpate.lock").exists()
