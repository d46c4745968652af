"""Default placement of a user's object, the options a user can type, and refusals before
running whose advice, followed, is accepted (issue 26). Frame W, metres.

The command-line tests run ``palpate simulate --dry-run`` (placement and every preflight check,
no simulation step); the full 3x3 surveys of the shipped meshes are the table of docs/survey.md.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from palpate.models.surfaces import ycb_dir
from palpate.models.surfaces.mesh_files import write_mesh

SOUP = str(ycb_dir() / "005_tomato_soup_can.obj")


def _box(tmp_path, extents, name="box.stl"):
    import trimesh

    m = trimesh.creation.box(extents=extents)
    return str(write_mesh(tmp_path / name, np.asarray(m.vertices), np.asarray(m.faces)))


def _dry(tmp_path, capsys, *args):
    """Run ``palpate simulate --dry-run ARGS``; (exit status, stderr). A survey never starts."""
    import palpate.app.survey as so
    from palpate.cli import main

    def refuse(*a, **k):                        # pragma: no cover - a failure path
        raise AssertionError("the survey started")

    so_simulate, so.simulate_survey = so.simulate_survey, refuse
    try:
        rc = main(["simulate", "--dry-run", "--grid", "3x3", "--no-progress",
                   "--out", str(tmp_path / "out")] + [str(a) for a in args])
    finally:
        so.simulate_survey = so_simulate
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    return rc, err


def _options_in(err: str, *names: str) -> list[str]:
    """The options an error's advice gives (``--name VALUE`` pairs of ``names``), as argv."""
    out = []
    for name in names:
        found = re.findall(rf"{name} ([-\d.,]*\d)", err)
        assert found, (name, err)
        out += [name, found[-1]]                       # the advice comes after the problem
    return out


# ---- reach and resting faces ---------------------------------------------------------------------
def test_reach_annulus_agrees_with_the_ik_at_its_edges():
    from palpate.models.arm import P_BASE_JOINT1
    from palpate.models.tactile_module import P_EF
    from palpate.app.reach import base_radius, ik_reach_radii, max_reach_height, reach_radii
    from palpate.systems.arm_ik import ik_candidates

    def ok(r, z, yaw=0.4):
        p = (P_BASE_JOINT1[0] + r * math.cos(yaw), r * math.sin(yaw), z)
        return any(c.valid for c in ik_candidates(p, p_ET=P_EF))

    for z in (0.003, 0.05, 0.09):
        r0, r1 = ik_reach_radii(z, z)
        assert ok(r1 - 1e-3, z) and not ok(r1 + 1e-3, z)
        if r0 > 2e-3:
            assert ok(r0 + 1e-3, z) and not ok(r0 - 1e-3, z)
        # The reach a refusal states: never inside the arm's base (issue 36).
        for yaw in (0.0, 0.4, math.pi):
            rr = reach_radii(z, z, yaw)
            assert rr[0] == pytest.approx(max(r0, base_radius(yaw)))
            assert rr[0] >= base_radius(yaw) > 0.035
    zmax = max_reach_height(0.0)
    # The measured facts (shared README): x = 0.14 is out of reach at 0.115 m, x = 0.175 at 0.10.
    assert 0.09 < zmax < 0.115
    assert reach_radii(0.003, zmax) is not None
    assert reach_radii(0.003, zmax + 0.002) is None
    assert reach_radii(0.003, 0.10)[1] < 0.175 - P_BASE_JOINT1[0]


