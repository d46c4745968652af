"""Survey planning (lines of points) and, marked slow, the end-to-end simulated survey."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.systems.survey_plan import parse_grid, parse_region, plan_lines


def test_plan_lines_grid_layout():
    plan = plan_lines((0.10, -0.04, 0.20, 0.04), 3, 5)
    assert len(plan) == 15
    assert [(t.line, t.index) for t in plan[:6]] == [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 0)]
    xs = sorted({t.x for t in plan})
    ys = sorted({t.y for t in plan})
    np.testing.assert_allclose(xs, np.linspace(0.10, 0.20, 5))
    np.testing.assert_allclose(ys, [-0.04, 0.0, 0.04])
    # Along a line only x changes.
    assert {t.y for t in plan if t.line == 1} == {0.0}


def test_serpentine_keeps_indices_along_x():
    plan = plan_lines((0.0, 0.0, 1.0, 1.0), 2, 3, serpentine=True)
    assert [(t.line, t.index) for t in plan] == [(0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0)]
    assert all(abs(t.x - t.index / 2) < 1e-12 for t in plan)


def test_parse_grid_and_region():
    assert parse_grid("5x5") == (5, 5)
    assert parse_grid("9X14") == (9, 14)
    assert parse_region("0.1,-0.05,0.2,0.05") == (0.1, -0.05, 0.2, 0.05)
    with pytest.raises(InputError, match="--grid"):
        parse_grid("5by5")
    with pytest.raises(InputError, match="fewer than 2"):
        parse_grid("1x5")
    with pytest.raises(InputError, match="--region.*reversed"):
        parse_region("0.2,0,0.1,0.1")
    with pytest.raises(InputError, match="four"):
        parse_region("0.1,0.2")


# ---- palpate simulate: options checked before running ---------------------------------------
from palpate.cli import main as cli_main  # noqa: E402


@pytest.mark.parametrize("argv, needle", [
    (["--grid", "1x5"], "--grid"),
    (["--grid", "five"], "--grid"),
    (["--region", "0.3,0,0.2,0.1"], "--region"),
    (["--region", "0.30,-0.02,0.40,0.02"], "out of the arm's reach"),
    (["--surface", "teapot"], "--surface"),
    (["--surface-mesh", "/nonexistent/x.obj"], "--surface-mesh"),
    (["--seed", "-3"], "--seed"),
    (["--method", "magic"], "--method"),
])
def test_bad_option_is_named_before_running(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    code = cli_main(["simulate", "--out", str(out), "--no-progress", *argv])
    assert code == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()          # nothing ran, nothing written


def test_bad_scenario_key_is_named(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("survey:\n  gird: 3\n")
    assert cli_main(["simulate", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "survey.gird" in capsys.readouterr().err


def test_safe_height_below_the_surface_is_named(tmp_path, capsys):
    # The soup can stands 6.7 cm tall: the default 7 cm safe height leaves no clearance.
    code = cli_main(["simulate", "--surface", "ycb_soup_can", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "survey.safe_height_m" in err and "give --safe-height" in err
    # The advice is rounded up: the crest (z ~ 0.068 m) plus the 10 mm clearance.
    need = float(err.split("give --safe-height ")[1].split()[0])
    assert need >= 0.078 and abs(round(need * 1e3) - need * 1e3) < 1e-6


# ---- the whole survey, 2x2, end to end (CI) ---------------------------------------------------
@pytest.mark.slow
def test_simulate_2x2_end_to_end(tmp_path):
    import csv
    import json

    from palpate.io.contacts import read_contacts

    out = tmp_path / "sim"
    assert cli_main(["simulate", "--grid", "2x2", "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "report" / "metrics.json").read_text())
    assert m["final_phase"] == "DONE"
    assert m["probes"] == {"planned": 4, "contacts": 4, "misses": 0, "miss_list": []}
    # The thesis-level accuracy the benchmark targets at 5x5, with slack for a 2x2 survey.
    assert m["contacts"]["normal_error_deg"]["median"] <= 2.0
    assert m["contacts"]["normal_error_deg"]["max"] <= 4.0
    # A flat pad on a curved surface touches where the surface is tangent to it: the recorded
    # face point lies on that tangent plane (hydroelastic penetration and the compression
    # model's error: under 0.6 mm) and within the face's half width (12 mm) of the touch.
    assert m["contacts"]["tangent_plane_distance_mm"]["max"] <= 0.6
    assert m["contacts"]["position_error_mm"]["max"] <= 12.0
    assert m["max_contact_force_N"] <= 3.0
    assert m["surface"]["coverage"] == 1.0 and m["surface"]["rmse_mm"] < 5.0
    # contacts.csv is what `palpate estimate` reads, plus the truth columns.
    p, n, lines, idx, _ = read_contacts(out / "contacts.csv")
    assert len(p) == 4 and sorted(zip(lines, idx)) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    with open(out / "contacts.csv") as f:
        header = next(csv.reader(f))
    assert header[:8] == ["line", "index", "x", "y", "z", "nx", "ny", "nz"]
    assert {"x_true", "nz_true", "normal_error_deg", "quality"} <= set(header)
    for name in ("surface.obj", "surface.ply", "patches.json", "replay.html", "streams/README.md",
                 "streams/arm.csv", "streams/imu.csv", "streams/barometer.csv",
                 "streams/fusion.csv", "streams/truth.csv"):
        assert (out / name).stat().st_size > 100, name
    pngs = sorted(x.name for x in (out / "report").glob("*.png"))
    assert pngs == ["error_maps.png", "fig5_3_barometer.png", "fig5_4_accelerometer.png",
                    "fig5_5_gyroscope.png", "fig5_6_translation.png", "fig5_7_orientation.png",
                    "fig5_8_markers.png", "fig5_9_estimation.png"]
    # The MCAP log: one message per logged sample and per contact, the estimate once.
    from mcap.reader import make_reader

    with open(out / "survey.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[c].topic: n
              for c, n in summary.statistics.channel_message_counts.items()}
    n_imu = len(np.genfromtxt(out / "streams" / "imu.csv", delimiter=",", skip_header=1))
    assert counts["/imu"] == n_imu and counts["/contacts"] == 4
    assert counts["/surface_estimate"] == 1 and counts["/tf"] == counts["/joint_states"] > 0
    # The contact detector on the simulated barometer agrees with the true pad force: contact
    # flagged wherever the true compression is clearly above the threshold's force (0.3 kPa at
    # 2.5 kPa/N = 0.12 N; 0.5 N leaves room for noise), and never with the pad unloaded.
    baro = np.genfromtxt(out / "streams" / "barometer.csv", delimiter=",", names=True)
    truth = np.genfromtxt(out / "streams" / "truth.csv", delimiter=",", names=True)
    k = min(len(baro), len(truth))
    loaded = truth["compression_N"][:k] > 0.5
    unloaded = truth["compression_N"][:k] < 0.01
    flagged = baro["in_contact"][:k] > 0.5
    assert loaded.any() and np.mean(flagged[loaded]) > 0.97
    assert np.mean(flagged[unloaded]) < 0.02      # the release lags by off_samples only
    imu = np.genfromtxt(out / "streams" / "imu.csv", delimiter=",", names=True)
    # At rest the accelerometer reads about +g along z_S (pad face down): median over the run.
    assert abs(np.median(imu["az_S_mps2"]) - 9.81) < 0.3


@pytest.mark.slow
def test_survey_over_a_surface_5mm_higher_than_predicted_stays_under_the_force_limit():
    """Issue 15: the estimate's prediction shifted 5 mm below the real surface (the controller's
    test offset) on a 4x4 survey of the default surface (17 mm spacing: predictions are sure
    from the fourth probe on). Every probe is recorded, the true pad force stays under the
    scenario's 3 N limit, and the predicted approaches met the surface in their slow descent."""
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import run_survey
    from palpate.app.survey_metrics import probe_timing

    scenario = Scenario()
    scenario.survey.lines = scenario.survey.points = 4
    result = run_survey(scenario, controller_overrides={"prediction_offset_m": -0.005})
    assert result.status.phase == "DONE", result.status.stop_reason
    assert len(result.contacts) == 16 and not result.misses
    force = np.linalg.norm(result.logs["sim_pad_force_N"][1], axis=1)
    assert force.max() <= scenario.survey.force_limit_N
    timing = probe_timing(result)
    assert timing["approach"]["predicted"] >= 6, timing
    # Issue 23: the arm is no faster than the contact speed where the face meets the surface
    # in a descent (ARRIVE waits for the servos to catch up with the end of the timed path, so
    # the speed in the force bound of docs/survey.md is the arm's, not only the command's).
    from palpate.systems.probe_state import PHASES

    t_ph, code = result.logs["phase"]
    names = [PHASES[int(c)] for c in code[:, 0]]
    tf, f = result.logs["sim_pad_force_N"]
    touching = np.linalg.norm(f, axis=1) > 0.02
    tF, F = result.logs["sim_X_WF_true"]
    in_descent = []
    for j in np.flatnonzero(touching[1:] & ~touching[:-1]) + 1:
        k = int(np.searchsorted(tF, tf[j]))
        if names[min(int(np.searchsorted(t_ph, tf[j])), len(names) - 1)] == "DESCEND":
            in_descent.append((F[k - 2, 2] - F[k, 2]) / (tF[k] - tF[k - 2]))
    assert len(in_descent) >= 3, in_descent
    assert max(in_descent) <= 1.25 * scenario.survey.descent_speed_mps, np.round(in_descent, 4)
    # The 5 mm error was in force: each predicted approach planned from the estimate over the
    # contacts recorded before it, minus 5 mm.
    from palpate.systems.probe_motion import fit_predictor, predict_under_pad

    for k, r in enumerate(result.status.probe_log):
        if r.approach != "predicted":
            continue
        z0, _, _ = predict_under_pad(fit_predictor(result.contacts[:k]),
                                     *_target_xy(result.plan, r), 0.012)
        assert r.predicted_z == pytest.approx(z0 - 0.005, abs=1e-9)


def _target_xy(plan, record):
    tg = next(t for t in plan if (t.line, t.index) == (record.line, record.index))
    return tg.x, tg.y
