"""palpate sweep (palpate/sweep.py): the spec, the cases, and a small sweep on a local Dask
cluster of 2 workers checked against the same cases run one by one in this process."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
from pathlib import Path

import pytest

from palpate.errors import InputError
from palpate.sweep import (comparable, expand, read_results, run_group, run_sweep,
                           spec_from_yaml)

# The cheapest surveys: 2x2, a lower travel height and shorter dwell and moves (about 17 s
# simulated each). Two surveys that run and one that the slow test's runner makes fail in its
# worker (the case is recorded as an error and the sweep goes on).
SPEC = """
overrides: {survey.safe_height_m: 0.05, survey.dwell_s: 0.3, survey.move_s: 0.5}
surfaces:
  - name: convex_peak
  - name: tilted_plane
  - name: flat
    label: fails
    overrides: {survey.region: [0.20, -0.01, 0.22, 0.01]}
grids: [2x2]
seeds: [0]
methods: [gp, thesis-m2]
"""


# ---- the spec and the cases (fast) ---------------------------------------------------------------
def test_spec_errors_name_the_key_and_the_fix():
    cases = {
        "grids: [1x3]": "'grids[0]'",
        "grid: [3x3]": "key 'grid' is not a field",
        "surfaces: [{name: nope}]": "'surfaces[0].name' is 'nope'",
        "surfaces: [{nam: convex_peak}]": "'surfaces[0].nam'",
        "methods: [gpp]": "'methods[0]' is 'gpp'",
        "seeds: [a]": "'seeds[0]' is 'a'",
        "seeds: [0, 0]": "'seeds' lists a value twice",
        "overrides: {seed: 3}": "use the spec's 'seeds'",
        "overrides: {survey.lines: 3}": "use the spec's 'grids'",
        "vary: {survey.dwell_s: 0.3}": "'vary.survey.dwell_s' is 0.3, not a list",
        "adaptive_budgets: [2]": "'adaptive_budgets[0]' is 2",
    }
    for text, expected in cases.items():
        with pytest.raises(InputError) as e:
            spec_from_yaml(text, where="spec.yaml")
        assert "spec.yaml" in str(e.value) and expected in str(e.value), (text, str(e.value))
    # Scenario keys are checked by the scenario loader when the cases are built (before any run).
    for text, expected in {"overrides: {survey.dwel_s: 1}": "key 'survey.dwel_s'",
                           "overrides: {survey.dwell_s: abc}": "not a number",
                           "surfaces: [{mesh: nothere.obj}]": "'surfaces[0].mesh'"}.items():
        with pytest.raises(InputError) as e:
            expand(spec_from_yaml(text, where="spec.yaml"), ".", where="spec.yaml")
        assert expected in str(e.value), (text, str(e.value))


def test_cases_have_stable_ids_and_methods_share_a_survey():
    groups = expand(spec_from_yaml(SPEC), ".")
    again = expand(spec_from_yaml(SPEC), ".")
    assert [c.id for g in groups for c in g.cases] == [c.id for g in again for c in g.cases]
    assert len(groups) == 3 and all(len(g.cases) == 2 for g in groups)
    ids = [c.id for g in groups for c in g.cases]
    assert len(set(ids)) == 6
    assert all(len({c.sim_id for c in g.cases}) == 1 for g in groups)
    # The row is what the id hashes: another seed or an override is another case; the order of
    # the spec's lists is not part of a case.
    other = expand(spec_from_yaml(SPEC.replace("seeds: [0]", "seeds: [1]")), ".")
    assert not set(ids) & {c.id for g in other for c in g.cases}
    swapped = expand(spec_from_yaml(SPEC.replace("[gp, thesis-m2]", "[thesis-m2, gp]")), ".")
    assert set(ids) == {c.id for g in swapped for c in g.cases}
    g = groups[2]
    assert g.cases[0].row["overrides"]["survey.region"] == [0.20, -0.01, 0.22, 0.01]
    assert g.cases[0].row["overrides"]["survey.dwell_s"] == 0.3


def test_vary_sweeps_scenario_keys_and_sets_them_in_the_scenario():
    from palpate.diagrams.scenario import scenario_from_yaml

    text = SPEC + "vary: {module.tilt_stiffness_Nm_per_rad: [0.02, 0.05], survey.dwell_s: [0.4]}\n"
    groups = expand(spec_from_yaml(text), ".")
    assert len(groups) == 6
    seen = set()
    for g in groups:
        row = g.cases[0].row
        scenario = scenario_from_yaml(g.scenario_yaml)
        k = row["vary"]["module.tilt_stiffness_Nm_per_rad"]
        assert scenario.module.tilt_stiffness_Nm_per_rad == k
        assert scenario.survey.dwell_s == 0.4          # vary wins over the spec's overrides
        assert (scenario.survey.lines, scenario.survey.points, scenario.seed) == (2, 2, 0)
        seen.add((row["surface"], k))
    assert len(seen) == 6


def test_a_user_mesh_travels_with_its_case(tmp_path):
    from palpate.models.surfaces import ycb_dir
    from palpate.sweep import _group_scenario

    mesh = tmp_path / "can.obj"
    mesh.write_bytes((ycb_dir() / "005_tomato_soup_can.obj").read_bytes())
    spec = spec_from_yaml("surfaces: [{mesh: can.obj, overrides: {survey.safe_height_m: 0.09}}]")
    (g,) = expand(spec, tmp_path)
    assert g.mesh_name == "can.obj" and g.mesh_bytes == mesh.read_bytes()
    assert g.cases[0].row["surface"] == "can" and len(g.cases[0].row["mesh_sha256"]) == 16
    # A worker on another machine gets its own copy of the mesh, not the driver's path.
    mesh.unlink()
    scenario = _group_scenario(g, tmp_path / "worker")
    copy = Path(scenario.surface.mesh)
    assert copy.name == "can.obj" and copy.is_relative_to(tmp_path / "worker")
    assert copy.read_bytes() == g.mesh_bytes
    assert scenario.survey.safe_height_m == 0.09


def test_the_mesh_copy_outlives_the_scoring(tmp_path, monkeypatch):
    """The truth metrics of a mesh case read the worker's copy of the mesh after the survey."""
    import palpate.diagrams.survey as survey
    import palpate.survey_outputs as outputs
    from palpate.models.surfaces import ycb_dir

    (tmp_path / "can.obj").write_bytes((ycb_dir() / "005_tomato_soup_can.obj").read_bytes())
    spec = spec_from_yaml("surfaces: [{mesh: can.obj, overrides: {survey.safe_height_m: 0.09, "
                          "surface.mesh_rpy_deg: [90, 0, 0], "
                          "survey.region: [0.124, -0.03, 0.136, 0.03]}}]\ngrids: [2x2]")
    (g,) = expand(spec, tmp_path)
    seen = []
    monkeypatch.setattr(survey, "run_survey", lambda scenario, method: object())
    monkeypatch.setattr(outputs, "survey_metrics", lambda result, scenario, method: (
        seen.append(Path(scenario.surface.mesh).read_bytes() == g.mesh_bytes)
        or {"surface": {"rmse_mm": 0.0}}, {}))
    (rec,) = run_group(g)
    assert rec["status"] == "ok", rec["traceback"]
    assert seen == [True]