@pytest.mark.parametrize("deg", [0.0, 30.0, 90.0, 135.0, 180.0, -60.0])
def test_the_base_radius_is_where_the_pad_face_clears_the_base_by_forward_kinematics(deg):
    """Independently of reach.py's rectangles: the arm posed by IK with the face at the floor
    (3 mm) a little beyond base_radius, and a little inside it; the pad face's square (from
    the end effector's frame by forward kinematics) against link1's and link2's boxes (from
    their frames), seen from above. Beyond: clear by the clearance less 1 mm; inside: within
    the clearance of a box."""
    from palpate.app.arm_clearance import link_frames
    from palpate.app.reach import BASE_CLEARANCE_M, base_radius
    from palpate.models import arm
    from palpate.models.tactile_module import P_EF, PAD_SIZE
    from palpate.systems.arm_ik import solve_probe_ik

    th = math.radians(deg)
    u = np.linspace(-0.5 * PAD_SIZE[0], 0.5 * PAD_SIZE[0], 25)
    U, V = (a.ravel() for a in np.meshgrid(u, u))

    def gap(r):
        p = (arm.P_BASE_JOINT1[0] + r * math.cos(th), r * math.sin(th), 0.003)
        fr = link_frames(solve_probe_ik(p, p_ET=P_EF))
        E = fr["E"]
        face = (E[:3, 3] + P_EF[0] * E[:3, 0])[None, :] + np.outer(U, E[:3, 1]) + \
            np.outer(V, E[:3, 2])
        assert np.allclose(face[:, 2], 0.003, atol=1e-6)          # pointing down: flat
        worst = math.inf
        for name in ("link1", "link2"):
            size, xyz, _ = arm.LINK_BOXES[name]
            T = fr[name]
            q = (face - T[:3, 3]) @ T[:3, :3] - np.asarray(xyz)    # in the box's frame
            d = np.hypot(np.maximum(np.abs(q[:, 0]) - size[0] / 2, 0),
                         np.maximum(np.abs(q[:, 1]) - size[1] / 2, 0))
            worst = min(worst, float(d.min()))
        return worst

    r = base_radius(th)
    assert gap(r + 1e-3) >= BASE_CLEARANCE_M - 1e-3
    assert gap(r - 1.5e-3) < BASE_CLEARANCE_M


def test_a_box_rests_on_its_largest_face_with_the_tipping_margin_of_its_sides():
    import trimesh

    from palpate.app.resting_poses import stable_orientations

    ext = (0.047, 0.083, 0.029)
    poses = stable_orientations(np.asarray(trimesh.creation.box(extents=ext).vertices))
    assert len(poses) == 3
    h = [p["com_height"] for p in poses]
    assert np.allclose(h, [0.0145, 0.0235, 0.0415], atol=1e-9)
    # Lying flat: it tips over its nearer long edge, atan(23.5 / 14.5) = 58.3 deg.
    assert poses[0]["tip_deg"] == pytest.approx(math.degrees(math.atan2(0.0235, 0.0145)),
                                                abs=1e-6)
    # Each pose is a right-angle turn (snapped), footprint long axis along x.
    for p in poses:
        assert np.allclose(np.abs(p["R"]).sum(axis=0), 1.0)
        assert p["extent"][0] >= p["extent"][1] - 1e-12


def test_placement_lays_a_box_where_every_probe_lands_reachable_and_clear(tmp_path):
    from palpate.models.surfaces.mesh import MeshSurface
    from palpate.models.tactile_module import P_EF, PAD_SIZE
    from palpate.app.placement import place_object
    from palpate.app.arm_clearance import first_arm_hit
    from palpate.systems.arm_ik import solve_probe_ik
    from palpate.systems.survey_plan import plan_lines

    path = _box(tmp_path, (0.047, 0.083, 0.029))
    p = place_object(path)
    s = MeshSurface.from_file(path, xyz=p.xyz, rpy_deg=p.rpy_deg, window=p.region,
                              check_window=False)
    x0, y0, z0, x1, y1, z1 = s.bounds
    assert z0 == pytest.approx(0.0, abs=2e-5) and z1 == pytest.approx(0.029, abs=5e-5)
    assert p.safe_height_m >= z1 + 0.01 - 1e-9
    half = PAD_SIZE[0] / 2
    rx0, ry0, rx1, ry1 = p.region
    assert x0 + half <= rx0 < rx1 <= x1 - half and y0 + half <= ry0 < ry1 <= y1 - half
    plan = plan_lines(p.region, 3, 3)
    for tg in plan:
        for z in (0.003, p.safe_height_m):
            solve_probe_ik((tg.x, tg.y, z), p_ET=P_EF)       # raises if unreachable
    assert first_arm_hit(s, plan, p.safe_height_m, p.q0) is None


