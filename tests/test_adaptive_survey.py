"""Adaptive probing through the survey (issue 16): scenario and options, the controller growing
its plan online from its Context state, outputs, scattered contacts in `palpate estimate`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from palpate.cli import main
from palpate.contacts_io import read_contacts
from palpate.diagrams.scenario import load_scenario
from palpate.errors import InputError


def _scenario(budget=6, seed_grid=(2, 2)):
    sc = load_scenario(None)
    sc.surface.name = "convex_peak"
    sc.survey.adaptive.enabled = True
    sc.survey.adaptive.budget = budget
    sc.survey.adaptive.seed_grid = list(seed_grid)
    return sc


@pytest.mark.parametrize("argv, where", [
    (["--budget", "9"], "--budget"),
    (["--tolerance", "0.2"], "--tolerance"),
    (["--seed-grid", "2x2"], "--seed-grid"),
    (["--adaptive", "--grid", "3x3"], "--grid"),
    (["--adaptive", "--budget", "3", "--seed-grid", "2x2"], "--seed-grid"),
    (["--adaptive", "--budget", "0"], "--budget"),
    (["--adaptive", "--tolerance", "-1"], "--tolerance"),
    (["--adaptive", "--seed-grid", "0x2"], "--seed-grid"),
])
def test_adaptive_options_are_checked_before_anything_runs(argv, where, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert where in err and "Traceback" not in err
    assert not out.exists()


def test_scenario_adaptive_keys_are_validated():
    from palpate.diagrams.scenario_check import validate

    sc = _scenario()
    sc.survey.adaptive.seed_grid = [2]
    with pytest.raises(InputError, match="survey.adaptive.seed_grid"):
        validate(sc)
    sc = _scenario()
    sc.survey.adaptive.tolerance_m = -1e-3
    with pytest.raises(InputError, match="survey.adaptive.tolerance_m"):
        validate(sc)


def test_the_controller_plans_online_from_its_state_alone():
    """The planner's history lives in the controller state: extending the plan from two copies
    of one state gives the same target and leaves the planner object untouched."""
    from palpate.diagrams.survey import build_survey
    from palpate.systems.contact import Contact
    from palpate.systems.probe_state import ProbeState

    sd = build_survey(_scenario(budget=6))
    core = sd.controller.controller
    assert core.adaptive is not None and len(core.plan) == 4
    s = ProbeState()
    s.contacts = tuple(Contact(tg.line, tg.index, np.array([tg.x, tg.y, 0.03 + 0.2 * (tg.x - 0.15)
                                                            ** 2]), np.array([0.0, 0.0, 1.0]))
                       for tg in core.plan)
    a, b = s.copy(), s.copy()
    assert core._extend_plan(a, 10.0) and core._extend_plan(b, 10.0)
    assert a.record.added == b.record.added and len(a.record.added) == 1
    assert s.record.added == () and core.adaptive.issued == [] and core.adaptive.decisions == []
    tg = a.record.added[0]
    x0, y0, x1, y1 = _scenario().survey.region
    assert x0 <= tg.x <= x1 and y0 <= tg.y <= y1 and (tg.line, tg.index) == (2, 0)
    assert min(np.hypot(t.x - tg.x, t.y - tg.y) for t in core.plan) > 0.004
    # The next one continues the numbering and never repeats a target.
    assert core._extend_plan(a, 11.0)
    assert a.record.added[1].index == 1 and a.record.added[1] != a.record.added[0]
    assert core.target(a, 5) == a.record.added[1] and core.planned(a) == 6


def test_an_adaptive_survey_is_deterministic_and_stops_at_its_budget():
    from palpate.diagrams.survey import run_survey

    runs = [run_survey(_scenario(budget=5)) for _ in range(2)]
    for r in runs:
        assert len(r.contacts) == 5 and not r.misses
        assert r.status.record.adaptive_stop == "budget" and len(r.plan) == 5
    assert runs[0].status.record.added == runs[1].status.record.added
    assert [tuple(c.p_W) for c in runs[0].contacts] == [tuple(c.p_W) for c in runs[1].contacts]


@pytest.mark.slow
def test_simulate_adaptive_writes_every_output_and_estimate_reads_its_contacts(tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--adaptive", "--budget", "7", "--surface", "convex_peak",
                 "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "report" / "metrics.json").read_text())
    assert m["probes"]["contacts"] == 7 and m["adaptive"]["stop"] == "budget"
    assert m["adaptive"]["probes_planned_online"] == 3
    assert [d["reason"] for d in m["adaptive"]["decisions"]] == ["acquisition"] * 3 + ["budget"]
    for name in ("contacts.csv", "surface.obj", "report/probe_order.png", "streams/arm.csv"):
        assert (out / name).is_file(), name
    p, n, lines, idx, _ = read_contacts(out / "contacts.csv", grid=False)
    assert len(p) == 7 and np.all(n[:, 2] > 0.5)
    assert main(["estimate", str(out / "contacts.csv"), "--out", str(tmp_path / "est")]) == 0
    # The adaptive survey's RMSE against the truth is sub-millimetre on the convex peak.
    assert m["surface"]["rmse_mm"] < 1.0


def test_estimate_takes_scattered_contacts_for_the_gp_only(tmp_path):
    rng = np.random.default_rng(3)
    xy = rng.uniform([0.12, -0.03], [0.18, 0.03], (9, 2))
    rows = ["line,index,x,y,z,nx,ny,nz"]
    for k, (x, y) in enumerate(xy):
        rows.append(f"{k},0,{x},{y},{0.03 + 0.1 * (x - 0.15)},{-0.0995037},0,{0.9950372}")
    csv = tmp_path / "scattered.csv"
    csv.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match="single point"):
        read_contacts(csv)
    p, *_ = read_contacts(csv, grid=False)
    assert len(p) == 9
    assert main(["estimate", str(csv), "--out", str(tmp_path / "gp")]) == 0
    assert main(["estimate", str(csv), "--method", "thesis-highest",
                 "--out", str(tmp_path / "th")]) == 2
    line = tmp_path / "collinear.csv"
    line.write_text("line,index,x,y,z,nx,ny,nz\n" + "".join(
        f"{k},0,{0.12 + 0.01 * k},0.0,0.03,0,0,1\n" for k in range(4)))
    with pytest.raises(InputError, match="span no area"):
        read_contacts(line, grid=False)


def test_deploy_refuses_to_resume_an_adaptive_survey(tmp_path):
    from palpate.diagrams.scenario import scenario_to_yaml

    (tmp_path / "scenario.yaml").write_text(scenario_to_yaml(_scenario()))
    rc = main(["deploy", "--resume", str(tmp_path), "--arm-port", "/dev/null",
               "--sensor-port", "/dev/null"])
    assert rc == 2
