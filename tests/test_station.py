"""The simulated station as a whole: contract ports, sensors at rest, servos, pressing a slope."""

from __future__ import annotations

import math
import sys
import types

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from palpate.diagrams.scenario import Scenario, scenario_from_yaml
from palpate.diagrams.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
from palpate.diagrams.station import make_station, mesh_resolution, station_surface
from palpate.models.surfaces import get_surface
from palpate.errors import PalpateError
from palpate.models.tactile_module import P_EF
from palpate.systems.arm_ik import fk_X_WS, solve_probe_ik
from palpate.systems.sensors import earth_field_W

G = 9.80665


def _ports(diagram):
    ins = [diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())]
    outs = [diagram.get_output_port(i).get_name() for i in range(diagram.num_output_ports())]
    return ins, outs


def _start(scenario, q=None):
    d = make_station(scenario)
    ctx = d.CreateDefaultContext()
    u = d.GetInputPort("arm_position_command")
    u.FixValue(ctx, np.asarray(scenario.servo.q0 if q is None else q, dtype=float))
    sim = Simulator(d, ctx)
    sim.Initialize()
    return d, ctx, u, sim


def _out(d, ctx, name):
    return d.GetOutputPort(name).Eval(ctx)


@pytest.fixture(scope="module")
def quiet_scenario():
    """Default scenario with the sensors' seeded biases off (noise stays), for tight checks."""
    s = Scenario()
    s.accelerometer.bias_std = 0.0
    s.gyroscope.bias_std = 0.0
    return s


def test_contract_ports():
    d = make_station(Scenario())
    ins, outs = _ports(d)
    assert ins == list(CONTRACT_INPUTS) == ["arm_position_command"]
    for name in CONTRACT_OUTPUTS:
        assert name in outs
    assert set(outs) - set(CONTRACT_OUTPUTS) == {n for n in outs if n.startswith("sim_")}
    for name in ("sim_contact_results", "sim_X_WS_true", "sim_pad_force_N", "sim_q_true"):
        assert name in outs
    sizes = {n: d.GetOutputPort(n).size() for n in CONTRACT_OUTPUTS}
    assert sizes == {"arm_position_measured": 4, "imu_accel_S": 3, "imu_gyro_S": 3,
                     "imu_mag_S": 3, "pressure_kPa": 1}
    assert d.GetInputPort("arm_position_command").size() == 4


def test_mesh_resolution_follows_curvature():
    # A plane needs no cells beyond the minimum; a cylinder none along its axis (y).
    assert mesh_resolution(get_surface("tilted_plane"), max_cells=30, facet_deg=0.5) == (2, 2)
    nx, ny = mesh_resolution(get_surface("cylinder"), max_cells=200, facet_deg=0.5)
    assert ny == 2 and nx > 10
    # Sphere cap of radius R over a side L: about L / (2 theta R) cells.
    cap = get_surface("sphere_cap", radius=0.12)
    nx, _ = mesh_resolution(cap, max_cells=1000, facet_deg=0.5)
    expected = cap.size[0] / (2 * math.radians(0.5) * 0.12)
    assert expected * 0.9 < nx < expected * 1.6  # curvature grows off the crest
    assert mesh_resolution(cap, max_cells=30, facet_deg=0.5) == (30, 30)


def test_sensor_stage_replaces_raw_sensor_ports():
    from pydrake.systems.primitives import Adder, ConstantVectorSource

    def stage(builder, ports):
        assert {"imu_accel_S", "pressure_kPa", "sim_X_WF_true"} <= set(ports)
        add = builder.AddSystem(Adder(2, 1))
        one = builder.AddSystem(ConstantVectorSource([1.0]))
        builder.Connect(ports["pressure_kPa"], add.get_input_port(0))
        builder.Connect(one.get_output_port(), add.get_input_port(1))
        return {"pressure_kPa": add.get_output_port()}

    s = Scenario()
    plain, staged = make_station(s), make_station(s, sensor_stage=stage)
    assert _ports(staged) == _ports(plain)
    values = []
    for d in (plain, staged):
        ctx = d.CreateDefaultContext()
        d.GetInputPort("arm_position_command").FixValue(ctx, s.servo.q0)
        Simulator(d, ctx).AdvanceTo(0.05)
        values.append(_out(d, ctx, "pressure_kPa")[0])
    assert values[1] == pytest.approx(values[0] + 1.0)
    with pytest.raises(ValueError, match="may only replace"):
        make_station(s, sensor_stage=lambda b, p: {"sim_q_true": p["sim_q_true"]})


def test_hardware_station_is_delegated(monkeypatch):
    fake = types.ModuleType("palpate.diagrams.hardware_station")
    fake.make_hardware_station = lambda scenario: ("hardware", scenario.hardware.arm_port)
    monkeypatch.setitem(sys.modules, "palpate.diagrams.hardware_station", fake)
    assert make_station(Scenario(), hardware=True) == ("hardware", "/dev/ttyUSB0")


def test_missing_hardware_station_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "palpate.diagrams.hardware_station", None)
    with pytest.raises(PalpateError, match="hardware station is not available"):
        make_station(Scenario(), hardware=True)