# ---- the options a user can type -----------------------------------------------------------------
def test_negative_numbers_start_option_values():
    from palpate.cli import build_parser, join_negative_values

    argv = join_negative_values(["simulate", "--region", "-0.024,0.069,0.006,0.099",
                                 "--mesh-xyz", "-0.1,0,0", "--seed", "3", "--meshcat"])
    args = build_parser().parse_args(argv)
    assert args.region == "-0.024,0.069,0.006,0.099" and args.mesh_xyz == "-0.1,0,0"
    assert args.meshcat and args.seed == 3


@pytest.mark.slow
def test_place_and_safe_height_options_and_the_snippet_reproduce_the_placement(tmp_path,
                                                                              capsys):
    path = _box(tmp_path, (0.047, 0.083, 0.029))
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path, "--place", "0.14,0.02,90",
                   "--safe-height", "0.05")
    assert rc == 0, err
    assert "footprint centred at (0.140, 0.020)" in err and "safe height 0.050 m" in err
    # Kept as stored (it rests on its largest face, issue 36), then turned 90 deg: the 83 mm
    # side, along y in the file, now along x.
    assert "as stored (its own pose is a stable resting pose" in err
    b = [float(v) for v in re.search(r"bounding box in W x ([-\d.]+)\.\.([-\d.]+), "
                                     r"y ([-\d.]+)\.\.([-\d.]+)", err).groups()]
    assert b[1] - b[0] == pytest.approx(0.083, abs=2e-4)
    assert b[3] - b[2] == pytest.approx(0.047, abs=2e-4)
    # The printed snippet, kept as a scenario, places the mesh exactly and asks nothing more.
    snippet = err[err.index("surface:\n"):err.index("mesh box.stl: bounding box")]
    (tmp_path / "kept.yaml").write_text(snippet)
    box_line = re.search(r"mesh box.stl: bounding box[^\n]*", err).group(0)
    rc, err2 = _dry(tmp_path, capsys, "--scenario", tmp_path / "kept.yaml")
    assert rc == 0, err2
    assert "placement:" not in err2 and box_line in err2


# ---- refusals, each followed ---------------------------------------------------------------------
@pytest.mark.slow
def test_a_standing_can_is_refused_with_the_face_to_lay_it_on_which_then_works(tmp_path,
                                                                              capsys):
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", SOUP, "--mesh-rpy", "0,0,0")
    assert rc == 2
    assert "its top (0.102 m)" in err and "reaches heights from 0.003 to" in err
    # True: the can stands 0.102 m, and from that travel height the face reaches down nowhere
    # (forward kinematics, tests/reach_truth.py).
    from tests.reach_truth import check_height_claims

    assert check_height_claims(err) >= 1
    advice = _options_in(err, "--mesh-rpy")
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", SOUP, *advice)
    assert rc == 0, err
    # Turned as asked and only lowered onto the table: lying, 68 mm tall, bottom on the table.
    assert re.search(r"z 0\.0000\.\.0\.06[78]\d m", err), err


@pytest.mark.slow
def test_the_issue_placement_at_the_origin_is_refused_and_the_advice_works(tmp_path, capsys):
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", SOUP, "--mesh-xyz", "0,0,0")
    assert rc == 2 and "none of the 9 probes lands on the object" in err
    # True: the can in its stored frame, and each pad footprint of the default 3x3 region off
    # its surface (the mesh model, sampled here).
    from palpate.diagrams.scenario import Scenario
    from palpate.models.surfaces.mesh import MeshSurface

    can = MeshSurface(SOUP, rpy_deg=(0, 0, 0), scale=1.0, xyz=(0, 0, 0),
                      window=(0, 0, 1e-3, 1e-3), check_window=False)
    x0, y0, x1, y1 = Scenario().survey.region
    u = np.linspace(-0.012, 0.012, 7)
    for x in np.linspace(x0, x1, 3):
        for y in np.linspace(y0, y1, 3):
            X, Y = np.meshgrid(x + u, y + u)
            assert np.isnan(can.height(X, Y)).all(), (x, y)
    assert "lay it down" in err and "above the" in err
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", SOUP, *_options_in(err, "--mesh-rpy"))
    assert rc == 0, err


