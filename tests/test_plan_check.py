"""The one plan check (issue 34): the whole arm against the object and the table on every move,
the dry run's verdict the run's own, probes that would touch moved or dropped with a sentence.
Frame W, metres. The simulated surveys over edges are bench/bench_edges.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.app import arm_clearance as ac
from palpate.models.tactile_module import PAD_SIZE, TILT_LIMIT


class Block:
    """A flat-topped block: height ``top`` over x0..x1, y0..y1, NaN (the table) elsewhere."""

    def __init__(self, x0, y0, x1, y1, top):
        self.box, self.top = (x0, y0, x1, y1), top

    def height(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        a, b, c, d = self.box
        return np.where((x >= a) & (x <= c) & (y >= b) & (y <= d), self.top, np.nan)


HALF_DIAGONAL = 0.5 * math.hypot(PAD_SIZE[0], PAD_SIZE[1])


class Groove:
    """A top at ``top`` with a groove ``depth`` deep and 8 mm wide along x at y = 0."""

    def __init__(self, top, depth):
        self.top, self.depth = top, depth

    def height(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return np.where(np.abs(y) < 0.004, self.top - self.depth, self.top)


def test_the_lowest_face_height_on_a_top_beside_a_wall_and_over_an_edge():
    block = Block(0.10, -0.05, 0.20, -0.01, 0.05)
    # The whole pad on the top: it stops on it.
    assert ac.lowest_face_height(block, 0.15, -0.03) == pytest.approx(0.05)
    # Beside the wall, the whole footprint off the block: down to the table.
    assert ac.lowest_face_height(block, 0.15, 0.01) == pytest.approx(0.0)
    # The centre 8 mm beyond the edge, 4 mm of the pad over the top: it may slip off the edge,
    # down to the table.
    assert ac.lowest_face_height(block, 0.15, -0.002) == pytest.approx(0.0)
    lo, hi = ac.touch_heights(block, 0.15, -0.002)
    assert (lo, hi) == (0.0, 0.05)
    # The centre 2 mm inside the edge: it rests on the top.
    assert ac.lowest_face_height(block, 0.15, -0.012) == pytest.approx(0.05)
    # Over a groove under its centre the pad tilts about the groove's rim by at most its tilt
    # limit: the face centre stops the half diagonal times its sine under the rim, above the
    # groove's floor when the groove is deeper than that.
    deep = Groove(0.07, 0.02)
    assert ac.lowest_face_height(deep, 0.15, 0.0) == pytest.approx(
        0.07 - HALF_DIAGONAL * math.sin(TILT_LIMIT), abs=1e-9)
    shallow = Groove(0.07, 0.002)
    assert ac.lowest_face_height(shallow, 0.15, 0.0) == pytest.approx(0.068)


def test_the_footprint_turns_with_the_arms_yaw():
    """Off the x axis the pad's square is turned by joint1's yaw: a block corner the square
    would cover unturned is missed turned, and the other way round."""
    x, y = 0.10, 0.088
    yaw = ac.pad_yaw(x, y)
    assert yaw == pytest.approx(math.atan2(y, x - 0.012))
    half = 0.5 * PAD_SIZE[0]
    # A block whose corner lies just inside the unturned square's corner.
    corner = Block(x + half - 0.001, y + half - 0.001, x + 0.1, y + 0.1, 0.03)
    # The turned square's corners lie on its diagonals, turned by about 45 deg: none reaches
    # the unturned corner.
    assert ac.touch_heights(corner, x, y)[1] == pytest.approx(0.0)


def test_arm_boxes_meet_the_table_but_the_base_does_not():
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import solve_probe_ik

    table = Block(1, 1, 0, 0, 0.0)      # no object anywhere
    q = solve_probe_ik((0.15, 0.0, 0.004), p_ET=P_EF)     # the face 4 mm over the table
    # The base stands on the table: never a hit. The mount is 10 mm above the face: clear of
    # 3 mm, within 20 mm.
    assert ac.arm_hits(table, q, table_z=0.0) == []
    hits = dict(ac.arm_hits(table, q, clearance=0.02, table_z=0.0))
    assert "module_mount" in hits and "link1" not in hits and "link2" not in hits
    # The mount reaches 14 mm down x_E from E (centre -13 mm, 54 mm long), E is P_EF above the
    # face: its depth within 20 mm is 20 mm less its height; the box surface is sampled every
    # 8 mm, its corners included, so the bottom face is exact.
    assert hits["module_mount"] == pytest.approx(0.02 - (0.004 + P_EF[0] - 0.014), abs=1e-6)


def test_a_probe_beside_a_wall_is_refused_by_the_mount_on_its_descent():
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import fk_p_WT, solve_probe_ik
    from palpate.systems.survey_plan import ProbeTarget

    block = Block(0.10, -0.10, 0.20, -0.01, 0.06)
    q0 = solve_probe_ik((0.15, 0.0, 0.09), p_ET=P_EF)
    p0 = fk_p_WT(q0, P_EF)
    # The pad's centre 10 mm beyond the edge: it tips, the mount comes down onto the block.
    hit, _, _ = ac.probe_hit(block, ProbeTarget(0, 0, 0.15, 0.0), p0, q0, 0.09)
    assert hit is not None and hit[1] == "module_mount"
    assert hit[0] in ("the descent of probe (line 0, index 0)",
                      "the press of probe (line 0, index 0)")
    # True, from the sizes: the pad (12 mm half side) reaches 2 mm over the edge 10 mm away, so
    # it lands on the edge and tips toward the gap; the mount, 10 mm half wide across (E's y is
    # W's y at this yaw), then comes within the 3 mm clearance of the block.
    from palpate.models.tactile_module import MOUNT_SIZE, PAD_SIZE

    assert 0.5 * PAD_SIZE[0] > 0.01 and 0.5 * MOUNT_SIZE[1] + ac.ARM_CLEARANCE_M > 0.01
    assert abs(ac.pad_yaw(0.15, 0.0)) < 1e-12
    # On the top, 20 mm inside the edge: clear.
    hit, above, qa = ac.probe_hit(block, ProbeTarget(0, 0, 0.15, -0.03), p0, q0, 0.09)
    assert hit is None and np.allclose(above, (0.15, -0.03, 0.09))
    assert np.allclose(fk_p_WT(qa, P_EF), above, atol=1e-6)


def _scenario_on_block(tmp_path, region, grid=(3, 3)):
    import trimesh

    from palpate.diagrams.scenario import Scenario
    from palpate.models.surfaces.mesh_files import write_mesh

    m = trimesh.creation.box(extents=(0.06, 0.08, 0.04))
    path = write_mesh(tmp_path / "block.stl", np.asarray(m.vertices), np.asarray(m.faces))
    s = Scenario()
    s.surface.mesh = str(path)
    s.surface.mesh_xyz = [0.15, -0.05, 0.02]        # x 0.12..0.18, y -0.09..-0.01, top 0.04
    s.survey.region = list(region)
    s.survey.lines, s.survey.points = grid
    s.survey.safe_height_m = 0.06
    return s


def test_the_verdict_drops_table_probes_moves_edge_probes_and_the_run_accepts_it(tmp_path):
    from palpate.app.arm_clearance import probe_hit  # noqa: F401 - the check's own function
    from palpate.app.preflight import prepare_simulation
    from palpate.diagrams.survey import build_survey, make_plan

    # Over the block's +y edge (y = -0.01): a line on the table, a line over the edge, one on
    # the top.
    s = _scenario_on_block(tmp_path, (0.13, -0.03, 0.17, 0.01))
    lines = []
    plan = prepare_simulation(s, region_given=True, log=lines.append)
    full = make_plan(s)
    kept = {(tg.line, tg.index) for tg in plan}
    table = [ln for ln in lines if "lands on the table" in ln]
    assert len(table) == 3 and all("dropped before motion" in ln for ln in table)
    assert all((2, i) not in kept for i in range(3))       # y = +0.01: the pad on the table
    # Every probe of the full plan is kept (perhaps moved, with its sentence) or dropped with
    # one naming it.
    for tg in full:
        name = f"probe (line {tg.line}, index {tg.index})"
        assert (tg.line, tg.index) in kept or any(name in ln and "dropped" in ln
                                                  for ln in lines)
    for tg in plan:
        original = next(o for o in full if (o.line, o.index) == (tg.line, tg.index))
        if (tg.x, tg.y) != (original.x, original.y):
            assert any(f"probe (line {tg.line}, index {tg.index})" in ln and " moved " in ln
                       for ln in lines)
    # The run builds the verdict's plan without a refusal (its own check_plan passes).
    sd = build_survey(s, log=False, plan=plan)
    assert len(sd.plan) == len(plan)


def test_the_dry_run_drops_what_the_run_refuses_at_the_edge_of_the_reach():
    """A region at the far corner of the reach where the controller's own check (an IK branch
    switch, the run's refusal before issue 34) refuses a probe: the dry run's verdict drops
    exactly that probe with the run's own sentence, and the run accepts the rest."""
    from palpate.app.preflight import check_survey_plan, prepare_simulation
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import (ArmProbeKinematics, build_survey, controller_config,
                                         make_plan, module_geometry)
    from palpate.errors import InputError
    from palpate.systems.probe_planning import ProbePlanner

    s = Scenario()
    s.surface.name, s.surface.centre, s.surface.size = "flat", [0.205, -0.08], [0.06, 0.07]
    s.surface.params = {"base": 0.01}
    s.survey.region = [0.19, -0.10, 0.22, -0.06]
    s.survey.lines = s.survey.points = 3
    s.survey.safe_height_m = 0.03
    plan = make_plan(s)
    refusals, _ = ProbePlanner(plan, ArmProbeKinematics(), controller_config(s),
                               module_geometry(s)).check_plan(s.servo.q0)
    assert len(refusals) == 1 and "joint3 would jump" in refusals[0]
    # True: the probe it names, (0.22, -0.10) at the travel height 0.03 m, is within 5 mm of
    # the edge of the face's reach there by forward kinematics (tests/reach_truth.py), where
    # the IK's branches meet; the far corner's other probes are farther inside.
    from tests.reach_truth import fk_reach

    assert "probe (line 0, index 2) at (0.2200, -0.1000) m" in refusals[0]
    edge = fk_reach(0.03, 0.03)[1]
    r = math.hypot(0.22 - 0.012, -0.10)
    assert 0.0 < edge - r < 0.005, (edge, r)
    assert all(edge - math.hypot(tg.x - 0.012, tg.y) > edge - r for tg in plan
               if (tg.line, tg.index) != (0, 2))
    with pytest.raises(InputError, match="joint3 would jump"):   # the run on the whole plan
        build_survey(s, log=False, plan=plan)
    verdict = check_survey_plan(s, plan)
    assert [why for _, why in verdict.dropped] == [
        f"plan check: dropped before motion: {refusals[0]}"]
    assert [(tg.line, tg.index) for tg, _ in verdict.dropped] == [(0, 2)]
    lines = []
    assert prepare_simulation(s, region_given=True, safe_given=True,
                              log=lines.append) == verdict.plan      # the dry run's own
    assert lines == list(verdict.notes)
    ran = build_survey(s, log=False, plan=verdict.plan)              # the run: no refusal
    assert ran.plan == verdict.plan


