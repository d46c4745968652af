"""``palpate deploy --scout`` (issue 26): scouting points, their travel height, what the scout
concludes from its contacts, and (slow, realtime) a scouted survey through the emulated hardware
(diagrams/hil.py) on the wall clock. Frame W, metres."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from palpate.diagrams.scenario import Scenario, load_scenario, scenario_to_yaml


def test_scout_points_are_the_centre_and_corners_reached_from_the_highest_height():
    from palpate.models.tactile_module import P_EF
    from palpate.app.reach import max_reach_height
    from palpate.app.scout import scout_height, scout_targets
    from palpate.systems.arm_ik import solve_probe_ik

    sc = Scenario()
    targets = scout_targets(sc.survey.region)
    assert [(t.x, t.y) for t in targets] == [(0.15, 0.0), (0.125, -0.025), (0.175, -0.025),
                                            (0.175, 0.025), (0.125, 0.025)]
    h = scout_height(sc, targets)
    assert sc.survey.safe_height_m < h <= max_reach_height(0.0)
    for t in targets:                       # the whole descent is reachable from h
        for z in np.linspace(0.003, h, 8):
            solve_probe_ik((t.x, t.y, z), p_ET=P_EF)
    # 5 mm higher, some scouting point is out of reach (the height is the highest on 5 mm steps)
    from palpate.errors import UnreachableError

    with pytest.raises(UnreachableError):
        for t in targets:
            for z in np.linspace(0.003, h + 0.005, 8):
                solve_probe_ik((t.x, t.y, z), p_ET=P_EF)


def test_scout_sets_the_safe_height_over_the_top_found_and_refuses_a_region_off_the_object():
    from palpate.errors import InputError
    from palpate.app.scout import SCOUT_MARGIN_M, conclude, scout_targets

    sc = Scenario()
    rows = [(0, t.index, t.x, t.y, z) for t, z in zip(scout_targets(sc.survey.region),
                                                      (0.041, 0.030, 0.0312, 0.029, 0.030))]
    found = conclude(sc, rows, [])
    assert found["top_z_m"] == 0.041
    assert sc.survey.safe_height_m == pytest.approx(0.041 + 0.01 + SCOUT_MARGIN_M, abs=1e-9)
    # A corner on the table: refused with a smaller region about the centre, which is inside.
    sc = Scenario()
    rows[2] = (0, 2, 0.175, -0.025, 0.0004)
    with pytest.raises(InputError) as e:
        conclude(sc, rows, [(0, 4, "no contact down to z = 0.0030 m")])
    text = str(e.value)
    assert "(0.175, -0.025) touched the table" in text and "(0.125, 0.025) found nothing" in text
    region = [float(v) for v in text.split("--region ")[-1].split(",")]
    assert region == [0.138, -0.012, 0.162, 0.012]
    # A force-limit miss met the object (height unknown): not a refusal.
    sc = Scenario()
    rows[2] = (0, 2, 0.175, -0.025, 0.031)
    found = conclude(sc, rows[:4], [(0, 4, "force limit: pressure 8.99 kPa over baseline")])
    assert found["top_z_m"] == 0.041 and len(found["touched_without_height"]) == 1


@pytest.mark.slow
@pytest.mark.realtime
def test_deploy_scout_finds_the_top_sets_the_safe_height_and_keeps_its_contacts(tmp_path,
                                                                                capsys):
    from palpate.cli import main
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.diagrams.hil import HardwareInTheLoop
    from palpate.diagrams.station import surface_from_config
    from palpate.io.append_log import read_checked_rows

    rate = 0.5                                    # as tests/test_deploy_hil.py: a shared machine
    scenario = Scenario()
    scenario.survey.lines, scenario.survey.points = 2, 2
    scenario.surface.mesh_cells = 16
    scenario.hardware.latency_timer_ms = 32
    scenario.hardware.read_retries = 3
    # The sensor side is paced by the bridge on a machine shared by many: a frame can come late.
    scenario.hardware.stream_timeout_s = 1.0
    (tmp_path / "scenario.yaml").write_text(scenario_to_yaml(scenario))
    out = tmp_path / "deploy"
    with HardwareInTheLoop(scenario, time_scale=rate, seed=3) as hil:
        rc = main(["deploy", "--arm-port", hil.arm_port, "--sensor-port", hil.sensor_port,
                   "--scenario", str(tmp_path / "scenario.yaml"), "--out", str(out),
                   "--real-time-rate", str(rate), "--scout"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    surface = surface_from_config(scenario.surface)
    q = CONTACT_HEADER.split(",").index("quality")      # issue 25's class: not a number
    scout = [[float(v) for j, v in enumerate(c) if j != q] for _, c in
             read_checked_rows(out / "scout" / "contacts.csv", header=CONTACT_HEADER).rows]
    # On a loaded machine a touch can overshoot to the force limit (a miss that met the object).
    assert len(scout) >= 4 and (out / "scout" / "streams" / "arm.csv").is_file()
    for row in scout:                               # each touch on the object, where it is
        assert abs(row[4] - surface.height(row[2], row[3])) < 0.002
    top = max(r[4] for r in scout)
    kept = load_scenario(out / "scenario.yaml")
    assert kept.survey.safe_height_m == pytest.approx(math.ceil((top + 0.02) * 1e3) / 1e3,
                                                      abs=1e-9)
    status = json.loads((out / "deploy.json").read_text())
    assert status["scout"]["contacts"] == len(scout) and status["result"] == "complete"
    grid = read_checked_rows(out / "contacts.csv", header=CONTACT_HEADER).rows
    assert len(grid) >= 3
    assert "scout: the object's top is at z =" in text.out
    # The touches printed as scout touches, the grid's contacts as contacts (issue 36).
    scout_lines = [ln for ln in text.out.splitlines() if ln.startswith("scout touch ")]
    assert len(scout_lines) >= 4 and all(" of 5: " in ln for ln in scout_lines)
    assert sum(ln.startswith("contact line ") for ln in text.out.splitlines()) == len(grid)


@pytest.mark.realtime
def test_deploy_scout_dry_run_names_the_scouting_points_and_moves_nothing(tmp_path, capsys):
    from palpate.cli import main
    from palpate.hardware import dynamixel_emulator as emu
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    with emu.EmulatedDynamixelBus([11, 12, 13, 14], seed=7) as bus, \
            EmulatedTactileModule(seed=8) as module:
        rc = main(["deploy", "--arm-port", bus.port, "--sensor-port", module.port, "--scout",
                   "--grid", "2x2", "--out", str(tmp_path / "run"), "--dry-run"])
        torque = [bus.read(i, emu.TORQUE_ENABLE) for i in (11, 12, 13, 14)]
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "scout: 5 touches (the region's centre and corners) from a travel height of " \
           "0.094 m" in text
    assert text.count("  scout touch ") == 5 and "  scout touch 1 of 5: (0.1500, 0.0000) m" in text
    assert "  line 0 index 0:" in text                     # the grid's probes, apart from them
    assert torque == [0, 0, 0, 0] and not (tmp_path / "run").exists()