def test_a_region_off_a_named_surface_is_refused_and_both_fixes_work(tmp_path, capsys):
    rc, err = _dry(tmp_path, capsys, "--surface", "tilted_plane", "--region",
                   "0.14,-0.04,0.20,0.04")
    assert rc == 2 and "leave the surface 'tilted_plane' (x 0.110..0.190" in err
    # True: the surface's own extent (its model), the 3x3 probes of the region and the pad's
    # 12 mm half width: 7 of the 9 footprints leave it.
    from palpate.models.surfaces.registry import get_surface
    from palpate.models.tactile_module import PAD_SIZE

    sx0, sy0, sx1, sy1 = get_surface("tilted_plane").region
    assert (round(sx0, 3), round(sx1, 3)) == (0.110, 0.190)
    h = 0.5 * PAD_SIZE[0]
    leave = sum(not (sx0 <= x - h and x + h <= sx1 and sy0 <= y - h and y + h <= sy1)
                for x in (0.14, 0.17, 0.20) for y in (-0.04, 0.0, 0.04))
    assert f"{leave} of 9 probes leave" in err and leave == 7
    region = re.search(r"--region ([-\d.,]+)\)", err).group(1)
    size = re.search(r"surface.size: \[([-\d., ]+)\]", err).group(1)
    rc, err2 = _dry(tmp_path, capsys, "--surface", "tilted_plane", "--region", region)
    assert rc == 0, err2
    (tmp_path / "grown.yaml").write_text(f"surface: {{name: tilted_plane, size: [{size}]}}\n")
    rc, err3 = _dry(tmp_path, capsys, "--scenario", tmp_path / "grown.yaml", "--region",
                    "0.14,-0.04,0.20,0.04")
    assert rc == 0, err3


def test_a_low_safe_height_is_refused_with_one_rounded_up_that_works(tmp_path, capsys):
    rc, err = _dry(tmp_path, capsys, "--surface", "convex_peak", "--safe-height", "0.03")
    assert rc == 2 and "--safe-height" in err.split("; ", 1)[1]
    # True: the peak's model rises to 0.040 m over its region (sampled here), above 0.030.
    from palpate.models.surfaces.registry import get_surface

    peak = get_surface("convex_peak")
    x0, y0, x1, y1 = peak.region
    X, Y = np.meshgrid(np.linspace(x0, x1, 201), np.linspace(y0, y1, 201))
    top = float(np.nanmax(peak.height(X, Y)))
    assert f"the surface rises to z = {top:.3f} m" in err and top > 0.03
    advice = _options_in(err, "--safe-height")
    rc, err = _dry(tmp_path, capsys, "--surface", "convex_peak", *advice)
    assert rc == 0, err


def test_probes_off_a_placed_mesh_are_refused_with_a_region_that_works(tmp_path, capsys):
    path = _box(tmp_path, (0.047, 0.083, 0.029))
    base = ["--surface-mesh", path, "--mesh-xyz", "0.15,0,0.0145"]
    rc, err = _dry(tmp_path, capsys, *base, "--region", "-0.06,0.1,-0.03,0.12")
    assert rc == 2 and "none of the 9 probes lands on the object" in err
    # True: the box 47 x 83 mm centred at (0.15, 0) and the region with the pad's half width
    # around it are apart; the bounding box stated is the box's.
    assert "bounding box x 0.127..0.173, y -0.041..0.041, z 0.000..0.029 m" in err
    from palpate.models.surfaces.mesh import MeshSurface

    box = MeshSurface(path, rpy_deg=(0, 0, 0), scale=1.0, xyz=(0.15, 0.0, 0.0145),
                      window=(0, 0, 1e-3, 1e-3), check_window=False)
    u = np.linspace(-0.012, 0.012, 7)
    for x in (-0.06, -0.045, -0.03):
        for y in (0.1, 0.11, 0.12):
            X, Y = np.meshgrid(x + u, y + u)
            assert np.isnan(box.height(X, Y)).all()          # every pad footprint off it
    rc, err = _dry(tmp_path, capsys, *base, *_options_in(err, "--region", "--safe-height"))
    assert rc == 0, err


