"""``palpate deploy`` in the loop (slow): full surveys through dynamixel-sdk against the
emulators driven by the simulated station, faults mid-survey (a servo, the sensor stream, an
unplugged device, kill -9) and --resume."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from palpate.cli import main
from palpate.diagrams.scenario import Scenario, scenario_to_yaml

# Emulated devices on the wall clock: run apart from CPU-heavy tests (Makefile's second phase).
pytestmark = pytest.mark.realtime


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


def _four_contacts_on_the_truth(out, scenario):
    """The 4 recorded rows of ``out``, each checked against the truth surface in W: the pad-face
    point within 2 mm of its height and the outward normal within 3 deg of its normal."""
    from palpate.diagrams.station import surface_from_config

    got = _contacts(out)
    assert len(got) == 4
    surface = surface_from_config(scenario.surface)
    for row in got:
        x, y, z, n = row[2], row[3], row[4], row[5:8]
        assert abs(z - surface.height(x, y)) < 0.002
        angle = math.degrees(math.acos(np.clip(n @ surface.normal(x, y), -1, 1)))
        assert angle < 3.0
    return got


@pytest.mark.slow
def test_deploy_surveys_the_simulated_arm_end_to_end_and_matches_simulate(tmp_path, capsys):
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
    got = _four_contacts_on_the_truth(out, scenario)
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
    _four_contacts_on_the_truth(out, scenario)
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