# ---- a small sweep on 2 workers (slow) -----------------------------------------------------------
def _dies_once(group, *, marker: str):
    """A runner whose worker process dies the first time it gets the group labelled "fails",
    and whose survey then raises there (a failure only a worker sees)."""
    if group.cases[0].row["surface"] == "fails":
        if not os.path.exists(marker):
            Path(marker).touch()
            os._exit(1)
        group = dataclasses.replace(group, scenario_yaml="survey: {lines: 'many'}\n")
    return run_group(group)


@pytest.mark.slow
def test_sweep_on_two_workers_matches_cases_run_one_by_one(tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    spec = spec_from_yaml(SPEC)
    marker = tmp_path / "died"
    lines = []
    s = run_sweep(spec, tmp_path / "cluster", workers=2, progress=lines.append,
                  runner=functools.partial(_dies_once, marker=str(marker)))
    assert marker.exists()                  # a worker died with a case, and it was retried
    # The worker that died is reported lost; its nanny started a new one (a third address).
    assert (s.cases, s.skipped, s.ran, s.failed, s.simulations) == (6, 0, 6, 2, 3)
    assert len(s.workers_lost) == 1 and s.workers == 3, (s.workers_lost, s.workers)
    assert any(f"worker {s.workers_lost[0]} left the cluster (lost)" in x for x in lines)
    rows = read_results(tmp_path / "cluster" / "results.csv")
    assert len(rows) == 6
    by_id = {r["id"]: r for r in rows}
    ok = [r for r in rows if r["status"] == "ok"]
    assert {(r["surface"], r["method"]) for r in ok} == {
        (a, b) for a in ("convex_peak", "tilted_plane") for b in ("gp", "thesis-m2")}
    for r in ok:
        assert r["metrics.final_phase"] == "DONE" and r["metrics.probes.contacts"] == "4"
        assert float(r["case_wall_time_s"]) > 0 and float(r["metrics.sim_time_s"]) > 10
        assert r["metrics.method"] == r["method"]
    # The methods re-estimate one survey: same contacts, different surfaces.
    for surf in ("convex_peak", "tilted_plane"):
        a, b = (next(r for r in ok if r["surface"] == surf and r["method"] == m)
                for m in ("gp", "thesis-m2"))
        assert a["sim_id"] == b["sim_id"]
        assert a["metrics.contacts.normal_error_deg.per_contact"] == \
            b["metrics.contacts.normal_error_deg.per_contact"]
        assert a["metrics.surface.rmse_mm"] != b["metrics.surface.rmse_mm"]
    # The failing case: recorded with its error and traceback; the others went on.
    bad = [r for r in rows if r["status"] == "error"]
    assert {r["surface"] for r in bad} == {"fails"}
    for r in bad:
        assert "survey.lines" in r["error"] and "Traceback" in r["traceback"]
        assert "_group_scenario" in r["traceback"]
    png = tmp_path / "cluster" / "summary_errors.png"
    assert s.plots == ["summary_errors.png"] and png.stat().st_size > 10_000

    # The same cases one by one in this process: identical metrics, except the timings.
    groups = expand(spec, ".")
    for g in groups:
        for rec in _dies_once(g, marker=str(marker)):
            kept = json.loads((tmp_path / "cluster" / "cases" / f"{rec['id']}.json").read_text())
            fresh = json.loads(json.dumps(rec))
            if rec["status"] == "ok":
                assert comparable(fresh) == comparable(kept), rec["row"]["surface"]
                assert kept["worker"] != fresh["worker"]      # another process, same numbers
            else:
                assert fresh["error"] == kept["error"]
    assert set(by_id) == {c.id for g in groups for c in g.cases}

    # A rerun skips the finished cases (no survey is simulated) and runs the failed ones again.
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cluster" / "cases").glob("*")}
    s2 = run_sweep(spec, tmp_path / "cluster", workers=0,
                   runner=functools.partial(_dies_once, marker=str(marker)))
    assert (s2.skipped, s2.ran, s2.failed, s2.simulations) == (4, 2, 2, 1)
    for r in ok:
        assert (tmp_path / "cluster" / "cases" / f"{r['id']}.json").stat().st_mtime_ns == \
            stamps[f"{r['id']}.json"]
    rows2 = read_results(tmp_path / "cluster" / "results.csv")
    assert [r["id"] for r in rows2] == [c.id for g in groups for c in g.cases]   # spec order
    assert {r["id"]: r["metrics.surface.rmse_mm"] for r in rows2} == \
        {r["id"]: r["metrics.surface.rmse_mm"] for r in rows}


def test_command_refuses_a_plan_simulate_refuses_and_a_bad_spec(tmp_path, capsys):
    """A case that palpate simulate would refuse (out of reach, a grid above the GP's limit)
    refuses the whole sweep before anything is written or submitted, naming the case."""
    from palpate.cli import main as cli_main

    spec = tmp_path / "spec.yaml"
    out = tmp_path / "out"
    for text, expected in (
            ("surfaces: [{name: flat, overrides: {survey.region: [0.4, 0, 0.42, 0.01]}}]\n"
             "grids: [2x2]\n", "out of the arm's reach"),
            ("surfaces: [convex_peak]\ngrids: [3x3, 100x100]\n",
             "a 100x100 grid is 10000 probes, above the GP estimator's limit of 500"),
            ("surfaces: [convex_peak]\ngrids: []\nadaptive_budgets: [600]\n",
             "an adaptive budget of 600 probes is above the GP estimator's limit")):
        spec.write_text(text)
        assert cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert expected in err and "would be refused by palpate simulate" in err, err
        assert "Traceback" not in err and str(spec) in err
        assert not out.exists()
    # The refusal names the case: its id, surface, grid and seed.
    spec.write_text("surfaces: [convex_peak]\ngrids: [3x3, 100x100]\nseeds: [4]\n")
    with pytest.raises(InputError, match=r"case [0-9a-f]{12} \(surface convex_peak, grid "
                                         r"100x100, seed 4\)"):
        expand(spec_from_yaml(spec.read_text()), ".")
    bad = tmp_path / "bad.yaml"
    bad.write_text("grids: [3x3]\nmethod: [gp]\n")
    assert cli_main(["sweep", str(bad), "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "key 'method' is not a field" in err and "Traceback" not in err
    assert not (tmp_path / "none").exists()


def test_adaptive_budgets_are_surveys_of_their_own(tmp_path):
    """An adaptive budget is one more survey plan beside the grids: its case runs the planner to
    the budget inside the simulated survey, and its row names the budget."""
    spec = spec_from_yaml("overrides: {survey.safe_height_m: 0.05, survey.dwell_s: 0.3}\n"
                          "surfaces: [{name: convex_peak}]\ngrids: []\nadaptive_budgets: [5]\n"
                          "seeds: [0]\nmethods: [gp]\n")
    (group,) = expand(spec, ".")
    (case,) = group.cases
    assert case.row["grid"] == "adaptive-5" and case.row["adaptive_budget"] == 5
    (rec,) = run_group(group)
    assert rec["status"] == "ok", rec.get("error")
    m = rec["metrics"]
    assert m["probes"]["contacts"] == 5 and m["adaptive"]["stop"] == "budget"
    with pytest.raises(InputError, match="'grids' is empty"):
        spec_from_yaml("grids: []\n")