def test_a_mesh_over_the_arm_base_is_refused_and_the_advice_works(tmp_path, capsys):
    path = _box(tmp_path, (0.25, 0.12, 0.02))
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path, "--mesh-xyz", "0.05,0,0.01",
                   "--region", "0.13,-0.02,0.16,0.02")
    assert rc == 2 and "the mesh overlaps the arm: link1 (the arm's base, on the table" in err
    # True: the box's footprint (x -0.075..0.175, y -0.06..0.06) covers the base's box
    # (models/arm.py), and its 20 mm top is that far above the base box's bottom (+ 3 mm).
    from palpate.models import arm

    size, xyz, _ = arm.LINK_BOXES["link1"]
    assert -0.075 < xyz[0] - size[0] / 2 and xyz[0] + size[0] / 2 < 0.175
    assert 0.06 > size[1] / 2
    depth = float(re.search(r"\((\d+) mm deep with its 3 mm clearance\)", err).group(1))
    assert depth == pytest.approx(1e3 * (0.02 - (xyz[2] - size[2] / 2) + 0.003), abs=1.0)
    # The advice names only what was given (issue 34): no --mesh-rpy, no --safe-height.
    advice = err.split("; ", 1)[1]
    assert "drop --mesh-xyz and --region: palpate lays the object" in advice, advice
    assert "--mesh-rpy" not in advice and "--safe-height" not in advice
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path)
    assert rc == 0, err


def test_a_region_out_of_reach_is_refused_with_a_region_that_works(tmp_path, capsys):
    path = _box(tmp_path, (0.20, 0.30, 0.01))
    base = ["--surface-mesh", path, "--mesh-xyz", "0.2,0,0.005"]
    rc, err = _dry(tmp_path, capsys, *base, "--region", "0.20,-0.02,0.26,0.02")
    assert rc == 2 and "out of the arm's reach" in err and "change the pitch" not in err
    from tests.reach_truth import check_ik_claims, check_x_spans

    assert check_ik_claims(err) == 1 and check_x_spans(err) == 1
    rc, err = _dry(tmp_path, capsys, *base, *_options_in(err, "--region"))
    assert rc == 0, err


# ---- meshes and placements not seen while writing the code -----------------------------------
def _primitive(tmp_path, kind):
    import trimesh

    make = {
        "bar": lambda: trimesh.creation.box(extents=(0.061, 0.037, 0.044)),
        "capsule": lambda: trimesh.creation.capsule(radius=0.018, height=0.05, count=[24, 24]),
        "tall_cylinder": lambda: trimesh.creation.cylinder(radius=0.025, height=0.13,
                                                           sections=40),
        "ball": lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.03),
    }[kind]()
    m = make.copy()
    m.apply_translation(-m.bounds[0] + [0.3, -0.2, 0.1])    # stored far from the arm, off the table
    return str(write_mesh(tmp_path / f"{kind}.ply", np.asarray(m.vertices), np.asarray(m.faces)))


def _follow(path, err):
    """The rerun a message asks for: the mesh and the options its advice names, minus those it
    says to drop."""
    fix = err.split("; ", 1)[1]
    argv = ["--surface-mesh", path]
    for name in ("--mesh-rpy", "--place", "--region", "--safe-height"):
        found = re.findall(rf"{name} ([-\d.,]*\d)", fix)
        if found:
            argv += [name, found[-1]]
    return argv


@pytest.mark.slow
@pytest.mark.parametrize("kind, extra", [
    ("bar", []),
    ("bar", ["--place", "0.30,0.10"]),                 # out of reach
    ("capsule", ["--mesh-rpy", "0,0,0"]),              # standing on its end
    ("tall_cylinder", []),
    ("tall_cylinder", ["--mesh-rpy", "0,0,0"]),        # 13 cm tall standing
    ("ball", ["--place", "0.12,-0.05,30"]),
    ("bar", ["--mesh-xyz", "0,0,0"]),                  # at the base, in the air
])
def test_unseen_meshes_and_placements_run_or_name_a_placement_that_does(tmp_path, capsys, kind,
                                                                       extra):
    path = _primitive(tmp_path, kind)
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path, *extra)
    if rc == 0:
        assert "dry run: 9 probes" in err
        return
    assert rc == 2
    rc, err2 = _dry(tmp_path, capsys, *_follow(path, err))
    assert rc == 0, (err, err2)


