"""Calibration: known miscalibrations injected into the module's chip fakes (gyroscope bias,
magnetometer hard and soft iron, a chip turned in the pad, barometer drift), read through the
unchanged firmware and recovered by palpate.app.calibration's procedure; the YAML file and its
errors; the correction in the survey diagram."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.app.calibration import (calibrate_sensors, calibration_to_yaml, load_calibration,
                                 save_calibration)
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware import module_sim as ms
from palpate.hardware import tactile_stream as ts
from palpate.models import tactile_module as tm
from palpate.systems.arm_ik import fk_X_WE
from palpate.systems.sensor_calibration import (Calibration, correct, fit_ellipsoid,
                                                quaternion_to_rotation)

G = 9.80665
DIP, HEADING = math.radians(73.0), math.radians(15.0)
B_W = 56.0 * np.array([math.cos(DIP) * math.cos(HEADING), math.cos(DIP) * math.sin(HEADING),
                       -math.sin(DIP)])  # the Earth's field in W [uT]
GYRO_BIAS = np.array([0.021, -0.013, 0.034])  # [rad/s], chip frame
HARD_IRON = np.array([12.0, -8.0, 5.0])  # [uT]
_S = np.array([[1.06, 0.04, -0.02], [0.04, 0.95, 0.03], [-0.02, 0.03, 1.0]])
SOFT = _S / np.cbrt(np.linalg.det(_S))  # measured = SOFT @ true + HARD (det 1)
AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
ANGLE = math.radians(4.0)  # the chip turned 4 deg in the pad


def _rot(axis, angle):
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


R_SC = _rot(AXIS, ANGLE)  # the chip frame C in S


def R_WS(q):
    return fk_X_WE(q)[:3, :3] @ tm.R_ES


class Station:
    """The pad in the air at joint positions q: gravity and the Earth's field from forward
    kinematics, through the injected errors, into the chip fakes; the firmware streams."""

    def __init__(self, drift_kPa_per_s=0.05, p0=100.7):
        self.module = ms.SimulatedModule(noise=1.0, seed=11)
        lsm = self.module.lsm
        lsm.gyro_bias_C, lsm.mag_hard_iron_C, lsm.mag_soft_iron = GYRO_BIAS, HARD_IRON, SOFT
        self.parser = ts.FrameParser()
        self.drift, self.p0 = drift_kPa_per_s, p0
        self.q = np.zeros(4)

    def move(self, q):
        self.q = np.asarray(q, float)
        R = R_WS(self.q)
        lsm = self.module.lsm
        lsm.accel_C = R_SC.T @ (R.T @ np.array([0.0, 0.0, G]))
        lsm.gyro_C = np.zeros(3)
        lsm.mag_C = R_SC.T @ (R.T @ B_W)

    def record(self, seconds):
        out = {"t": [], "accel": [], "gyro": [], "mag": [], "pressure": []}
        for _ in range(int(round(seconds / 0.1))):
            t = (self.module.clock.ns - self.module.clock.start_ns) * 1e-9
            self.module.mpl.pressure_kPa = self.p0 + self.drift * t
            self.module.frames_bytes.clear()
            self.module.run(0.1)
            for s in self.parser.feed(bytes(self.module.frames_bytes)):
                if s.finite():
                    out["t"].append(s.t_mcu_s)
                    out["accel"].append(s.accel_S)
                    out["gyro"].append(s.gyro_S)
                    out["mag"].append(s.mag_S)
                    out["pressure"].append(s.pressure_kPa)
        return {k: np.asarray(v, float) for k, v in out.items()}


@pytest.fixture(scope="module")
def run():
    station = Station()
    result = calibrate_sensors(move=station.move, record=station.record, forward_R_WS=R_WS,
                               rest_s=10.0, dwell_s=0.5)
    return station, result


def test_the_injected_miscalibration_is_recovered(run):
    station, result = run
    cal = result.calibration
    assert result.poses == 25 and result.rest_samples == 1000
    # Gyroscope bias: the mean of 1000 rest samples (noise 0.003 rad/s, 1 LSB 1.5e-4 rad/s).
    np.testing.assert_allclose(cal.gyro.bias_rad_s, GYRO_BIAS, atol=3e-4)
    # Hard iron within 0.5 uT and soft iron within 1 % (25 poses, 0.3 uT noise per read).
    np.testing.assert_allclose(cal.magnetometer.hard_iron_uT, HARD_IRON, atol=0.5)
    np.testing.assert_allclose(cal.magnetometer.soft_iron, np.linalg.inv(SOFT), atol=0.01)
    assert cal.magnetometer.field_uT == pytest.approx(56.0, rel=0.01)
    # The chip's 4 deg turn in the pad, within 0.2 deg.
    R = quaternion_to_rotation(cal.alignment.q_SC)
    error = math.degrees(math.acos(np.clip((np.trace(R.T @ R_SC) - 1) / 2, -1, 1)))
    assert error < 0.2 and cal.alignment.residual_deg < 0.2
    # Barometer: 0.05 kPa/s drift over 10 s, read at one Padc step (0.13 kPa) with noise.
    assert cal.barometer.drift_kPa_per_s == pytest.approx(0.05, abs=0.005)
    assert cal.barometer.baseline_kPa == pytest.approx(100.7, abs=0.07)


def test_the_corrected_readings_equal_the_truth_at_a_new_pose(run):
    station, result = run
    q = np.array([0.7, -0.3, 0.1, 0.4])
    station.move(q)
    s = station.record(0.5)
    a, w, m = correct(result.calibration, s["accel"].mean(0), s["gyro"].mean(0),
                      s["mag"].mean(0))
    R = R_WS(q)
    np.testing.assert_allclose(a, R.T @ [0, 0, G], atol=0.02)
    np.testing.assert_allclose(w, 0.0, atol=0.002)
    np.testing.assert_allclose(m, R.T @ B_W, atol=0.5)
    # Uncorrected, the errors are far larger than these tolerances.
    assert np.linalg.norm(s["mag"].mean(0) - R.T @ B_W) > 5.0


def test_the_ellipsoid_fit_is_exact_on_exact_data():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(40, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    m = (40.0 * u) @ SOFT.T + HARD_IRON
    fit = fit_ellipsoid(m)
    np.testing.assert_allclose(fit.hard_iron_uT, HARD_IRON, atol=1e-8)
    np.testing.assert_allclose(fit.soft_iron, np.linalg.inv(SOFT), atol=1e-8)
    assert fit.field_uT == pytest.approx(40.0) and fit.residual_uT < 1e-8
    with pytest.raises(ValueError, match="at least 9"):
        fit_ellipsoid(m[:5])


def test_the_file_round_trips_and_names_every_mistake(run, tmp_path):
    _, result = run
    path = save_calibration(result.calibration, tmp_path / "calibration.yaml")
    assert load_calibration(path) == result.calibration
    text = calibration_to_yaml(Calibration())
    assert load_calibration(_write(tmp_path, text)) == Calibration()
    for bad, message in (
            ("gyro:\n  bias_rad_s: [1, 2]\n", "gyro.bias_rad_s is [1, 2]"),
            ("gyro:\n  bias: [1, 2, 3]\n", "unknown key 'bias'"),
            ("pad:\n  x: 1\n", "unknown section 'pad'"),
            ("barometer:\n  baseline_kPa: abc\n", "barometer.baseline_kPa is 'abc'"),
            ("magnetometer:\n  soft_iron: [[1,0,0],[0,-1,0],[0,0,1]]\n",
             "not positive definite"),
            ("gyro: [\n", "not valid YAML"),
            ("- 1\n", "not a mapping")):
        with pytest.raises(Exception, match=message.replace("[", r"\[").replace("]", r"\]")):
            load_calibration(_write(tmp_path, bad))
    with pytest.raises(Exception, match="does not exist"):
        load_calibration(tmp_path / "none.yaml")


def _write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_the_survey_diagram_applies_the_correction():
    from palpate.systems.sensor_calibration import SensorCorrection, rotation_to_quaternion

    cal = Calibration()
    cal.gyro.bias_rad_s = GYRO_BIAS.tolist()
    cal.magnetometer.hard_iron_uT = HARD_IRON.tolist()
    cal.magnetometer.soft_iron = np.linalg.inv(SOFT).tolist()
    cal.alignment.q_SC = rotation_to_quaternion(R_SC)
    system = SensorCorrection(cal)
    context = system.CreateDefaultContext()
    v_S = np.array([0.1, 0.2, 9.7])
    system.GetInputPort("imu_accel_C").FixValue(context, R_SC.T @ v_S)
    system.GetInputPort("imu_gyro_C").FixValue(context, GYRO_BIAS + R_SC.T @ [0.1, 0, 0])
    system.GetInputPort("imu_mag_C").FixValue(context, SOFT @ (R_SC.T @ B_W) + HARD_IRON)
    np.testing.assert_allclose(system.GetOutputPort("imu_accel_S").Eval(context), v_S,
                               atol=1e-12)
    np.testing.assert_allclose(system.GetOutputPort("imu_gyro_S").Eval(context), [0.1, 0, 0],
                               atol=1e-12)
    np.testing.assert_allclose(system.GetOutputPort("imu_mag_S").Eval(context), B_W, atol=1e-9)


def test_the_rotation_sequence_is_safe():
    from palpate.app.calibration import rotation_poses
    from palpate.models import arm
    from palpate.systems.kinematics import ArmSelfCollision

    poses = rotation_poses()
    check = ArmSelfCollision()
    for a, b in zip(poses, poses[1:] + poses[:1]):
        for s in np.linspace(0.0, 1.0, 6):  # the joint-space path between poses too
            q = a + (b - a) * s
            assert np.all(q >= arm.Q_LOWER) and np.all(q <= arm.Q_UPPER)
            X = fk_X_WE(q)
            assert (X[:3, 3] + X[:3, :3] @ np.asarray(tm.P_EF))[2] > 0.15  # pad high in the air
            assert check.pairs(q) == []
    # The pad's z axis points over most of the sphere (the ellipsoid fit needs it).
    z = np.array([R_WS(q)[:, 2] for q in poses])
    assert z[:, 2].min() < -0.9 and z[:, 2].max() > 0.7
    assert z[:, 0].min() < -0.9 and z[:, 1].min() < -0.8 and z[:, 1].max() > 0.8


def test_simulate_and_deploy_refuse_a_bad_calibration_file(tmp_path, capsys):
    from palpate.cli import main

    bad = _write(tmp_path, "gyro:\n  bias_rad_s: 3\n")
    assert main(["simulate", "--calibration", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "gyro.bias_rad_s is 3" in capsys.readouterr().err
    assert main(["deploy", "--arm-port", "/dev/null", "--sensor-port", "/dev/null",
                 "--calibration", str(bad), "--dry-run"]) == 2
    assert "gyro.bias_rad_s is 3" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _feed(bus, module, stop):
    """A bench without physics: the emulated servos' present positions -> forward kinematics ->
    gravity and the Earth's field in S -> the chip (turned by R_SC) -> the firmware."""
    import time as _time

    from palpate.hardware.dynamixel_arm import ticks_to_rad

    while not stop.is_set():
        ticks = [bus.read(i, emu.PRESENT_POSITION) for i in (11, 12, 13, 14)]
        R = R_WS(ticks_to_rad(ticks))
        module.set_reading(accel_S=R_SC.T @ (R.T @ [0.0, 0.0, G]), gyro_S=[0.0, 0.0, 0.0],
                           mag_S=R_SC.T @ (R.T @ B_W))
        _time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.realtime