@pytest.mark.parametrize("pitch", [math.pi / 2, 0.6])
def test_at_rest_the_imu_reads_gravity_and_the_field(quiet_scenario, pitch):
    s = quiet_scenario
    q = np.array(s.servo.q0)
    q[3] += pitch - (q[1] + q[2] + q[3])  # end-effector pitch q2 + q3 + q4
    d, ctx, _, sim = _start(s, q)
    sim.AdvanceTo(1.0)
    R_WS = _out(d, ctx, "sim_X_WS_true").rotation().matrix()
    # The pad hangs on its compliant joints: its pose is the kinematic one within a degree.
    R_fk = fk_X_WS(q)[:3, :3]
    assert math.degrees(math.acos(np.clip(R_WS[:, 2] @ R_fk[:, 2], -1, 1))) < 1.0
    accel = np.mean([_out(d, ctx, "imu_accel_S")] + [
        (sim.AdvanceTo(ctx.get_time() + 0.01), _out(d, ctx, "imu_accel_S"))[1]
        for _ in range(20)], axis=0)
    g_S = R_WS.T @ np.array([0.0, 0.0, G])  # specific force at rest: +g up, in S
    sd = s.accelerometer.noise_density * math.sqrt(s.accelerometer.rate_hz / 2)
    np.testing.assert_allclose(accel, g_S, atol=5 * sd / math.sqrt(21) + 0.02)
    if pitch == math.pi / 2:
        assert accel[2] == pytest.approx(G, abs=0.03)  # pad face down: +g along z_S
    gyro = _out(d, ctx, "imu_gyro_S")
    assert np.all(np.abs(gyro) < 5 * s.gyroscope.noise_density * math.sqrt(50) + 0.002)
    mg = s.magnetometer
    B_S = R_WS.T @ earth_field_W(mg.field_uT, mg.inclination_deg, mg.north_heading_deg)
    sd_mag = mg.noise_density * math.sqrt(mg.rate_hz / 2)
    np.testing.assert_allclose(_out(d, ctx, "imu_mag_S"), B_S + mg.hard_iron_uT,
                               atol=5 * sd_mag + mg.lsb)
    p = _out(d, ctx, "pressure_kPa")[0]
    assert p == pytest.approx(s.barometer.baseline_kPa, abs=5 * s.barometer.noise_kPa + 0.07)
    assert _out(d, ctx, "sim_pad_compression_N")[0] == 0.0


def test_servos_reach_and_hold_commanded_angles():
    s = Scenario()
    goal = solve_probe_ik(np.array([0.16, 0.03, 0.075]), p_ET=P_EF)
    d, ctx, _, sim = _start(s, goal)
    sim.AdvanceTo(1.5)  # the profile takes under 0.5 s for this move
    tick = 2 * math.pi / 4096
    measured = _out(d, ctx, "arm_position_measured").copy()
    # Within a tick of the true position, the true position within the PD's gravity sag.
    np.testing.assert_allclose(measured, _out(d, ctx, "sim_q_true"), atol=tick / 2 + 1e-9)
    # Static equilibrium of the implicit PD: kp (q_d - q) + tau_g(q) = 0 (no integral term,
    # like the XM430 with Position I Gain 0): the sag is the gravity torque over kp.
    plant = d.GetSubsystemByName("plant")
    pc = plant.GetMyContextFromRoot(ctx)
    tau_g = plant.CalcGravityGeneralizedForces(pc)[:4]
    sag = tau_g / s.servo.kp_Nm_per_rad
    assert np.max(np.abs(sag)) > 2 * tick  # gravity matters at kp 100 ...
    np.testing.assert_allclose(measured, goal + sag, atol=tick / 2 + 2e-4)  # ... and is all
    np.testing.assert_allclose(measured / tick, np.round(measured / tick), atol=1e-6)
    held = []
    for _ in range(10):
        sim.AdvanceTo(ctx.get_time() + 0.05)
        held.append(_out(d, ctx, "arm_position_measured").copy())
    assert np.max(np.abs(np.array(held) - measured)) <= tick + 1e-9


def _press(d, ctx, u, sim, surf, x, y, force_N=1.5):
    """Move above (x, y), descend in 0.5 mm steps until the pad is pressed with force_N."""
    z = float(surf.height(x, y))
    above = solve_probe_ik(np.array([x, y, z + 0.01]), p_ET=P_EF)
    u.FixValue(ctx, above)
    sim.AdvanceTo(ctx.get_time() + 0.6)
    for dz in np.arange(0.01, -0.006, -0.0005):
        u.FixValue(ctx, solve_probe_ik(np.array([x, y, z + dz]), p_ET=P_EF))
        sim.AdvanceTo(ctx.get_time() + 0.05)
        if _out(d, ctx, "sim_pad_compression_N")[0] >= force_N:
            break
    sim.AdvanceTo(ctx.get_time() + 0.4)
    return above