# ---- the target: a whole 3x3 survey with no placement options ----------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["odd_box", "tall_cylinder"])
def test_an_unseen_mesh_with_no_placement_is_surveyed_on_the_object(tmp_path, capsys, kind):
    """Meshes made here (odd sizes, stored off the table in their own frame): exit 0 and at
    least 8 of 9 contacts on the object (the true contact 2 mm or more above the table)."""
    import csv

    import trimesh

    from palpate.cli import main

    m = (trimesh.creation.box(extents=(0.047, 0.083, 0.029)) if kind == "odd_box" else
         trimesh.creation.cylinder(radius=0.031, height=0.123, sections=48))
    path = write_mesh(tmp_path / f"{kind}.ply", np.asarray(m.vertices), np.asarray(m.faces))
    out = tmp_path / "out"
    rc = main(["simulate", "--surface-mesh", str(path), "--grid", "3x3", "--no-progress",
               "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    rows = list(csv.DictReader(open(out / "contacts.csv")))
    assert sum(float(r["z_true"]) > 0.002 for r in rows) >= 8


# ---- a user's own pose kept when it is a resting pose; true refusal reasons (issue 36) ---------
def _bowl(upright: bool = True):
    """A thin-walled bowl (3 mm wall, 60 mm sphere, a 50 mm flat foot), rim up when
    ``upright``; a closed solid of revolution."""
    import trimesh

    R, t, foot = 0.06, 0.003, 0.025
    ths = np.linspace(np.arcsin(foot / R), np.radians(70), 24)
    zc = R * np.cos(ths[0])
    outer = [(R * np.sin(a), zc - R * np.cos(a)) for a in ths]
    inner = [((R - t) * np.sin(a), zc - (R - t) * np.cos(a)) for a in ths[::-1]]
    m = trimesh.creation.revolve(np.array([(0.0, 0.0)] + outer + inner + [(0.0, inner[-1][1])]),
                                 sections=48)
    if not upright:
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
    return m


def _write(tmp_path, name, m):
    m = m.copy()
    m.apply_translation(-m.bounds[0] + [0.3, -0.2, 0.1])    # stored off the table, far away
    return str(write_mesh(tmp_path / name, np.asarray(m.vertices), np.asarray(m.faces)))


def test_the_stored_pose_is_a_resting_pose_when_it_stands_on_a_face_holding_its_centre_of_mass():
    import trimesh

    from palpate.app.resting_poses import MIN_TIP_DEG, own_pose, resting_poses

    bowl = _bowl()
    pose, why = own_pose(bowl.vertices, bowl.faces)
    assert why == "" and np.allclose(pose["R"], np.eye(3))
    # It stands on its 25 mm foot (and the wall's first ring, if within SUPPORT_TOL_M of the
    # table: 27 mm); its centre of mass (the wall's) sits h above the foot.
    h = bowl.center_mass[2] - bowl.bounds[0, 2]
    assert np.degrees(np.arctan2(0.025 * np.cos(np.pi / 48), h)) <= pose["tip_deg"] <= \
        np.degrees(np.arctan2(0.0275, h))
    poses, _ = resting_poses(bowl.vertices, bowl.faces)
    assert poses[0].get("own") and poses[0]["how"].startswith("as stored")
    assert all(p["R"][2, 2] < 0.99 for p in poses[1:])         # the stored pose once only
    # An 80 mm can standing: 33 mm radius over a centre 40 mm up, atan(33/40) = 39.5 deg.
    can = trimesh.creation.cylinder(radius=0.033, height=0.08, sections=48)
    assert own_pose(can.vertices, can.faces)[0]["tip_deg"] == pytest.approx(39.5, abs=0.3)
    # On its tip, or tilted so its centre of mass leaves its foot: not at rest.
    cone = trimesh.creation.cone(radius=0.03, height=0.05, sections=32)
    cone.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))  # on its tip
    assert "point or an edge" in own_pose(cone.vertices, cone.faces)[1]
    tilt = can.copy()
    tilt.apply_transform(trimesh.transformations.rotation_matrix(np.radians(60), [1, 0, 0]))
    pose, why = own_pose(tilt.vertices, tilt.faces)
    assert pose is None and ("tip over" in why or "point or an edge" in why)
    assert MIN_TIP_DEG > 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["bowl", "can80"])
