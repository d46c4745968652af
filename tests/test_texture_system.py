"""Texture exploration through Drake: the excitation LeafSystem and the slide controller through
their contexts, the wrapped station's ports, a short simulated slide, and `palpate texture`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from palpate.cli import main
from palpate.diagrams.scenario import Scenario
from palpate.models.surfaces import get_surface
from palpate.systems.slide_plan import (PHASES, SlideConfig, SlideController, SlideSupervisor,
                                        plan_slide)
from palpate.systems.texture import (TEXTURES, ExcitationParams, TextureExcitation,
                                     TextureExcitationSystem, TextureField,
                                     digitisers_from_scenario)

FLAT = get_surface("flat")
RAMP = get_surface("curved_ramp")


def _system(texture="B", direction=1.0):
    sc = Scenario()
    field = TextureField(TEXTURES[texture], FLAT, x_range=(0.10, 0.20), y0=0.0)
    model = TextureExcitation(field, direction=direction, kPa_per_N=sc.barometer.kPa_per_N)
    d = digitisers_from_scenario(sc)
    return TextureExcitationSystem(model, imu_rate_hz=100.0, baro_rate_hz=50.0, mag_rate_hz=100.0,
                                   accel=d["accel"], gyro=d["gyro"], mag=d["mag"],
                                   baro=d["baro"]), model, sc


def _fix(system, context, *, x_F, force):
    system.GetInputPort("accel_in").FixValue(context, [0.0, 0.0, 9.80665])
    system.GetInputPort("gyro_in").FixValue(context, [0.0, 0.0, 0.0])
    system.GetInputPort("mag_in").FixValue(context, [15.0, 4.0, -50.0])
    system.GetInputPort("pressure_in").FixValue(context, [101.3])
    system.GetInputPort("compression_N").FixValue(context, [force])
    system.GetInputPort("X_WF").FixValue(context, RigidTransform([x_F, 0.0, 0.025]))
    system.GetInputPort("X_WS").FixValue(context, RigidTransform([x_F, 0.0, 0.029]))


def test_excitation_system_adds_nothing_without_contact():
    system, _, sc = _system()
    sim = Simulator(system)
    _fix(system, sim.get_mutable_context(), x_F=0.15, force=0.0)
    sim.AdvanceTo(0.2)
    ctx = sim.get_context()
    d = digitisers_from_scenario(sc)
    np.testing.assert_allclose(system.GetOutputPort("imu_accel_S").Eval(ctx),
                               d["accel"](np.array([0.0, 0.0, 9.80665])))
    np.testing.assert_allclose(system.GetOutputPort("pressure_kPa").Eval(ctx),
                               d["baro"](101.3))
    np.testing.assert_allclose(system.GetOutputPort("imu_mag_S").Eval(ctx), [15.0, 4.0, -50.0])


def test_excitation_system_settles_on_a_ridge_to_the_model_pressure():
    # The face held still with its riding edge on texture B: the oscillator settles at the edge
    # height u, so the barometer reads baseline + kPa_per_N * k_edge * u (re-digitised).
    system, model, sc = _system("B")
    sim = Simulator(system)
    # Edge at s = (x_F - 0.10) - L/2 = 15 mm: a ridge centre of the 3 mm grating.
    x_F = 0.127
    _fix(system, sim.get_mutable_context(), x_F=x_F, force=1.0)
    sim.AdvanceTo(0.5)
    ctx = sim.get_context()
    u = float(model.field.edge_height(x_F, 0.0, 1.0)[0])
    assert u > 0.2e-3
    state = system.GetOutputPort("texture_state").Eval(ctx)
    assert state[0] == pytest.approx(u, rel=1e-9)
    assert state[1] == pytest.approx(u, rel=1e-6)
    dp = sc.barometer.kPa_per_N * ExcitationParams().k_edge_N_per_m * u
    assert state[3] == pytest.approx(dp, rel=1e-6)
    d = digitisers_from_scenario(sc)
    np.testing.assert_allclose(system.GetOutputPort("pressure_kPa").Eval(ctx),
                               d["baro"](101.3 + dp))
    # Held still: no angular rate, the field turned by theta = u / L about the rock axis.
    np.testing.assert_allclose(system.GetOutputPort("imu_gyro_S").Eval(ctx), 0.0, atol=1e-6)
    assert not np.allclose(system.GetOutputPort("imu_mag_S").Eval(ctx), [15.0, 4.0, -50.0])


def test_excitation_system_keeps_the_oscillator_in_its_context():
    # The model object is not written during a run: a second run from a clone of the start
    # repeats the first exactly, and the model's own streaming oscillator stays at rest.
    system, model, _ = _system("B")
    sim = Simulator(system)
    _fix(system, sim.get_mutable_context(), x_F=0.127, force=1.0)
    start = sim.get_context().Clone()
    sim.AdvanceTo(0.3)
    first = system.GetOutputPort("texture_state").Eval(sim.get_context()).copy()
    assert first[1] > 0.2e-3                          # the pad edge rode up the ridge
    np.testing.assert_array_equal(model.osc.x, [0.0, 0.0])
    assert model.osc.u_prev == 0.0
    sim.reset_context(start)
    sim.AdvanceTo(0.3)
    np.testing.assert_array_equal(
        system.GetOutputPort("texture_state").Eval(sim.get_context()), first)


def test_slide_controller_follows_the_plan_through_its_context():
    class Est:
        def height_upper(self, x, y):
            return RAMP.height(x, y) + 0.2e-3

    plan = plan_slide(Est(), x_start=0.17, x_end=0.13, y0=0.0,
                      config=SlideConfig(speed_m_s=0.02), q_start=Scenario().servo.q0)
    ctrl = SlideController(SlideSupervisor(plan, max_excess_kPa=7.5), period_s=0.01)
    sim = Simulator(ctrl)
    ctx = sim.get_mutable_context()
    ctrl.GetInputPort("pressure_kPa").FixValue(ctx, [101.3])
    t = round(0.5 * (plan.window[0] + plan.window[1]), 2)      # an update instant
    sim.AdvanceTo(t + 0.005)                                      # held since t
    np.testing.assert_allclose(ctrl.GetOutputPort("arm_position_command").Eval(ctx),
                               plan.q_at(t), atol=1e-12)
    assert PHASES[int(ctrl.GetOutputPort("phase").Eval(ctx)[0])] == "SLIDE"
    ctrl.GetInputPort("pressure_kPa").FixValue(ctx, [101.3 + 8.0])
    sim.AdvanceTo(t + 0.05)
    assert PHASES[int(ctrl.GetOutputPort("phase").Eval(ctx)[0])] == "STOPPED"


def test_slide_controller_keeps_its_latch_and_baseline_in_the_context():
    class Est:
        def height_upper(self, x, y):
            return RAMP.height(x, y) + 0.2e-3

    plan = plan_slide(Est(), x_start=0.17, x_end=0.13, y0=0.0,
                      config=SlideConfig(speed_m_s=0.02), q_start=Scenario().servo.q0)
    ctrl = SlideController(SlideSupervisor(plan, max_excess_kPa=7.5), period_s=0.01)
    sim = Simulator(ctrl)
    ctx = sim.get_mutable_context()
    ctrl.GetInputPort("pressure_kPa").FixValue(ctx, [101.3])
    sim.Initialize()
    sim.AdvanceTo(0.005)
    # The reading at t = 0 is counted once (the initialization event takes none).
    assert ctrl.safety(ctx).n_base == 1
    fresh = ctx.Clone()
    t = round(0.5 * (plan.window[0] + plan.window[1]), 2)
    sim.AdvanceTo(t)
    ctrl.GetInputPort("pressure_kPa").FixValue(ctx, [101.3 + 8.0])
    sim.AdvanceTo(t + 0.05)
    stopped = ctx.Clone()
    assert ctrl.outcome(stopped)["phase"] == "STOPPED"
    assert "over the limit 7.500 kPa" in ctrl.outcome(stopped)["stop_reason"]
    # Another run from the earlier clone is not stopped: nothing of the first run is on self.
    assert ctrl.outcome(fresh) == {"phase": "DONE", "stop_reason": "", "max_excess_kPa": 0.0,
                                   "baseline_kPa": 101.3}
    # The controller ends the run lift_s after the stop.
    status = sim.AdvanceTo(t + 5.0)
    assert status.reason() == status.ReturnReason.kReachedTerminationCondition
    assert ctx.get_time() == pytest.approx(ctrl.safety(ctx).stopped_at + ctrl.lift_s, abs=0.011)


@pytest.mark.slow
def test_textured_station_exports_the_contract_and_a_slide_reads_the_grating():
    from palpate.diagrams.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
    from palpate.diagrams.texture import make_texture_station, run_texture_slide
    from palpate.systems.surface_estimator import estimate_from_arrays
    from palpate.systems.texture_features import stream_spectra

    sc = Scenario()
    sc.surface.name = "curved_ramp"
    station = make_texture_station(sc, texture=TEXTURES["D"], x_range=(0.10, 0.20), y0=0.0,
                                   direction=-1.0)
    ins = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert set(CONTRACT_INPUTS) == ins
    assert set(CONTRACT_OUTPUTS) <= outs and "sim_texture_state" in outs
    assert all(n in CONTRACT_OUTPUTS or n.startswith("sim_") for n in outs)

    P, N = RAMP.probe_grid(3, 3, region=(0.125, -0.025, 0.175, 0.025))
    lines, idx = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    est = estimate_from_arrays(P.reshape(-1, 3), N.reshape(-1, 3), lines.ravel(), idx.ravel())
    plan = plan_slide(est, x_start=0.165, x_end=0.14, y0=0.0,
                      config=SlideConfig(speed_m_s=0.02, move_s=1.0, descend_s=1.0,
                                         settle_s=0.3, lift_s=0.5), q_start=sc.servo.q0)
    run = run_texture_slide(sc, plan, texture=TEXTURES["D"])
    assert run.phase == "DONE"
    tc, c = run.logs["sim_pad_compression_N"]
    w = (tc >= run.streams.window[0]) & (tc <= run.streams.window[1])
    assert 0.3 < c[w].min() and c[w].max() < 3.0          # light contact all along the slide
    sp = stream_spectra(run.streams)
    for name in ("pressure", "accel", "gyro"):
        assert sp[name].k_dominant == pytest.approx(800.0, rel=0.05)


# ---- the command -------------------------------------------------------------------------------
def _survey_dir(tmp_path: Path, surface_name="curved_ramp") -> Path:
    d = tmp_path / "survey"
    (d / "report").mkdir(parents=True)
    rows = ["line,index,x,y,z,nx,ny,nz"]
    for li, yy in enumerate((-0.025, 0.0, 0.025)):
        for i, xx in enumerate((0.125, 0.15, 0.175)):
            z = float(RAMP.height(xx, yy))
            nn = np.ravel(RAMP.normal(xx, yy))
            rows.append(f"{li},{i},{xx},{yy},{z},{nn[0]},{nn[1]},{nn[2]}")
    (d / "contacts.csv").write_text("\n".join(rows) + "\n")
    (d / "report" / "metrics.json").write_text(json.dumps({"surface_name": surface_name}))
    return d


@pytest.mark.parametrize("extra, message", [
    (["--texture", "E"], "--texture: no texture named 'E'"),
    (["--speed", "50"], "--speed: 50.0 mm/s is outside 2-20 mm/s"),
    (["--seed", "-1"], "--seed: -1 is negative"),
    (["--depth", "5"], "--depth"),
    (["--y", "0.2"], "--y: y = 0.2000 m is outside the survey"),
])
def test_cli_option_errors_write_nothing(tmp_path, capsys, extra, message):
    survey = _survey_dir(tmp_path)
    out = tmp_path / "out"
    assert main(["texture", "--survey", str(survey), "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_survey_errors(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["texture", "--survey", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "is not a directory" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["texture", "--survey", str(empty), "--out", str(out)]) == 2
    assert "has no contacts.csv" in capsys.readouterr().err
    mesh = _survey_dir(tmp_path / "m", surface_name="soup_can.obj")
    assert main(["texture", "--survey", str(mesh), "--out", str(out)]) == 2
    assert "no analytic truth" in capsys.readouterr().err
    bad = _survey_dir(tmp_path / "b")
    text = (bad / "contacts.csv").read_text().splitlines()
    cells = text[3].split(",")
    cells[2] = "abc"
    text[3] = ",".join(cells)
    (bad / "contacts.csv").write_text("\n".join(text) + "\n")
    assert main(["texture", "--survey", str(bad), "--out", str(out)]) == 2
    assert "contacts.csv line 4" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_cli_writes_streams_spectra_report_and_prediction(tmp_path, capsys):
    survey = _survey_dir(tmp_path)
    out = tmp_path / "out"
    assert main(["texture", "--survey", str(survey), "--texture", "B", "--speed", "20",
                 "--seed", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "texture B: predicted B" in printed
    report = json.loads((out / "report" / "texture.json").read_text())
    run = report["runs"]["B"]
    assert run["predicted"] == "B" and run["phase"] == "DONE" and report["seed"] == 3
    assert run["streams"]["pressure"]["k_dominant_per_m"] == pytest.approx(333.3, rel=0.05)
    for f in ("imu.csv", "barometer.csv", "arm.csv", "truth.csv"):
        assert (out / "streams" / "B" / f).stat().st_size > 1000
    header = (out / "streams" / "B" / "imu.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,ax_S_mps2")
    assert (out / "spectra" / "B.csv").read_text().startswith("stream,f_Hz,k_per_m,psd")
    assert (out / "report" / "B_spectra.png").stat().st_size > 10000
    # The slide as a recording of the full simulated station: a model trained on the pure
    # excitation core at another speed (12 mm/s) and force names it.
    from palpate.recordings import read_recording
    from palpate.texture_learning import classify_files, save_model, train_model
    from palpate.texture_learning import write_synthetic_set

    rec_path = out / "recordings" / "B" / "sim_s3.csv"
    rec = read_recording(rec_path)
    assert rec.has_positions and "pressure_kPa" in rec.columns
    write_synthetic_set(tmp_path / "set", speeds_m_s=(0.012,), forces_N=(1.3,), seeds=(0, 1),
                        x_start=0.17, x_end=0.13)
    model = train_model(tmp_path / "set")
    save_model(model, tmp_path / "model.json")
    (res,) = classify_files(tmp_path / "model.json", [rec_path])
    # The best label: `unknown` is calibrated on the training set's own speed and force.
    assert res["best"] == "B" and res["label"] in ("B", "unknown"), res


@pytest.mark.slow
def test_comparison_figures_per_sensor(tmp_path):
    from palpate.commands.texture import plot_comparison
    from palpate.systems.texture import synthetic_slide
    from palpate.systems.texture_features import stream_spectra

    class Run:
        def __init__(self, streams):
            self.streams = streams

    results = {}
    for name in ("A", "B"):
        st = synthetic_slide(TEXTURES[name], RAMP, Scenario(), speed_m_s=0.02, seed=1,
                             x_start=0.17, x_end=0.15)
        results[name] = {"run": Run(st), "spectra": stream_spectra(st)}
    plot_comparison(tmp_path, results)
    for key in ("pressure", "accel", "gyro", "mag"):
        assert (tmp_path / f"compare_{key}.png").stat().st_size > 10000


@pytest.mark.slow
@pytest.mark.realtime
def test_the_same_slide_runs_over_the_hardware_station_against_the_emulators():
    import dataclasses as dc

    from palpate.diagrams.texture import run_texture_slide
    from palpate.hardware import dynamixel_emulator as emu
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    class Est:
        def height_upper(self, x, y):
            return RAMP.height(x, y) + 0.2e-3

    with emu.EmulatedDynamixelBus([11, 12, 13, 14], seed=1) as bus, \
            EmulatedTactileModule(rate_hz=100.0, seed=2) as module:
        sc = Scenario()
        sc.hardware = dc.replace(sc.hardware, arm_port=bus.port, sensor_port=module.port,
                                 profile_velocity=0, profile_acceleration=0)
        plan = plan_slide(Est(), x_start=0.165, x_end=0.15, y0=0.0,
                          config=SlideConfig(speed_m_s=0.02, move_s=0.5, descend_s=0.5,
                                             settle_s=0.2, lift_s=0.3), q_start=sc.servo.q0)
        run = run_texture_slide(sc, plan, texture=None, hardware=True, real_time_rate=1.0)
    assert run.phase == "DONE", run.stop_reason
    assert not any(name.startswith("sim_") for name in run.logs)
    t, q = run.logs["arm_position_measured"]
    np.testing.assert_allclose(q[-1], plan.q[-1], atol=2 * 2 * np.pi / 4096)
    x, fs = run.streams.segment("accel")
    assert fs == pytest.approx(100.0, rel=0.02) and len(x) > 20
    assert run.sim_time_s / run.wall_time_s < 1.2           # paced to the wall clock
