"""``palpate texture record`` against the emulated bus and tactile module (preflight, dry run)
and, end to end, hardware in the loop: record slides, train on them, classify, evaluate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from palpate.cli import main
from palpate.diagrams.scenario import Scenario, scenario_to_yaml
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware.tactile_emulator import EmulatedTactileModule
from palpate.models.surfaces import get_surface
from palpate.io.recordings import POSITION_COLUMNS, read_recording

pytestmark = pytest.mark.realtime

RAMP = get_surface("curved_ramp")
HIL_RATE = 0.5  # as tests/test_deploy_hil.py: physics and host paced at half the wall clock


def _scenario() -> Scenario:
    sc = Scenario()
    sc.surface.name = "curved_ramp"
    sc.surface.mesh = ""
    sc.surface.mesh_cells = 16
    sc.hardware.latency_timer_ms = 32
    sc.hardware.read_retries = 3
    return sc


def _survey(tmp_path: Path, scenario: Scenario) -> Path:
    """A deploy-like survey directory: contacts of a 3x3 grid on the true ramp, scenario.yaml."""
    d = tmp_path / "survey"
    d.mkdir()
    rows = ["line,index,x,y,z,nx,ny,nz,t"]
    for li, yy in enumerate((-0.025, 0.0, 0.025)):
        for i, xx in enumerate((0.125, 0.15, 0.175)):
            n = np.ravel(RAMP.normal(xx, yy))
            rows.append(f"{li},{i},{xx},{yy},{float(RAMP.height(xx, yy))},{n[0]},{n[1]},{n[2]},0")
    (d / "contacts.csv").write_text("\n".join(rows) + "\n")
    (d / "scenario.yaml").write_text(scenario_to_yaml(scenario))
    return d


def test_options_are_checked_before_any_device(tmp_path, capsys):
    survey = _survey(tmp_path, _scenario())
    base = ["texture", "record", "--arm-port", "/dev/null-arm", "--sensor-port", "/dev/null-s",
            "--survey", str(survey), "--out", str(tmp_path / "set")]
    for extra, msg in ((["--label", "a/b"], "--label: 'a/b' cannot name a folder"),
                       (["--label", "B", "--repeats", "0"], "--repeats"),
                       (["--label", "B", "--speed", "40"], "--speed: 40.0 mm/s is outside"),
                       (["--label", "B", "--real-time-rate", "3"], "--real-time-rate is 3.0")):
        assert main(base + extra) == 2
        assert msg in capsys.readouterr().err
    assert main(base[:-4] + ["--survey", str(tmp_path / "nope"), "--label", "B"]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert not (tmp_path / "set").exists()


def test_dry_run_preflights_the_devices_and_moves_nothing(tmp_path, capsys):
    with emu.EmulatedDynamixelBus([11, 12, 13, 14], seed=3) as bus, \
            EmulatedTactileModule(seed=4) as module:
        survey = _survey(tmp_path, _scenario())
        args = ["texture", "record", "--arm-port", bus.port, "--sensor-port", module.port,
                "--survey", str(survey), "--label", "B", "--out", str(tmp_path / "set")]
        assert main(args + ["--dry-run"]) == 0
        out = capsys.readouterr().out
        assert "servos [11, 12, 13, 14] answer" in out and "reachable" in out
        assert not (tmp_path / "set").exists()
        for dxl_id in (11, 12, 13, 14):
            assert bus.read(dxl_id, emu.TORQUE_ENABLE) == 0
        bus.set_fault(12, "dead")
        assert main(args) == 2
        assert "servo ID 12 (joint2)" in capsys.readouterr().err
        assert not (tmp_path / "set").exists()


@pytest.mark.slow
def test_record_train_classify_evaluate_hardware_in_the_loop(tmp_path, capsys):
    from palpate.diagrams.hil import HardwareInTheLoop
    from palpate.app.texture.simulated import write_synthetic_set

    sc = _scenario()
    survey = _survey(tmp_path, sc)
    sset = tmp_path / "set"
    with HardwareInTheLoop(sc, time_scale=HIL_RATE, seed=9) as hil:
        rc = main(["texture", "record", "--arm-port", hil.arm_port, "--sensor-port",
                   hil.sensor_port, "--survey", str(survey), "--label", "smooth", "--repeats",
                   "2", "--speed", "20", "--out", str(sset), "--real-time-rate", str(HIL_RATE)])
        truth = hil.truth()
    assert rc == 0, (truth, capsys.readouterr().err)
    files = sorted((sset / "smooth").glob("slide_*.csv"))
    assert [f.name for f in files] == ["slide_000.csv", "slide_001.csv"]
    for f in files:
        rec = read_recording(f)
        assert all(c in rec.columns for c in POSITION_COLUMNS)
        assert {"ax_S_mps2", "gz_S_radps", "mz_S_uT", "pressure_kPa"} <= set(rec.columns)
        p = np.column_stack([rec.columns[c] for c in POSITION_COLUMNS])
        # The slide: about 40 mm of x (0.17 -> 0.13 m, the survey's x less the pad margin),
        # downhill, the pad in contact (pressure above its in-air baseline, ~1 N x 2.5 kPa/N).
        assert p[0, 0] - p[-1, 0] == pytest.approx(0.04, abs=0.003)
        assert rec.columns["pressure_kPa"].mean() > 100.0
    # Train on the recorded slides and simulated ones of a grating, classify, evaluate.
    write_synthetic_set(sset, textures=("B",), speeds_m_s=(0.02,), seeds=(1, 2))
    model = tmp_path / "model.json"
    assert main(["texture", "train", str(sset), "--out", str(model)]) == 0
    saved = json.loads(model.read_text())
    assert saved["counts"] == {"B": 2, "smooth": 2}
    assert saved["speed_m_s"]["min"] == pytest.approx(0.02, rel=0.1)   # measured, from p_WE
    capsys.readouterr()
    assert main(["texture", "classify", str(model), str(files[0])]) == 0
    assert ": smooth (confidence" in capsys.readouterr().out
    assert main(["texture", "evaluate", str(sset), "--out", str(tmp_path / "eval")]) == 0
    res = json.loads((tmp_path / "eval" / "evaluate.json").read_text())
    assert res["recordings"] == 4 and res["ours"]["accuracy"] >= res["baseline"]["accuracy"]


@pytest.mark.slow
def test_a_servo_fault_mid_record_stops_the_arm_and_keeps_the_slides_recorded(tmp_path, capsys):
    import threading
    import time

    from palpate.diagrams.hil import HardwareInTheLoop

    sc = _scenario()
    survey = _survey(tmp_path, sc)
    folder = tmp_path / "set" / "B"
    with HardwareInTheLoop(sc, time_scale=HIL_RATE, seed=11) as hil:

        def inject_after_first_slide():
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline:
                if (folder / "slide_000.csv").exists():
                    time.sleep(1.0)               # into the second slide's approach
                    hil.fault("arm", "no_reply", 12)
                    return
                time.sleep(0.05)

        injector = threading.Thread(target=inject_after_first_slide, daemon=True)
        injector.start()
        rc = main(["texture", "record", "--arm-port", hil.arm_port, "--sensor-port",
                   hil.sensor_port, "--survey", str(survey), "--label", "B", "--repeats", "3",
                   "--speed", "20", "--out", str(tmp_path / "set"),
                   "--real-time-rate", str(HIL_RATE)])
        injector.join(5)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "servo ID 12 (joint2)" in err
    assert "The arm was stopped; 1 slide(s) recorded so far are safe" in err
    assert [f.name for f in folder.glob("*.csv")] == ["slide_000.csv"]
    assert read_recording(folder / "slide_000.csv").has_positions