def test_the_calibrate_command_recovers_the_injected_errors_over_the_emulators(tmp_path,
                                                                                capsys):
    import threading

    from palpate.cli import main
    from palpate.diagrams.scenario import Scenario, scenario_to_yaml

    scenario = Scenario()
    scenario.hardware.profile_velocity = 250  # quick moves between the poses
    scenario.hardware.profile_acceleration = 200
    # Through the hardware station the bus is read during the recordings too (positions every
    # 10 ms, status every 100 ms): as the deploy tests, room for a loaded CI host's replies.
    scenario.hardware.latency_timer_ms = 32
    scenario.hardware.read_retries = 3
    (tmp_path / "s.yaml").write_text(scenario_to_yaml(scenario))
    errors = {"gyro_bias_C": GYRO_BIAS, "mag_hard_iron_C": HARD_IRON, "mag_soft_iron": SOFT}
    stop = threading.Event()
    with emu.EmulatedDynamixelBus([11, 12, 13, 14], ticks={14: 2048 + 1094}) as bus, \
            ms.FirmwareModule(seed=5, noise=1.0, chip_errors=errors) as module:
        feeder = threading.Thread(target=_feed, args=(bus, module, stop), daemon=True)
        feeder.start()
        try:
            rc = main(["calibrate", "--arm-port", bus.port, "--sensor-port", module.port,
                       "--scenario", str(tmp_path / "s.yaml"), "--rest", "2", "--dwell", "0.4",
                       "--out", str(tmp_path / "cal.yaml")])
        finally:
            stop.set()
            feeder.join(2)
        held = bus.read(11, emu.TORQUE_ENABLE)
    captured = capsys.readouterr()
    out = captured.out
    assert rc == 0, captured.err
    assert "calibration:" in out and held == 1  # the arm holds its last pose
    cal = load_calibration(tmp_path / "cal.yaml")
    # Fewer samples on the wall clock (and the feeder's 20 ms lag): wider than the fake clock's.
    np.testing.assert_allclose(cal.gyro.bias_rad_s, GYRO_BIAS, atol=1e-3)
    np.testing.assert_allclose(cal.magnetometer.hard_iron_uT, HARD_IRON, atol=1.0)
    np.testing.assert_allclose(cal.magnetometer.soft_iron, np.linalg.inv(SOFT), atol=0.02)
    R = quaternion_to_rotation(cal.alignment.q_SC)
    assert math.degrees(math.acos(np.clip((np.trace(R.T @ R_SC) - 1) / 2, -1, 1))) < 0.5