@pytest.mark.slow
@pytest.mark.parametrize("slope_deg", [10.0, 20.0])
def test_pad_pressed_on_a_slope_reads_the_slope(slope_deg):
    s = scenario_from_yaml(f"surface: {{name: tilted_plane, params: {{slope_deg: {slope_deg}}}}}")
    surf = station_surface(s)
    d, ctx, u, sim = _start(s)
    for x, y in [(0.135, -0.015), (0.15, 0.0), (0.165, 0.015)]:
        above = _press(d, ctx, u, sim, surf, x, y)
        force = _out(d, ctx, "sim_pad_compression_N")[0]
        assert 1.0 < force < 3.0
        z_S = _out(d, ctx, "sim_X_WS_true").rotation().matrix()[:, 2]
        n = surf.normal(x, y)
        error = math.degrees(math.acos(np.clip(z_S @ n, -1.0, 1.0)))
        # Measured 0.05-0.2 deg; a 2 N press on a compliant tilt joint aligns the pad.
        assert error < 0.5, (x, y, error)
        # The contact is where the face touches: the face centre is on the plane (within the
        # pad's hydroelastic penetration, well under a millimetre at 2 N).
        p_WF = _out(d, ctx, "sim_X_WF_true").translation()
        assert abs((p_WF - surf.point(p_WF[0], p_WF[1])) @ n) < 1e-3
        u.FixValue(ctx, above)
        sim.AdvanceTo(ctx.get_time() + 0.3)
        assert _out(d, ctx, "sim_pad_compression_N")[0] == 0.0


@pytest.mark.slow
def test_barometer_rises_with_contact_force():
    s = scenario_from_yaml("surface: {name: flat}")
    surf = station_surface(s)
    d, ctx, u, sim = _start(s)
    x, y = 0.15, 0.0
    z = float(surf.height(x, y))
    u.FixValue(ctx, solve_probe_ik(np.array([x, y, z + 0.01]), p_ET=P_EF))
    sim.AdvanceTo(1.0)
    forces, pressures = [], []
    for dz in (0.002, 0.0005, 0.0, -0.0005, -0.001):
        u.FixValue(ctx, solve_probe_ik(np.array([x, y, z + dz]), p_ET=P_EF))
        sim.AdvanceTo(ctx.get_time() + 0.4)
        samples = []
        for _ in range(10):
            sim.AdvanceTo(ctx.get_time() + 0.02)
            samples.append((_out(d, ctx, "sim_pad_compression_N")[0],
                            _out(d, ctx, "pressure_kPa")[0]))
        f, p = np.mean(samples, axis=0)
        forces.append(f)
        pressures.append(p)
    assert forces[0] == 0.0
    assert np.all(np.diff(forces) > 0.1) and forces[-1] < 5.0
    assert np.all(np.diff(pressures) > 0)
    # p = baseline + 2.5 kPa/N F, within the noise of a 10-sample mean, a count and drift.
    expected = s.barometer.baseline_kPa + s.barometer.kPa_per_N * np.array(forces)
    np.testing.assert_allclose(pressures, expected, atol=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["named", "file"])
def test_scanned_mesh_lies_on_the_table_and_is_touched(repo_root, how):
    if how == "named":
        s = scenario_from_yaml("surface: {name: ycb_soup_can}")
    else:  # a user mesh: the soup can laid on its side at (0.13, 0) by rotation and centre
        path = repo_root / "data" / "ycb" / "005_tomato_soup_can.obj"
        s = scenario_from_yaml(f"surface: {{mesh: '{path}', mesh_rpy_deg: [90, 0, 0], "
                               "centre: [0.13, 0.0]}")
    surf = station_surface(s)
    assert surf.bounds[2] == pytest.approx(0.0, abs=1e-9)  # lowest point on the table top
    d, ctx, u, sim = _start(s)
    x0, y0, x1, y1 = surf.region
    x, y = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    _press(d, ctx, u, sim, surf, x, y)
    assert _out(d, ctx, "sim_pad_compression_N")[0] > 1.0
    # The pad touches the scanned top surface where the ray-cast truth says it is.
    p_WC = _out(d, ctx, "sim_contact_point_W")
    assert abs(p_WC[2] - float(surf.height(p_WC[0], p_WC[1]))) < 1.5e-3
    z_S = _out(d, ctx, "sim_X_WS_true").rotation().matrix()[:, 2]
    n = surf.pad_normal(p_WC[0], p_WC[1])
    assert math.degrees(math.acos(np.clip(z_S @ n, -1.0, 1.0))) < 3.0


def test_meshcat_draws_the_station_and_the_surface():
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    s = scenario_from_yaml("visualization: {show_collision: true}")
    d = make_station(s, meshcat=meshcat)
    ctx = d.CreateDefaultContext()
    d.GetInputPort("arm_position_command").FixValue(ctx, s.servo.q0)
    sim = Simulator(d, ctx)
    meshcat.StartRecording()
    sim.AdvanceTo(0.1)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    # The surface mesh (registered from memory, no file) is drawn, and the collision layer.
    assert meshcat.HasPath("/drake/visualizer/surface_visual")
    assert meshcat.HasPath("/drake/collision")
    html = meshcat.StaticHtml()  # the self-contained replay holds the meshes
    assert len(html) > 100_000 and "surface" in html and "pad" in html