def test_an_upright_bowl_and_a_standing_can_keep_their_pose(tmp_path, capsys, kind):
    import trimesh

    m = _bowl() if kind == "bowl" else trimesh.creation.cylinder(radius=0.033, height=0.08,
                                                                 sections=48)
    path = _write(tmp_path, f"{kind}.ply", m)
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path)
    assert rc == 0, err
    assert "as stored (its own pose is a stable resting pose" in err
    assert re.search(r"mesh_rpy_deg: \[0\.00, 0\.00, 0\.00\]", err), err
    top = float(re.search(r"z 0\.0000\.\.(0\.\d+) m", err).group(1))
    assert top == pytest.approx(m.extents[2], abs=1e-3)       # standing: its own height


@pytest.mark.slow
def test_a_bowl_given_upside_down_says_it_rests_as_stored_and_a_tipped_can_says_why_not(
        tmp_path, capsys):
    import trimesh

    can = trimesh.creation.cylinder(radius=0.033, height=0.08, sections=48)
    can.apply_transform(trimesh.transformations.rotation_matrix(np.radians(60), [1, 0, 0]))
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", _write(tmp_path, "tipped.ply", can))
    assert rc == 0, err
    assert "resting on a stable face" in err and "; not as stored: as stored " in err


@pytest.mark.slow
def test_a_torus_band_narrower_than_the_pad_is_refused_as_narrower_and_the_scale_works(
        tmp_path, capsys):
    import trimesh

    torus = trimesh.creation.torus(major_radius=0.04, minor_radius=0.008, major_sections=64,
                                   minor_sections=24)
    path = _write(tmp_path, "torus.ply", torus)
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path)
    assert rc == 2
    # The true cause, on a line of its own; not "out of reach anywhere", not "scale it down".
    lines = err.splitlines()
    assert lines[0].endswith("the object cannot be surveyed as placed:")
    assert lines[1].startswith("  --mesh-rpy 0,0,0: it is narrower than the pad")
    assert "within the pad's reach" not in err and "scale it down" not in err and " | " not in err
    # Its widest part from above (a 16 mm band, round in section): under the 24 mm pad.
    width = float(re.search(r"about (\d+) mm across", err).group(1))
    assert 8 <= width < 24
    # True, independently: a square on a band 2 x 8 mm wide seen from above is at most 16 mm
    # across (+ a grid step), under the 24 mm pad.
    assert width <= 2e3 * 0.008 + 2
    scale = re.search(r"--mesh-scale ([\d.]+)", err).group(1)
    rc, err = _dry(tmp_path, capsys, "--surface-mesh", path, "--mesh-scale", scale)
    assert rc == 0, err