@pytest.mark.slow
def test_calibrating_the_simulated_station_recovers_its_sensor_errors(tmp_path, capsys):
    from palpate.cli import main
    from palpate.diagrams.scenario import Scenario, scenario_to_yaml
    from palpate.systems.sensors import STREAM_GYRO, ThreeAxisModel

    scenario = Scenario()
    scenario.seed = 3
    scenario.magnetometer.hard_iron_uT = [10.0, -6.0, 4.0]
    (tmp_path / "s.yaml").write_text(scenario_to_yaml(scenario))
    assert main(["calibrate", "--simulated", "--scenario", str(tmp_path / "s.yaml"),
                 "--rest", "3", "--dwell", "0.3", "--out", str(tmp_path / "c.yaml")]) == 0
    cal = load_calibration(tmp_path / "c.yaml")
    bias = ThreeAxisModel.from_config(scenario.gyroscope, seed=3, stream=STREAM_GYRO).bias
    # 300 rest samples of 0.004 rad/s noise: 2.3e-4 rad/s standard error.
    np.testing.assert_allclose(cal.gyro.bias_rad_s, bias, atol=1e-3)
    np.testing.assert_allclose(cal.magnetometer.hard_iron_uT, [10.0, -6.0, 4.0], atol=0.3)
    np.testing.assert_allclose(cal.magnetometer.soft_iron, np.eye(3), atol=0.01)
    # The simulated chip is square in the pad: the alignment is the pad's sag on its compliant
    # joint, a fraction of a degree.
    R = quaternion_to_rotation(cal.alignment.q_SC)
    assert math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1.0
    assert main(["calibrate", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "--arm-port is missing" in capsys.readouterr().err