def test_the_default_survey_is_not_changed_by_the_check():
    from palpate.app.preflight import check_survey_plan
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import make_plan

    s = Scenario()
    plan = make_plan(s)
    v = check_survey_plan(s, plan)
    assert v.plan == tuple(plan) and v.dropped == () and v.notes == ()


def test_deploy_checks_with_the_scouts_top_standing_in_for_the_mesh():
    from palpate.app.deploy_setup import check_plan
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.survey import make_plan

    s = Scenario()
    s.survey.region = [0.13, -0.02, 0.17, 0.02]
    s.survey.lines = s.survey.points = 3
    plan = make_plan(s)
    said = []
    # Before scouting only the table is known: nothing to move.
    assert check_plan(s, plan, log=said.append) == tuple(plan) and said == []
    # The scout found a top at 40 mm over the region: the probes on its edges straddle it (the
    # object is known to cover the region only), so some are moved inward, each said.
    s.survey.safe_height_m = 0.06
    kept = check_plan(s, plan, top_z=0.04, log=said.append)
    assert len(kept) + sum("dropped" in n for n in said) == len(plan)
    assert all(n.startswith("deploy: plan check: probe (line ") for n in said)


def test_a_refusal_names_only_the_options_given(tmp_path, capsys):
    """--place alone over the arm's base: the advice is to drop --place (what was given),
    never --mesh-xyz, --mesh-rpy or --safe-height (issue 34 item 5)."""
    import palpate.app.preflight as pf
    from palpate.diagrams.scenario import Scenario

    s = Scenario()
    s.surface.mesh = str(tmp_path / "x.stl")
    import trimesh

    from palpate.models.surfaces.mesh_files import write_mesh

    m = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    write_mesh(tmp_path / "x.stl", np.asarray(m.vertices), np.asarray(m.faces))
    token = pf.GIVEN_OPTIONS.set(frozenset({"--place"}))
    try:
        advice = pf.placement_advice(s)
    finally:
        pf.GIVEN_OPTIONS.reset(token)
    assert advice.startswith("drop --place: palpate lays the object"), advice
    for other in ("--mesh-xyz", "--mesh-rpy", "--safe-height", "--region"):
        assert other not in advice