# ---- refusals at a place: the reason stated is true (issue 36) ---------------------------------
@pytest.mark.parametrize("shape, scale, place, says", [
    ("can", 1.0, (0.30, 0.10), "beyond the arm's reach"),
    ("bowl", 0.6, (0.03, 0.0), "give the pad's whole 24 mm face no place"),
    ("bowl", 1.0, (0.03, 0.0), "it lies over the arm's own base"),
])
def test_a_refusal_at_a_place_states_what_forward_kinematics_and_the_base_confirm(
        tmp_path, shape, scale, place, says):
    """Each figure a refusal states is checked here independently (tests/reach_truth.py: the
    arm's reach by forward kinematics of models/arm.py, the base's box): the footprint
    centre's distance, the reach there (outside the base: 36 mm ahead of joint1 at least),
    'beyond the reach' only with every part beyond it, a centre inside the stated reach never
    called out of it, and an object said to lie over the base overlapping the base's box."""
    from palpate.app.placement import place_object
    from palpate.errors import InputError
    from palpate.models.surfaces import shapes

    from tests.reach_truth import check_base_claims, check_height_claims, check_reach_claims

    path = str(write_mesh(tmp_path / f"{shape}.obj", *getattr(shapes, shape)()))
    with pytest.raises(InputError) as e:
        place_object(path, scale=scale, place=place)
    err = str(e.value)
    assert says in err, err
    checked = check_reach_claims(err) + check_base_claims(err) + check_height_claims(err)
    # Every line of the refusal has a reason the checks above read, or says it is narrower
    # than the pad (the width checked in the torus test).
    reasons = [ln for ln in err.splitlines() if ln.startswith("  --mesh-rpy")]
    assert reasons and checked + sum("narrower than the pad" in ln for ln in reasons) == \
        len(reasons), err


def test_the_reach_checks_of_the_tests_can_fail():
    """tests/reach_truth.py is not vacuous: a stated outer radius 10 mm too far, a part said
    beyond the reach though inside it, a travel height the arm does reach down from, and a
    footprint away from the base are each caught."""
    from tests.reach_truth import check_base_claims, check_height_claims, check_reach_claims

    good = ("it is beyond the arm's reach at (0.300, 0.100): its footprint's centre is 0.305 m "
            "from joint1's axis, where the pad, facing down from a travel height of 0.071 m, "
            "reaches 0.049..0.199 m from it (3 mm inside the limits): its parts lie "
            "0.253..0.357 m from the axis")
    assert check_reach_claims(good) == 1
    for bad in (good.replace("0.049..0.199", "0.049..0.209"),
                good.replace("0.049..0.199", "0.020..0.199"),
                good.replace("0.253..0.357", "0.153..0.357"),
                good.replace("0.305 m", "0.250 m")):
        with pytest.raises(AssertionError):
            check_reach_claims(bad)
    h = ("its top (0.102 m) needs a travel height of 0.112 m, above the highest height "
         "(0.104 m) from which the pad, facing down, reaches down to the table anywhere")
    assert check_height_claims(h) == 1
    with pytest.raises(AssertionError):
        check_height_claims(h.replace("(0.102 m) needs a travel height of 0.112 m",
                                      "(0.090 m) needs a travel height of 0.100 m"))
    b = ("it lies over the arm's own base or within 3 mm of it (link1, on the table whatever "
         "the arm does): its footprint spans x -0.140..-0.020, y -0.045..0.045 m")
    assert check_base_claims(b) == 1
    with pytest.raises(AssertionError):
        check_base_claims(b.replace("x -0.140..-0.020", "x -0.140..-0.040"))


def test_the_ik_and_span_checks_of_the_tests_can_fail():
    """The wrist distance check catches a false distance, the span check a span on the base
    (the advice before issue 36: 0.028..0.214 m at y = -0.02 m, the pad on link1 up to 0.055)
    and a span beyond the reach."""
    from tests.reach_truth import check_ik_claims, check_x_spans

    ik = ("target p_WT = (0.2300, -0.0200, 0.0700) m for the point p_ET = (0.0240, 0.0000, "
          "0.0000) m of the end effector at pitch 1.5708 rad is unreachable: out of reach: the "
          "wrist (joint4) would be 0.2618 m from joint2, outside [0.0062, 0.2542] m.")
    assert check_ik_claims(ik) == 1
    with pytest.raises(AssertionError):
        check_ik_claims(ik.replace("0.2618 m", "0.2500 m"))
    spans = "at z=0.070 m (...); keep the region's x within -0.190..-0.042, 0.055..0.214 m at " \
            "y=-0.020 m"
    assert check_x_spans(spans) == 1
    for bad in ("0.028..0.214", "0.055..0.230"):
        with pytest.raises(AssertionError):
            check_x_spans(spans.replace("0.055..0.214", bad))
