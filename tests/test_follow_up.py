"""The follow-up planner (systems/follow_up.py, issue 33) against known answers: smooth tops ask
for nothing, a step between two columns asks for probes between them, a bridged contact for a
shift towards the neighbour it disagrees with, a pitched probe puts the face's edge where the
doubt is, and unreachable proposals are dropped with a sentence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.systems import follow_up as fu

SPACING = 0.0125
XS = 0.125 + SPACING * np.arange(5)
YS = -0.025 + SPACING * np.arange(5)


def grid(height, grad):
    """Exact contacts of z = height(x, y) with gradient grad(x, y) on the 5x5 grid (W, m)."""
    X, Y = np.meshgrid(XS, YS)
    x, y = X.ravel(), Y.ravel()
    z = height(x, y)
    gx, gy = grad(x, y)
    n = np.column_stack([-gx, -gy, np.ones_like(x)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.column_stack([x, y, z]), n


def test_smooth_quadratic_top_asks_for_nothing():
    # The trapezoid rule is exact on a quadratic: no pair disagrees, even strongly curved.
    p, n = grid(lambda x, y: 0.03 + 4.0 * (x - 0.15) ** 2 + 3.0 * y ** 2,
                lambda x, y: (8.0 * (x - 0.15), 6.0 * y))
    plan = fu.plan_follow_ups(p, n, ["ok"] * len(p), 10)
    assert plan.targets == () and plan.doubts == 0


def test_step_between_two_columns_is_probed_between_them():
    x_e = 0.5 * (XS[1] + XS[2])                      # the step's edge, between columns 1 and 2
    p, n = grid(lambda x, y: 0.03 + 0.003 * (x > x_e), lambda x, y: (0 * x, 0 * y))
    pairs = fu.pair_doubts(p, n, ["ok"] * len(p))
    # Only pairs across the edge disagree: 3 mm over sigma sqrt(2) 0.3 mm + slope term.
    assert pairs and all((p[i, 0] < x_e) != (p[j, 0] < x_e) for i, j, _, _ in pairs)
    plan = fu.plan_follow_ups(p, n, ["ok"] * len(p), 5, issued_xy=p[:, :2])
    assert len(plan.targets) == 5
    for f in plan.targets:
        assert f.pitch == 0.0
        # Parallel planes: the midpoint of a straight pair (x_e) or of a diagonal one (x_e too).
        assert f.x == pytest.approx(x_e, abs=1e-12)
        assert "disagree by +3.00 mm" in f.reason or "disagree by -3.00 mm" in f.reason
    # Deterministic, and merged: no two within min_separation_m.
    again = fu.plan_follow_ups(p, n, ["ok"] * len(p), 5, issued_xy=p[:, :2])
    assert again == plan
    xy = np.array([[f.x, f.y] for f in plan.targets])
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    assert np.all(d[~np.eye(len(xy), dtype=bool)] >= fu.FollowUpConfig().min_separation_m)


def test_budget_and_issued_probes_limit_the_plan():
    x_e = 0.5 * (XS[1] + XS[2])
    p, n = grid(lambda x, y: 0.03 + 0.003 * (x > x_e), lambda x, y: (0 * x, 0 * y))
    assert len(fu.plan_follow_ups(p, n, ["ok"] * len(p), 2).targets) == 2
    assert fu.plan_follow_ups(p, n, ["ok"] * len(p), 0).targets == ()
    everything = fu.plan_follow_ups(p, n, ["ok"] * len(p), 100)
    issued = [(f.x, f.y) for f in everything.targets]
    assert fu.plan_follow_ups(p, n, ["ok"] * len(p), 100, issued_xy=issued).targets == ()


def test_bridged_contact_is_shifted_towards_its_worst_neighbour():
    p, n = grid(lambda x, y: 0.03 + 0 * x, lambda x, y: (0 * x, 0 * y))
    q = ["ok"] * len(p)
    k = 12                                           # the centre of the grid
    p[k, 2] += 0.002                                 # rests 2 mm high on the relief's crests
    q[k] = "bridged"
    plan = fu.plan_follow_ups(p, n, q, 1)
    (f,) = plan.targets
    assert f.sources == (k,) and "bridged" in f.reason
    # All four straight neighbours disagree equally; the tie goes to the lowest index (7:
    # the one at -y), and the shift is half the pad's half width (6 mm) towards it.
    assert (f.x, f.y) == pytest.approx((p[k, 0], p[k, 1] - 0.006), abs=1e-12)


def test_pitched_follow_up_puts_the_face_edge_at_the_doubt():
    cfg = fu.FollowUpConfig(pitch_rad=0.6)
    p, n = grid(lambda x, y: 0.03 + 0 * x, lambda x, y: (0 * x, 0 * y))
    q = ["ok"] * len(p)
    k = 11                                           # (x 0.125, y 0): its +x neighbour is radial
    p[k, 2] += 0.002
    p[k + 1, 2] -= 0.003                             # disagrees most with its +x neighbour
    q[k] = "bridged"
    props = [f for f in fu.propose(p, n, q, cfg) if f.sources == (k,)]
    (f,) = props
    r = fu.radial_direction(p[k, 0], p[k, 1])
    assert r == pytest.approx([1.0, 0.0], abs=1e-12)   # y = 0: the radius is +x
    assert f.pitch == pytest.approx(0.6)
    # The face centre sits back by h cos(pitch) so its low (far) edge is under the contact.
    assert f.x == pytest.approx(p[k, 0] - 0.012 * math.cos(0.6), abs=1e-12)
    assert f.y == pytest.approx(p[k, 1], abs=1e-12)
    # Across the radius (towards a -y neighbour) the arm cannot pitch: shift only.
    p2, q2 = p.copy(), list(q)
    p2[k + 1, 2] += 0.003
    p2[k - 5, 2] -= 0.004                            # the neighbour at -y
    (g,) = [f for f in fu.propose(p2, n, q2, cfg) if f.sources == (k,)]
    assert g.pitch == 0.0 and g.y == pytest.approx(p[k, 1] - 0.006, abs=1e-12)


def test_unreachable_pitch_falls_back_then_drops_with_a_sentence():
    cfg = fu.FollowUpConfig(pitch_rad=0.6)
    p, n = grid(lambda x, y: 0.03 + 0 * x, lambda x, y: (0 * x, 0 * y))
    q = ["ok"] * len(p)
    q[11] = "bridged"
    p[11, 2] += 0.002
    p[12, 2] -= 0.003

    def no_pitch(x, y, pitch):
        return "joint4 above its upper limit" if pitch else None

    plan = fu.plan_follow_ups(p, n, q, 1, config=cfg, reachable=no_pitch)
    (f,) = plan.targets
    assert f.pitch == 0.0 and "untilted instead" in f.reason
    plan = fu.plan_follow_ups(p, n, q, 1, config=cfg, reachable=lambda x, y, t: "out of reach")
    assert plan.targets == () and plan.dropped
    assert all("dropped: no pitch reaches it" in why for _, why in plan.dropped)
    assert fu.describe(plan)[0] == plan.dropped[0][1]


def test_tainted_contacts_cause_no_doubt():
    p, n = grid(lambda x, y: 0.03 + 0 * x, lambda x, y: (0 * x, 0 * y))
    q = ["ok"] * len(p)
    p[12, 2] += 0.01
    q[12] = "tainted"
    assert fu.plan_follow_ups(p, n, q, 5).targets == ()


def test_default_budget_is_forty_percent_of_the_grid():
    assert [fu.default_budget(k) for k in (4, 9, 25)] == [1, 3, 10]


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="shift_fraction"):
        fu.FollowUpConfig(shift_fraction=0.0)
    with pytest.raises(InputError, match="pitch_rad"):
        fu.FollowUpConfig(pitch_rad=-0.1)


def _fake_survey(extra):
    """A survey result (the fields the report reads) of a 5x5 grid on a 3 mm step plus the
    follow-ups ``extra`` ((x, y) [m]), contacts exact (W)."""
    from types import SimpleNamespace

    from palpate.systems.contact import Contact
    from palpate.systems.survey_plan import ProbeTarget

    x_e = 0.5 * (XS[1] + XS[2])
    height = np.vectorize(lambda x, y: 0.03 + 0.003 * (x > x_e))
    p, n = grid(lambda x, y: height(x, y), lambda x, y: (0 * x, 0 * y))
    contacts = [Contact(k // 5, k % 5, p[k], n[k]) for k in range(len(p))]
    added = tuple(ProbeTarget(5, k, x, y, 0.0, f"follow-up {k}: test")
                  for k, (x, y) in enumerate(extra))
    contacts += [Contact(5, k, (x, y, float(height(x, y))), (0, 0, 1))
                 for k, (x, y) in enumerate(extra)]
    record = SimpleNamespace(added=added, follow_up_planned=True, follow_up_at=25,
                             follow_ups=(), follow_up_dropped=("one dropped",))
    return SimpleNamespace(contacts=tuple(contacts), misses=(),
                           status=SimpleNamespace(record=record)), height


def test_follow_up_metrics_and_figure(tmp_path):
    from palpate.app.follow_up_report import FIGURE, follow_up_metrics, plot_follow_ups
    from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays

    x_e = 0.5 * (XS[1] + XS[2])
    extra = [(x_e - 0.002, y) for y in YS] + [(x_e + 0.002, y) for y in YS]
    result, height = _fake_survey(extra)
    p, n, lines, idx = contacts_to_arrays(result.contacts)
    after = estimate_from_arrays(p, n, lines, idx, method="gp")
    truth = type("Truth", (), {"height": staticmethod(lambda x, y: height(x, y))})()
    region = (XS[0], YS[0], XS[-1], YS[-1])
    m = follow_up_metrics(result, method="gp", surface=truth, region=region,
                          estimate_after=after, budget=10)
    assert (m["planned"], m["run"], m["dropped"], m["contacts_before"]) == (10, 10, 1, 25)
    assert m["dropped_reasons"] == ["one dropped"]
    # Before: the same estimator on the grid's 25 contacts alone; after: the estimate given.
    from palpate.app.report import surface_errors

    from palpate.systems.contact_quality import classify_contacts

    q, _ = classify_contacts(p[:25], n[:25])          # as the survey's outputs classify them
    before = estimate_from_arrays(p[:25], n[:25], lines[:25], idx[:25], method="gp", quality=q)
    assert m["rmse_before_mm"] == pytest.approx(
        surface_errors(before.height, truth.height, region)["rmse_mm"], rel=1e-9)
    assert m["rmse_after_mm"] == pytest.approx(
        surface_errors(after.height, truth.height, region)["rmse_mm"], rel=1e-9)
    assert m["rmse_after_mm"] != pytest.approx(m["rmse_before_mm"], rel=1e-3)
    for row in m["follow_ups"]:
        assert row["contact"] and abs(row["contact_height_error_mm"]) < 1e-9
    path = plot_follow_ups(tmp_path, result, m, method="gp", region=region,
                           estimate_after=after)
    assert path == tmp_path / FIGURE and path.stat().st_size > 10_000


@pytest.mark.parametrize("pitch", [0.0, 0.3, -0.7])
def test_probe_kinematics_takes_a_pad_pitch(pitch):
    """The survey's kinematics put the face centre F at the target with the end effector
    pitched by ``pitch`` from straight down (q2 + q3 + q4 = pi/2 + pitch), to 1e-9 m. (At
    this point +0.4 rad is already out of reach: tilting x_E back towards the arm needs the
    wrist far forward; the follow-up planner then tries the probe untilted.)"""
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import PITCH_DOWN, fk_p_WT, pitch_of

    kin = ArmProbeKinematics()
    p = np.array([0.16, 0.01, 0.04])
    q = kin.solve(p, np.zeros(4), pitch=pitch)
    assert fk_p_WT(q, P_EF) == pytest.approx(p, abs=1e-9)
    assert pitch_of(q) == pytest.approx(PITCH_DOWN + pitch, abs=1e-9)
    # Positive pitch: the face's far edge (away from the arm) is the lower one.
    R_WE, _ = kin.forward(q)
    x_E = R_WE[:, 0]
    radial = np.array([p[0] - 0.012, p[1], 0.0]) / np.hypot(p[0] - 0.012, p[1])
    slope = -float(x_E @ radial) / float(x_E[2])   # face plane: dz/dr = -(x_E.r) / x_E.z
    assert np.sign(-slope) == np.sign(pitch) or pitch == 0.0


def test_a_pitch_out_of_reach_names_it():
    from palpate.diagrams.survey import ArmProbeKinematics
    from palpate.errors import UnreachableError

    with pytest.raises(UnreachableError, match="pitch"):
        ArmProbeKinematics().solve(np.array([0.16, 0.01, 0.04]), np.zeros(4), pitch=0.5)


@pytest.mark.parametrize("argv", [["--follow-up", "-2"], ["--follow-up", "20000"]])
def test_follow_up_option_is_checked_before_anything_runs(argv, tmp_path, capsys):
    from palpate.cli import main

    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert "--follow-up" in err and "Traceback" not in err
    assert not out.exists()


def test_follow_up_scenario_keys_and_budget():
    import argparse

    from palpate.cli_options import apply_follow_up_option
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.scenario_check import validate
    from palpate.diagrams.survey import follow_up_budget, make_follow_up_planner

    sc = Scenario()
    assert sc.survey.follow_up == 0 and make_follow_up_planner(sc) is None
    apply_follow_up_option(argparse.Namespace(follow_up=-1), sc)
    assert follow_up_budget(sc) == 10                      # 40 % of the 5x5 grid
    sc.survey.lines = sc.survey.points = 3
    assert follow_up_budget(sc) == 3
    sc.survey.adaptive.enabled, sc.survey.adaptive.budget = True, 15
    assert follow_up_budget(sc) == 6                       # of the adaptive budget
    apply_follow_up_option(argparse.Namespace(follow_up=4), sc)
    assert make_follow_up_planner(sc).budget == 4
    for key, value in (("follow_up", -3), ("follow_up", 1.5), ("follow_up_pitch_deg", 70.0)):
        bad = Scenario()
        setattr(bad.survey, key, value)
        with pytest.raises(InputError, match=f"survey.{key}"):
            validate(bad)


def test_follow_ups_outside_the_region_are_dropped_with_a_sentence():
    x_e = 0.5 * (XS[1] + XS[2])
    p, n = grid(lambda x, y: 0.03 + 0.003 * (x > x_e), lambda x, y: (0 * x, 0 * y))
    inside = fu.plan_follow_ups(p, n, ["ok"] * len(p), 20, issued_xy=p[:, :2])
    region = (XS[0], YS[0], x_e - 1e-3, YS[-1])          # the edge is just outside
    plan = fu.plan_follow_ups(p, n, ["ok"] * len(p), 20, issued_xy=p[:, :2], region=region)
    assert inside.targets and plan.targets == ()
    assert len(plan.dropped) == len(inside.targets)
    assert all("outside the surveyed region" in why for _, why in plan.dropped)