def test_by_default_the_region_is_kept_on_the_objects_top(tmp_path):
    """Item 4: without --region a region whose probes would leave the object is cut to its top
    (said in a sentence); with --region the user's region stays (the table beside it too)."""
    from palpate.app.preflight import prepare_simulation
    from palpate.diagrams.scenario import Scenario
    from palpate.errors import InputError

    s = Scenario()
    s.surface.name, s.surface.centre, s.surface.size = "sphere_cap", [0.19, 0.0], [0.05, 0.05]
    s.survey.region = [0.165, -0.025, 0.215, 0.025]
    s.survey.lines = s.survey.points = 3
    s.survey.safe_height_m = 0.05
    lines = []
    plan = prepare_simulation(s, log=lines.append)
    half = 0.5 * PAD_SIZE[0]
    x0, y0, x1, y1 = s.survey.region
    assert x0 >= 0.165 + half - 1e-3 and x1 <= 0.215 - half + 1e-3
    assert all(x0 - 1e-9 <= tg.x <= x1 + 1e-9 and y0 - 1e-9 <= tg.y <= y1 + 1e-9 for tg in plan)
    assert any(ln.startswith("region: probes of the region 0.165, -0.025, 0.215, 0.025")
               for ln in lines)
    # A mesh: the region cut to the largest reachable part of its top the pad lands on whole.
    m = _scenario_on_block(tmp_path, (0.13, -0.03, 0.17, 0.01))
    lines = []
    plan = prepare_simulation(m, log=lines.append)
    assert any("the region is kept on the object's top" in ln for ln in lines)
    # Every pad face (unturned, as the placement's search takes it) lies on the block's top.
    assert all(0.12 + half - 1e-3 <= tg.x <= 0.18 - half + 1e-3 and
               -0.09 + half - 1e-3 <= tg.y <= -0.01 - half + 1e-3 for tg in plan)
    # Given explicitly, the analytic surface's own extent still refuses with its fix.
    s2 = Scenario()
    s2.surface.name, s2.surface.centre, s2.surface.size = "sphere_cap", [0.19, 0.0], [0.05, 0.05]
    s2.survey.region = [0.165, -0.025, 0.215, 0.025]
    s2.survey.lines = s2.survey.points = 3
    s2.survey.safe_height_m = 0.05
    with pytest.raises(InputError, match="leave the surface"):
        prepare_simulation(s2, region_given=True, where_region="--region")

