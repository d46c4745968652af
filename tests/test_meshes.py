"""Any object the arm can reach (issue 11): meshes in base-frame metres, placement, honest
misses, collisions as safety events, and incomplete surveys that still report.

Fast tests check the pieces (procedural meshes, STL/PLY reading, placement notes, the start
pose, the motion monitor, outputs of empty surveys); the slow ones run 3x3 surveys on concave
and awkward meshes against the issue's targets: every probe recorded, contact height within
2 mm of the true surface, normal error median <= 1.5 deg and max <= 4 deg where the relief
has no feature smaller than the 24 mm pad.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.models.surfaces import MeshSurface, read_mesh, shapes, write_mesh
from palpate.systems.motion_monitor import MonitorConfig, MotionMonitor


def _edges_paired(T) -> bool:
    """Every directed edge appears once and its reverse once: closed and consistently wound."""
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    fwd = {tuple(x) for x in e}
    return len(fwd) == len(e) and all((b, a) in fwd for a, b in fwd)


def _volume(V, T) -> float:
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ---- procedural objects and files ------------------------------------------------------------
@pytest.mark.parametrize("name", ["bowl", "saddle", "can", "slot"])
def test_heightfield_solids_are_closed_and_outward(name):
    V, T = shapes.SHAPES[name]()
    assert _edges_paired(T)
    assert _volume(V, T) > 0
    assert V[:, 2].min() == pytest.approx(0.0, abs=1e-12)   # resting on the table


def test_bowl_top_is_its_formula_and_concave():
    V, T = shapes.bowl()
    x = np.linspace(0.12, 0.18, 7)
    surface = _surface_from_arrays(V, T)
    np.testing.assert_allclose(surface.height(x, 0.0 * x), shapes.bowl_height(x, 0.0 * x),
                               atol=2e-5)  # chord sag of 2 mm cells on a 1/R = 8 m^-1 bowl
    assert shapes.bowl_height(0.15, 0.0) < shapes.bowl_height(0.19, 0.0)


def _surface_from_arrays(V, T):
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp(prefix="palpate_mesh_"))
    path = write_mesh(folder / "object.obj", V, T)
    return MeshSurface.from_file(path, window=(0.13, -0.02, 0.17, 0.02), check_window=False)


def test_open_sheet_and_overhang_ray_cast_their_top():
    V, T = shapes.open_sheet()
    s = _surface_from_arrays(V, T)
    assert s.height(0.15, 0.0) == pytest.approx(0.034, abs=1e-6)       # crest, no sides
    V, T = shapes.mushroom()
    s = _surface_from_arrays(V, T)
    # Under the overhang (outside the stem) the top is still the cap's dome.
    assert s.height(0.185, 0.0) == pytest.approx(0.036 + 0.006 * (1 - 0.035**2 / (2 * 0.045**2)),
                                                 abs=1e-4)


@pytest.mark.parametrize("suffix", [".stl", ".ply"])
def test_stl_and_ply_read_as_the_obj(tmp_path, suffix):
    V, T = shapes.saddle(cell=0.01)
    obj = read_mesh(write_mesh(tmp_path / "s.obj", V, T))
    other = read_mesh(write_mesh(tmp_path / f"s{suffix}", V, T))
    a = MeshSurface.from_file(tmp_path / "s.obj", window=(0.13, -0.02, 0.17, 0.02))
    b = MeshSurface.from_file(tmp_path / f"s{suffix}", window=(0.13, -0.02, 0.17, 0.02))
    X, Y = np.meshgrid(np.linspace(0.12, 0.18, 9), np.linspace(-0.03, 0.03, 9))
    np.testing.assert_allclose(a.height(X, Y), b.height(X, Y), atol=1e-6)   # STL is float32
    assert len(obj[1]) == len(other[1])


def test_unreadable_stl_is_an_input_error(tmp_path):
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"solid nothing\nfacet normal 0 0 1\n outer loop\n vertex 1 2\n")
    with pytest.raises(InputError, match="bad.stl"):
        read_mesh(bad)
    with pytest.raises(InputError, match=r"\.obj, \.stl or \.ply"):
        read_mesh(tmp_path / "x.step")


# ---- placement ------------------------------------------------------------------------------
def _scenario(mesh_path, region=(0.135, -0.015, 0.165, 0.015), **surface):
    from palpate.diagrams.scenario import load_scenario

    sc = load_scenario(None)
    sc.surface.mesh = str(mesh_path)
    for k, v in surface.items():
        setattr(sc.surface, k, v)
    sc.survey.lines, sc.survey.points = 3, 3
    sc.survey.region = list(region)
    return sc


def test_a_mesh_in_base_frame_metres_stays_where_it_is(tmp_path):
    from palpate.diagrams.station import station_surface

    V, T = shapes.bowl(centre=(0.16, 0.01))
    path = write_mesh(tmp_path / "bowl.obj", V, T)
    s = station_surface(_scenario(path))
    np.testing.assert_allclose(s.bounds, (*V.min(axis=0), *V.max(axis=0)), atol=1e-12)
    # Explicit placement: origin moved, rotated, scaled exactly as asked.
    s = station_surface(_scenario(path, mesh_xyz=[0.01, -0.02, 0.005], mesh_rpy_deg=[0, 0, 90]))
    lo, hi = np.array(s.bounds[:3]), np.array(s.bounds[3:])
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    P = V @ R.T + [0.01, -0.02, 0.005]
    np.testing.assert_allclose(lo, P.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi, P.max(axis=0), atol=1e-12)
    # The opt-in convenience: surface.centre lays it on the table centred there.
    s = station_surface(_scenario(path, centre=[0.14, 0.0]))
    assert (s.bounds[0] + s.bounds[3]) / 2 == pytest.approx(0.14)
    assert s.bounds[2] == pytest.approx(0.0)


def test_placement_notes_hint_millimetres_and_name_the_probes_off_the_object(tmp_path):
    from palpate.diagrams.survey import make_plan
    from palpate.app.preflight import mesh_placement

    V, T = shapes.bowl()
    mm = write_mesh(tmp_path / "bowl_mm.ply", V * 1000.0, T)
    sc = _scenario(mm)
    # A mesh far over a metre across (millimetres read as metres) is refused with the fix named,
    # before the ray caster or the window search (issue 12: it once asked for tens of GiB).
    with pytest.raises(InputError, match="millimetres.*--mesh-scale"):
        mesh_placement(sc, make_plan(sc))
    sc.surface.mesh_scale = 0.001
    notes = mesh_placement(sc, make_plan(sc))
    assert len(notes) == 1 and "x 0.1000..0.2000" in notes[0]
    # A region hanging over the bowl's edge: exactly the probes past x = 0.2 m are named.
    sc.survey.region = [0.17, -0.01, 0.23, 0.01]
    (warning,) = [n for n in mesh_placement(sc, make_plan(sc)) if "fall off" in n]
    assert "3 of 9" in warning and "index 2" in warning and "index 1" not in warning
    sc.surface.mesh_xyz = [0.0, 0.0, -0.004]
    assert any("4.0 mm below the table top" in n for n in mesh_placement(sc, make_plan(sc)))


def test_start_pose_inside_a_tall_object_moves_to_the_travel_height(tmp_path):
    from palpate.diagrams.survey import make_plan
    from palpate.models.tactile_module import P_EF
    from palpate.app.preflight import start_pose
    from palpate.systems.arm_ik import fk_X_WE

    V, T = shapes.can(centre=(0.14, 0.0), height=0.08)       # the default pad is at 0.069 m
    sc = _scenario(write_mesh(tmp_path / "can.stl", V, T), region=(0.13, -0.01, 0.15, 0.01))
    sc.survey.safe_height_m = 0.095
    plan = make_plan(sc)
    q, note = start_pose(sc, plan)
    assert note and "servo.q0" in note and "travel height" in note
    X = fk_X_WE(q)
    p_F = X[:3, 3] + X[:3, :3] @ np.asarray(P_EF)
    np.testing.assert_allclose(p_F, [plan[0].x, plan[0].y, 0.095], atol=1e-6)
    sc.surface.mesh_xyz = [0.3, 0.0, 0.0]                       # moved away: start pose fine
    q, note = start_pose(sc, plan)
    assert note is None and np.allclose(q, sc.servo.q0)


# ---- collision as a safety event --------------------------------------------------------------
def _run_monitor(samples, config=MonitorConfig()):
    m = MotionMonitor(config)
    s, events = m.initial_state(), []
    for t, phase, q_cmd, q_meas, z_cmd, z_meas, kPa in samples:
        s, e = m.check(s, t=t, phase=phase, q_cmd=q_cmd, q_meas=q_meas, z_cmd=z_cmd,
                       z_meas=z_meas, excess_kPa=kPa)
        if e is not None:
            events.append(e)
    return events


def test_motion_monitor_blocked_descent_after_the_stall_time_only():
    q = [0.0, 0.1, 0.2, 0.3]
    dt = 0.01
    # The face held at z = 0.031 m while the command descends at 10 mm/s from 0.040 m.
    samples = [(k * dt, "DESCEND", q, q, 0.040 - 0.01 * k * dt, 0.031 if k * dt > 0.9 else
                0.040 - 0.01 * k * dt + 0.001, 0.0) for k in range(400)]
    events = _run_monitor(samples)
    assert events and events[0].kind == "blocked"
    # The command is 6 mm below the held face when 0.040 - 0.01 t = 0.031 - 0.006 (t = 1.5 s);
    # the event follows stall_s = 0.2 s later (two samples of slack for the strict compares).
    t_lag = (0.040 - 0.031 + 0.006) / 0.01
    assert t_lag + 0.2 <= events[0].t <= t_lag + 0.2 + 0.021
    assert "blocked" in events[0].describe() and "z = 0.0310 m" in events[0].describe()
    # The same with the barometer reading a contact: the pad is on something, no event.
    assert not _run_monitor([(t, p, a, b, zc, zm, 1.0) for t, p, a, b, zc, zm, _ in samples])


def test_motion_monitor_ignores_the_lags_of_a_normal_survey_and_sees_a_transit_collision():
    # The largest lags measured on simulated surveys: 2.2 mm descending, 0.18 rad in transit.
    normal = [(k * 0.01, "DESCEND", [0, 0, 0, 0], [0, 0.02, 0, 0], 0.03, 0.0322, 0.0)
              for k in range(300)]
    normal += [(3 + k * 0.01, "MOVE", [0, 0.5, 0, 0], [0, 0.32, 0, 0], 0.07, 0.08, 0.0)
               for k in range(300)]
    assert not _run_monitor(normal)
    hit = [(k * 0.01, "MOVE", [0.4, 0.5, 0, 0], [0, 0.5, 0, 0], 0.07, 0.07, 0.0)
           for k in range(50)]
    (event,) = _run_monitor(hit)[:1]
    assert event.kind == "tracking" and event.joint == 0 and "joint1" in event.describe()
    with pytest.raises(InputError, match="stall_m"):
        MonitorConfig(stall_m=0.0)


def test_controller_records_a_blocked_probe_as_a_miss_and_goes_on():
    """The hook in the probe controller: a descent stalled without pressure ends that probe
    (a 'blocked' miss naming the heights) and the survey goes on to the next."""
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.systems.probe_controller import (ControllerConfig, ProbeController,
                                                  ProbeInputs, ProbeState)
    from palpate.systems.survey_plan import plan_lines

    plan = plan_lines((0.14, -0.01, 0.16, 0.01), 2, 2)
    kin = ArmProbeKinematics()
    ctrl = ProbeController(plan, kin, ControllerConfig(safe_z_m=0.07, calibrate_s=0.0))
    tg = plan[0]
    q = kin.solve(np.array([tg.x, tg.y, 0.05]), np.zeros(4))
    s = ProbeState(phase="DESCEND", phase_t0=0.0, q_cmd=q)
    s.probe.target, s.probe.descent_floor_z = 0, 0.003
    s.motion.seg_from, s.motion.seg_t0 = np.array([tg.x, tg.y, 0.05]), 0.0
    s.R_WN = np.eye(3)
    R_WE, p_WE = kin.forward(q)            # the arm stays where it is: blocked at 0.05 m
    t = 0.0
    for k in range(200):
        t = 0.01 * (k + 1)
        s = ctrl.step(s, ProbeInputs(t=t, q=q, R_WE=R_WE, p_WE=p_WE, R_NS=np.eye(3),
                                     gyro_S=np.array([1e-3 * k, 0, 0]),
                                     accel_S=np.array([0, 0, 9.81 + 1e-4 * k]),
                                     in_contact=False, excess_kPa=0.0))
        if s.misses:
            break
    (miss,) = s.misses
    assert miss.kind == "blocked" and (miss.line, miss.index) == (tg.line, tg.index)
    assert "the pad stopped at z = 0.0500 m" in miss.reason
    # Blocked once the command is 6 mm below the held face, plus the 0.2 s it must last.
    assert t == pytest.approx(0.006 / ctrl.cfg.descent_speed_m_s + 0.2, abs=0.02)
    assert s.phase == "RETRACT"


# ---- incomplete surveys still report --------------------------------------------------------
def _fake_result(contacts, misses, phase="DONE", stop_reason="", n_plan=9, stop_t=0.0):
    from palpate.diagrams.survey import SurveyResult
    from palpate.systems.collision_log import Collision
    from palpate.systems.probe_controller import ProbeState
    from palpate.systems.survey_plan import plan_lines

    n = 200
    t = np.arange(n) * 0.01
    rows = lambda k: np.zeros((n, k))                      # noqa: E731
    q = np.tile([0.0, -0.07, -0.04, 1.68], (n, 1))
    X = np.zeros((n, 12))
    X[:, 3:] = np.eye(3).ravel()
    logs = {"arm_position_measured": (t, q), "arm_position_command": (t, q), "X_WE": (t, X),
            "phase": (t, rows(1)), "imu_accel_S": (t, rows(3) + [0, 0, 9.81]),
            "imu_gyro_S": (t, rows(3)), "imu_mag_S": (t, rows(3)),
            "pressure_kPa": (t, rows(1) + 101.3), "pressure_excess_kPa": (t, rows(1)),
            "in_contact": (t, rows(1)), "q_NS": (t, np.tile([1.0, 0, 0, 0], (n, 1)))}
    status = ProbeState(phase=phase, phase_t0=stop_t)
    status.stop_reason, status.contacts, status.misses = stop_reason, tuple(contacts), \
        tuple(misses)
    return SurveyResult(contacts=tuple(contacts), misses=tuple(misses), status=status,
                        estimate=None, logs=logs, sim_time_s=2.0, wall_time_s=1.0,
                        plan=plan_lines((0.13, -0.02, 0.17, 0.02), 3, 3)[:n_plan],
                        collisions=(Collision(stop_t - 0.5, "arm::link5_collision",
                                              "surface"),))


# A user sees a RuntimeWarning as a defect: a class with no known normal error is None, quietly.
@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("case", ["zero_contacts", "one_line", "safety_stop_first_probe"])
def test_incomplete_surveys_write_every_output_that_can_be(tmp_path, case):
    import json

    from palpate.diagrams.scenario import load_scenario
    from palpate.app.survey import write_outputs
    from palpate.systems.contact import Contact
    from palpate.systems.probe_controller import Miss

    sc = load_scenario(None)
    sc.survey.lines, sc.survey.points = 3, 3
    sc.survey.region = [0.13, -0.02, 0.17, 0.02]
    miss = lambda l, i: Miss(l, i, "no contact down to z = 0.0030 m", 1.0, "no_contact")  # noqa
    if case == "zero_contacts":
        result = _fake_result([], [miss(l, i) for l in range(3) for i in range(3)])
    elif case == "one_line":
        contacts = [Contact(1, i, np.array([0.13 + 0.02 * i, 0.0, 0.04]),
                            np.array([0.0, 0.0, 1.0]), 1.0 + i) for i in range(3)]
        result = _fake_result(contacts, [miss(l, i) for l in (0, 2) for i in range(3)])
    else:
        result = _fake_result([], [], phase="STOPPED", stop_t=1.5,
                              stop_reason="probe (line 0, index 0): collision: joint2 lags")
    out = tmp_path / "out"
    metrics = write_outputs(result, sc, out, method="gp")
    for name in ("contacts.csv", "streams/arm.csv", "streams/imu.csv", "streams/README.md",
                 "report/metrics.json"):
        assert (out / name).is_file(), name
    # Strict JSON: a figure that cannot be computed is null, never NaN (which many readers refuse).
    saved = json.loads((out / "report" / "metrics.json").read_text(),
                       parse_constant=lambda c: pytest.fail(f"metrics.json holds {c}"))
    assert saved["complete"] is False
    assert "surface.obj" in saved["not_written"] and not (out / "surface.obj").exists()
    for fig, why in saved["not_written"].items():
        assert why and (fig.endswith((".obj", ".json")) or not (out / "report" / fig).exists())
    if case == "one_line":
        assert (out / "report" / "fig5_8_markers.png").is_file()
        assert (out / "report" / "fig5_3_barometer.png").is_file()
        assert len((out / "contacts.csv").read_text().splitlines()) == 4
    if case == "safety_stop_first_probe":
        assert saved["stop_geometry_pairs"] == ["arm::link5_collision / surface"]
    assert metrics["probes"]["planned"] == 9


# ---- whole surveys on awkward meshes -----------------------------------------------------------
def _survey(tmp_path, V, T, region, *, suffix=".obj", scale=1.0, safe=None, name="object"):
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.survey import make_plan
    from palpate.app.preflight import check_clearance, start_pose
    from palpate.app.survey import simulate_survey

    path = write_mesh(tmp_path / f"{name}{suffix}", V, T)
    sc = load_scenario(None)
    sc.surface.mesh = str(path)
    sc.surface.mesh_scale = scale
    sc.survey.lines, sc.survey.points = 3, 3
    sc.survey.region = list(region)
    if safe is not None:
        sc.survey.safe_height_m = safe
    check_clearance(sc, where="test")
    q0, _ = start_pose(sc, make_plan(sc))
    sc.servo.q0 = [float(v) for v in q0]
    result, metrics = simulate_survey(scenario=sc, out=tmp_path / "out", method="gp")
    return sc, result, metrics


def mesh_normal_errors_deg(sc, result) -> np.ndarray:
    """Angle between each recorded normal and the object's normal where the pad really touched
    (the simulation's contact-patch centroid), the mesh's facets smoothed by a plane fit over
    6 mm (``Surface.pad_normal``): a 2 mm facet of a curved mesh is itself up to curvature x
    cell / 2 off the surface it samples (0.9 deg on the open sheet's crest)."""
    from palpate.diagrams.station import station_surface
    from palpate.app.report import angle_between_deg
    from palpate.app.survey_metrics import truth_of_contacts

    surface = station_surface(sc)
    p_true, _, _ = truth_of_contacts(result, surface)
    n_true = np.asarray(surface.pad_normal(p_true[:, 0], p_true[:, 1]), float).reshape(-1, 3)
    return angle_between_deg(np.array([c.n_W for c in result.contacts]), n_true)


def _assert_targets(sc, result, metrics, *, height_tol=0.002, median=1.5, worst=4.0):
    from palpate.diagrams.station import station_surface

    assert metrics["probes"]["contacts"] == 9, metrics["probes"]["miss_list"]
    assert metrics["complete"]
    surface = station_surface(sc)
    p = np.array([c.p_W for c in result.contacts])
    dz = p[:, 2] - np.asarray(surface.height(p[:, 0], p[:, 1]), float)
    assert np.max(np.abs(dz)) <= height_tol, dz
    err = mesh_normal_errors_deg(sc, result)
    assert np.median(err) <= median and np.max(err) <= worst, err
    assert metrics["collisions"] == []          # nothing but the pad touched the object


SHAPE_CASES = {
    # name: (mesh, region, options)
    "bowl": (lambda: shapes.bowl(), (0.125, -0.025, 0.175, 0.025), {}),
    "saddle": (lambda: shapes.saddle(), (0.125, -0.025, 0.175, 0.025), {}),
    "overhang": (lambda: shapes.mushroom(), (0.125, -0.025, 0.175, 0.025), {}),
    "open": (lambda: shapes.open_sheet(), (0.125, -0.025, 0.175, 0.025), {}),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(SHAPE_CASES))
def test_survey_of_a_concave_or_awkward_mesh_meets_the_targets(tmp_path, case):
    build, region, options = SHAPE_CASES[case]
    V, T = build()
    sc, result, metrics = _survey(tmp_path, V, T, region, name=case, **options)
    _assert_targets(sc, result, metrics)


@pytest.mark.slow
def test_survey_of_a_bowl_in_millimetres_as_ply_meets_the_targets(tmp_path):
    V, T = shapes.bowl()
    sc, result, metrics = _survey(tmp_path, V * 1000.0, T, (0.125, -0.025, 0.175, 0.025),
                                  suffix=".ply", scale=0.001, name="bowl_mm")
    _assert_targets(sc, result, metrics)


@pytest.mark.slow
def test_survey_of_a_can_with_a_rim_and_a_tab_records_every_probe_on_top(tmp_path):
    """Rim (3 mm) and tab are smaller than the pad: the normal targets do not apply, but every
    probe is recorded on top of whatever the pad rests on (the highest point under it)."""
    V, T = shapes.can(centre=(0.14, 0.0))
    sc, result, metrics = _survey(tmp_path, V, T, (0.125, -0.02, 0.155, 0.02), safe=0.08,
                                  suffix=".stl", name="can")
    assert metrics["probes"]["contacts"] == 9, metrics["probes"]["miss_list"]
    from palpate.diagrams.station import station_surface

    surface = station_surface(sc)
    for c in result.contacts:
        x, y, z = c.p_W
        X, Y = np.meshgrid(np.linspace(x - 0.012, x + 0.012, 25),
                           np.linspace(y - 0.012, y + 0.012, 25))
        top = np.nanmax(surface.height(X, Y))
        lid = 0.057
        assert lid - 0.002 <= z <= top + 0.002, (c, top)


def test_a_slot_the_fingers_do_not_fit_is_refused_before_running_naming_the_finger(tmp_path,
                                                                                    capsys):
    """The pad fits in the slot, the gripper's fingers do not: the command line refuses the
    survey before any simulation step (issue 26), naming the finger and the probe, and writes
    nothing."""
    from palpate.cli import main

    V, T = shapes.slot()
    path = write_mesh(tmp_path / "slot.ply", V, T)
    out = tmp_path / "out"
    rc = main(["simulate", "--surface-mesh", str(path), "--mesh-xyz", "0,0,0", "--grid", "3x3",
               "--region", "0.13,-0.002,0.16,0.002", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "every one of the 9 probes is dropped by the plan check" in err, err
    assert "finger would come" in err and "probe (line 0, index 0)" in err
    assert "Traceback" not in err and not out.exists()
    # True, from the slot's and the gripper's dimensions: a finger's outer face (32 mm across
    # the closed fingers) over the probe at y = -0.002 lies beyond the 15.5 mm half width of
    # the slot, over the rim (55 mm), and the fingers end 24 mm above the pad face, so with the
    # pad on the slot's floor (15 mm) they would be below the rim: at most rim - (floor + 24).
    from palpate.models import arm
    from palpate.models.tactile_module import P_EF

    outer = arm.GRIPPER_HOLD_HALF_WIDTH + arm.FINGER_SIZE[1]
    assert -0.002 - outer < -0.0155 and 0.015 + P_EF[0] < 0.055
    depth = float(re.search(r"finger would come ([\d.]+) mm into", err).group(1))
    assert 0 < depth <= 1e3 * (0.055 - (0.015 + P_EF[0])) + 1.0


@pytest.mark.slow
def test_a_slot_the_fingers_do_not_fit_gives_blocked_misses_naming_the_finger(tmp_path):
    """Below the command line's pre-run check (as if the check had missed it): in the
    simulation every probe is a 'blocked' miss at the height where the fingers land on the rim
    (24 mm above the pad face), with the geometry pair from the contact results; the outputs are
    still written (issue 11, issue 23: a real collision is caught)."""
    import json

    from palpate.diagrams.survey import make_plan
    from palpate.app.preflight import check_clearance, start_pose
    from palpate.app.survey import simulate_survey

    V, T = shapes.slot()
    path = write_mesh(tmp_path / "slot.ply", V, T)
    sc = _scenario(path, region=(0.13, -0.002, 0.16, 0.002), mesh_xyz=[0.0, 0.0, 0.0])
    check_clearance(sc, where="test")
    q0, _ = start_pose(sc, make_plan(sc))
    sc.servo.q0 = [float(v) for v in q0]
    from palpate.io.replay import make_meshcat

    out = tmp_path / "out"
    simulate_survey(scenario=sc, out=out, method="gp", meshcat=make_meshcat(serve=False))
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    misses = metrics["probes"]["miss_list"]
    assert len(misses) == 9 and metrics["probes"]["contacts"] == 0
    for m in misses:
        assert m["kind"] == "blocked"
        z = float(m["reason"].split("z = ")[1].split(" m")[0])
        # The fingers end 24 mm above the pad face; pushed down by the servos, the blocked arm
        # pivots a little about the fingers' contact (measured 0.3-2.5 mm lower), never near
        # the slot's floor (0.015 m).
        assert 0.055 - 0.024 - 0.003 <= z <= 0.055 - 0.024 + 0.001
        assert any("finger" in pair and "surface" in pair for pair in m["geometry_pairs"])
    for name in ("contacts.csv", "streams/arm.csv", "replay.html"):
        assert (out / name).is_file(), name
    assert "fig5_9_estimation.png" in metrics["not_written"]


@pytest.mark.slow
def test_survey_of_the_ycb_potted_meat_can_standing_upright(tmp_path):
    """YCB 010 (8 cm tall, data/ycb/): the default start pose would put the pad inside it; the
    survey starts from the travel height and meets the targets on the plain half of its lid
    (the other half carries the pull ring's 1-3 mm ridges, smaller than the pad)."""
    from palpate.models.surfaces import ycb_dir

    V, T = read_mesh(ycb_dir() / "010_potted_meat_can.obj")
    # Base-frame placement: bottom on the table, footprint centred at (0.12, 0).
    lo, hi = V.min(axis=0), V.max(axis=0)
    V = V + [0.12 - (lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    # The lid between its rim (x < 0.075 m) and the pull ring's ridges (x > 0.127 m), the pad's
    # 12 mm half width kept off both.
    sc, result, metrics = _survey(tmp_path, V, T, (0.091, -0.010, 0.115, 0.010), safe=0.095,
                                  name="potted_meat_can")
    _assert_targets(sc, result, metrics)


# ---- the command line ----------------------------------------------------------------------------
def test_replay_meshcat_is_not_announced_without_the_flag(capfd):
    from palpate.io.replay import make_meshcat

    meshcat = make_meshcat(serve=False)
    assert meshcat.port() not in range(7000, 7100)       # not Drake's served range
    out, err = capfd.readouterr()
    assert "Meshcat listening" not in out + err and "INFO" not in out + err


@pytest.mark.parametrize("args, where", [
    (["--mesh-xyz", "0.1,0.2"], "--mesh-xyz"),
    (["--mesh-rpy", "a,b,c"], "--mesh-rpy"),
    (["--mesh-scale", "-1"], "--mesh-scale"),
])
def test_bad_placement_options_are_named(tmp_path, capsys, args, where):
    from palpate.cli import main

    V, T = shapes.bowl(cell=0.01)
    path = write_mesh(tmp_path / "bowl.stl", V, T)
    assert main(["simulate", "--surface-mesh", str(path), "--out", str(tmp_path / "o")]
                + args) == 2
    assert where in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_placement_without_a_mesh_is_refused(capsys, tmp_path):
    from palpate.cli import main

    assert main(["simulate", "--mesh-scale", "0.001", "--out", str(tmp_path / "o")]) == 2
    assert "--surface-mesh" in capsys.readouterr().err
